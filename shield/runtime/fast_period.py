"""One control period of the shield's fast reach on a batch of rows (fast_reach.py).

Split from fast_reach.py (the batch's bookkeeping stays there): the layout helpers (boxes as
affine forms, padding), the compaction of generators (Girard's score; the folded magnitudes
rounded up by compiled_levels.abs_sum_up) with the remainders turned into new generators, and
the validated step per period (fast_step.integrate_step) with optional halving of the rows
whose a priori enclosure was not proven. Everything is sound (rounding via
shield.reach.rounding); fast_reach re-exports these names (shield.reliability.fast_engine
uses _step, _from_box and _compact_and_symbolize).
"""

from __future__ import annotations

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine
from shield.runtime.compiled_levels import abs_sum_up
from shield.runtime.fast_step import FIRST_WIDEN, Evaluator, integrate_step

__all__ = ["Stacked"]


# ---------------------------------------------------------------------- layout helpers


def _pad(g: np.ndarray, n_generators: int) -> np.ndarray:
    if g.shape[-1] >= n_generators:
        return g
    pad = np.zeros(g.shape[:-1] + (n_generators - g.shape[-1],))
    return np.concatenate([g, pad], axis=-1)


def _from_box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (B, n) as forms: mid + rad_i eps_i (one generator per state)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    n = lo.shape[1]
    g = np.zeros(lo.shape + (n,))
    g[:, np.arange(n), np.arange(n)] = rad
    return mid, g, np.zeros_like(mid)


Stacked = tuple[np.ndarray, np.ndarray, np.ndarray]  # controls c (m, B), g (m, B, W), r (m, B)

_NO_COMPACTION = 1 << 30  # keep every generator (only append the remainders)


def _compact_and_symbolize(c, g, r, keep: int):
    """Keep the `keep` best generators per row (Girard score), fold the rest into r, then
    turn every remainder into its own new generator."""
    batch, n, total = g.shape
    if total > keep:
        magnitude = np.abs(g)
        score = magnitude.sum(axis=1) - magnitude.max(axis=1)  # (B, G)
        order = np.argsort(-score, axis=1, kind="stable")
        sorted_g = g[
            np.arange(batch)[:, None, None], np.arange(n)[None, :, None], order[:, None, :]
        ]
        r = rounding.add_up(r, abs_sum_up(sorted_g[..., keep:]))
        g = sorted_g[..., :keep]
    new = np.zeros((batch, n, n))
    new[:, np.arange(n), np.arange(n)] = r
    return c, np.concatenate([g, new], axis=2), np.zeros_like(r)


def _rows_of(forms: list[Affine], rows: np.ndarray) -> list[Affine]:
    if rows.size == forms[0].c.shape[0] and np.array_equal(rows, np.arange(rows.size)):
        return forms  # every row, in order (forms are immutable: no copy)
    return [Affine(f.c[rows], f.g[rows], f.r[rows]) for f in forms]


# ---------------------------------------------------------------------- one step


def _step(ev: Evaluator, c, g, r, u: list[Affine], h: float, tries: int, trend=None, order=3,
          keep=10, widen=FIRST_WIDEN):  # fmt: skip
    """One integration step of length h on (B, n) / (B, n, W) / (B, n) states: (end c, g,
    r), whole-step box (lo, hi) (B, n), ok (B,), trend."""
    n_gen = max([g.shape[-1]] + [f.g.shape[-1] for f in u])
    x = (c.T, _pad(g, n_gen).transpose(1, 0, 2), r.T)
    u_g = np.zeros((len(u), c.shape[0], n_gen))  # each control's generators, zero-padded
    for j, f in enumerate(u):
        if f.g.shape[-1]:
            u_g[j, :, : f.g.shape[-1]] = f.g
    uf = (np.stack([f.c for f in u]), u_g, np.stack([f.r for f in u]))
    end, box_lo, box_hi, ok, trend = integrate_step(ev, x, uf, h, tries, trend, order, keep, widen)
    end_state = (end[0].T.copy(), end[1].transpose(1, 0, 2).copy(), end[2].T.copy())
    return end_state, box_lo.T, box_hi.T, ok, trend


def _stacked_step(ev: Evaluator, state, u: Stacked, h: float, settings, trend, widen):
    """_step on controls already stacked (m, B) / (m, B, W) / (m, B) sharing the state's
    first W generators; the end state stays in transposed views (no copies)."""
    c, g, r = state
    width = max(g.shape[-1], u[1].shape[-1])  # later substeps: the state has more columns
    x = (c.T, _pad(g, width).transpose(1, 0, 2), r.T)
    u = (u[0], _pad(u[1], width), u[2])
    tries, order, keep = settings.validation_tries, settings.order, settings.remainder_generators
    end, box_lo, box_hi, ok, trend = integrate_step(ev, x, u, h, tries, trend, order, keep, widen)
    end_state = (end[0].T, end[1].transpose(1, 0, 2), end[2].T)
    return end_state, box_lo.T, box_hi.T, ok, trend


def _unstacked(u: Stacked) -> list[Affine]:
    return [Affine(u[0][j], u[1][j], u[2][j]) for j in range(u[0].shape[0])]


def _step_or_halve(ev: Evaluator, state, u: list[Affine], h: float, settings, trend, halvings,
                   widen=FIRST_WIDEN):  # fmt: skip
    """One step of length h (remainders appended as generators); rows whose enclosure was
    not validated are redone (from the same start) as two steps of h / 2, up to `halvings`
    times (h / 2^j stays exact).
    Returns (c, g, r), the box over the step, ok (B,), trend."""
    c, g, r = state
    if isinstance(u, tuple):  # stacked controls (fast_reach's own layout)
        end, box_lo, box_hi, ok, trend = _stacked_step(ev, state, u, h, settings, trend, widen)
        if halvings and not np.all(ok):
            u = _unstacked(u)
    else:
        end, box_lo, box_hi, ok, trend = _step(
            ev,
            c,
            g,
            r,
            u,
            h,
            settings.validation_tries,
            trend,
            settings.order,
            settings.remainder_generators,
            widen,
        )
    # no compaction inside a period: the controls' generators are the state's columns at the
    # period start, and compacting reorders columns; remainders become appended columns
    end = _compact_and_symbolize(*end, _NO_COMPACTION)
    if halvings == 0 or np.all(ok):
        return end, box_lo, box_hi, ok, trend
    redo = np.nonzero(~ok)[0]
    part = (c[redo], g[redo], r[redo])
    part_u = _rows_of(u, redo)
    part_trend = (trend[0][:, redo], trend[1][:, redo])
    part_lo = np.full((redo.size, c.shape[1]), np.inf)
    part_hi = np.full((redo.size, c.shape[1]), -np.inf)
    part_ok = np.ones(redo.size, dtype=bool)
    for _ in range(2):
        part, lo, hi, sub_ok, part_trend = _step_or_halve(
            ev,
            part,
            part_u,
            0.5 * h,
            settings,
            part_trend,
            halvings - 1,
            widen if np.ndim(widen) == 0 else widen[redo],
        )
        part_lo, part_hi = np.minimum(part_lo, lo), np.maximum(part_hi, hi)
        part_ok &= sub_ok
    width = max(end[1].shape[-1], part[1].shape[-1])
    end_g = _pad(end[1], width)
    end_g[redo] = _pad(part[1], width)
    end_c, end_r = end[0].copy(), end[2].copy()
    end_c[redo], end_r[redo] = part[0], part[2]
    box_lo, box_hi, ok = box_lo.copy(), box_hi.copy(), ok.copy()
    box_lo[redo], box_hi[redo], ok[redo] = part_lo, part_hi, part_ok
    trend = (trend[0].copy(), trend[1].copy())
    trend[0][:, redo], trend[1][:, redo] = part_trend
    return (end_c, end_g, end_r), box_lo, box_hi, ok, trend


def _period(ev: Evaluator, state, controls: list[Affine], h: float, settings, trend, widen):
    """One control period (settings.substeps steps of length h) of the live rows, then the
    compaction to max_generators: (state, box lo, box hi (B, n), ok (B,), trend)."""
    if settings.substeps == 1:
        state, step_lo, step_hi, ok_all, trend = _step_or_halve(
            ev, state, controls, h, settings, trend, settings.max_halvings, widen
        )
    else:
        batch, n = state[0].shape
        step_lo, step_hi = np.full((batch, n), np.inf), np.full((batch, n), -np.inf)
        ok_all = np.ones(batch, dtype=bool)
        for _ in range(settings.substeps):
            state, b_lo, b_hi, ok, trend = _step_or_halve(
                ev, state, controls, h, settings, trend, settings.max_halvings, widen
            )
            step_lo, step_hi = np.minimum(step_lo, b_lo), np.maximum(step_hi, b_hi)
            ok_all &= ok
    return _compact_and_symbolize(*state, settings.max_generators), step_lo, step_hi, ok_all, trend
