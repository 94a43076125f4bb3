"""The start of a fast_reach batch under scheduled actuation: the estimate's forms carried up
to the plan's first step, keeping the correlations the affine form holds.

A row of fast_reach normally starts from a box at the instant its first command acts. Under
scheduled actuation (actuation.py) that instant is only known within +- d, and until it the
commands scheduled earlier act; restarting from a box there loses the correlation between
position and velocity the estimate's affine form carries. With a `prefix`, a row starts from
the estimate's own box at its stamp instead and goes through a list of stages first:

- an exact stage (the row's command_lo == command_hi): that command held for the stage's
  duration, fast_step.integrate_step's validated Taylor step (the affine form goes through
  unchanged in kind: every correlation kept);
- a switching stage (command_lo != command_hi somewhere): any command in the box may act,
  switching at unknown times (a switch window +- d: the commands before and after it),
  ageing.age_forms' Picard enclosure x(T) in x0 + T f(P, U) on the forms, with U's own
  fresh generators (a command varying in time).

A stage longer than `max_chunk` is taken in equal chunks. Each stage's whole-stage box is
checked with the batch's safe_codes (every state on the way must be clear of the cage); a
row whose enclosure is not validated or not clear stops, unverified. After every chunk the
remainders become generators and at most max_generators stay (fast_reach's compaction).
Rows whose start forms and commands are equal bit for bit (every candidate starts from the
same estimate under the same already scheduled commands) are carried once per stage and
copied (decision latency, issue 7).
Rounding: through the fast_step / ageing helpers (shield.reach.rounding).
Stage durations are the modelled times; the caller leaves room for the rounding of its
float instants (actuation.prefix_stages widens every switch window by TIME_MARGIN_S).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from shield.runtime import fast_step
from shield.runtime.ageing import age_forms

__all__ = ["PrefixStage", "PrefixResult", "checked_stages", "run_prefix"]


@dataclass(frozen=True)
class PrefixStage:
    """duration [s] >= 0; command_lo, command_hi (B, m): per row, the commands that may act
    (equal: exactly that one held; else any switching among the box's commands); active (B,)
    bool or None (every row): the rows the stage applies to (the others skip it)."""

    duration: float
    command_lo: np.ndarray
    command_hi: np.ndarray
    active: np.ndarray | None = None


@dataclass(frozen=True)
class PrefixResult:
    """state: (c (B, n), g (B, n, W), r (B, n)) at the prefix's end (rows not ok: garbage);
    ok (B,) validated and clear; reasons per row ("" where ok); hull_lo/hi (B, n): every
    state over the row's prefix (NaN where not ok); stage_lo/hi (B, S, n): every state over
    each stage (NaN where not ok or the stage did not apply to the row)."""

    state: tuple[np.ndarray, np.ndarray, np.ndarray]
    ok: np.ndarray
    reasons: tuple[str, ...]
    hull_lo: np.ndarray
    hull_hi: np.ndarray
    stage_lo: np.ndarray
    stage_hi: np.ndarray


def checked_stages(stages: Sequence[PrefixStage], batch: int, m: int) -> list[PrefixStage]:
    """The stages validated (shapes, finite, duration >= 0, lo <= hi) with the commands
    saturated to [-1, 1] as the vehicle does (clip is monotone: the box stays a cover)."""
    out = []
    for k, stage in enumerate(stages):
        lo = np.asarray(stage.command_lo, dtype=float)
        hi = np.asarray(stage.command_hi, dtype=float)
        if lo.shape != (batch, m) or hi.shape != (batch, m):
            raise ValueError(f"prefix stage {k}: commands must be ({batch}, {m}), got "
                             f"{lo.shape} and {hi.shape}")  # fmt: skip
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise ValueError(f"prefix stage {k}: commands must be finite with lo <= hi")
        duration = float(stage.duration)
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"prefix stage {k}: duration must be finite and >= 0, got {duration}")
        active = np.ones(batch, dtype=bool) if stage.active is None else np.asarray(stage.active)
        if active.shape != (batch,) or active.dtype != bool:
            raise ValueError(f"prefix stage {k}: active must be ({batch},) bool")
        out.append(PrefixStage(duration, np.clip(lo, -1.0, 1.0), np.clip(hi, -1.0, 1.0), active))
    return out


def _transposed(state):
    c, g, r = state
    return c.T, g.transpose(1, 0, 2), r.T


def _pad(g: np.ndarray, width: int) -> np.ndarray:
    if g.shape[-1] >= width:
        return g
    return np.concatenate([g, np.zeros(g.shape[:-1] + (width - g.shape[-1],))], axis=-1)


def _distinct(c, g, r, lo, hi) -> tuple[np.ndarray, np.ndarray | None]:
    """(first (D,), copies (R,) or None): the first of each group of rows whose forms and
    commands are equal bit for bit, and for every row its group's position in `first`
    (None: every row distinct). Equal inputs give equal enclosures: the steps work row by
    row (only the summation order of a matrix product may depend on the batch size, which
    the outward rounding covers either way)."""
    rows = c.shape[0]
    if rows < 2:
        return np.arange(rows), None
    key = np.concatenate([c, g.reshape(rows, -1), r, lo, hi], axis=1)
    if not (key[1:] != key[0]).any():  # the common case: every row the same
        same = key.view(np.int64) == key[0].view(np.int64)
        if same.all():
            return np.zeros(1, dtype=np.intp), np.zeros(rows, dtype=np.intp)
    as_bytes = np.ascontiguousarray(key).view(np.dtype((np.void, key.shape[1] * key.itemsize)))
    _, first, copies = np.unique(as_bytes.ravel(), return_index=True, return_inverse=True)
    if first.size == rows:
        return np.arange(rows), None
    # keep the groups in the order of their first rows (copies indexes `first`)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return first[order], rank[copies.ravel()]


def _chunk(ev, x, lo, hi, h: float, settings):
    """One chunk of length h on rows in fast_step's layout: (end forms, box lo, hi (n, R),
    ok (R,)); exact rows by the Taylor step, switching rows by the any-switching enclosure."""
    n, rows, width = x[1].shape
    m = lo.shape[1]
    exact = np.all(lo == hi, axis=1)
    end = (np.zeros((n, rows)), np.zeros((n, rows, width + m)), np.zeros((n, rows)))
    box_lo, box_hi = np.full((n, rows), -np.inf), np.full((n, rows), np.inf)
    ok = np.zeros(rows, dtype=bool)
    for part, switching in ((np.flatnonzero(exact), False), (np.flatnonzero(~exact), True)):
        if part.size == 0:
            continue
        xp = fast_step.columns(x, part)
        if switching:  # U = mid + rad_j eps_(width + j): fresh generators per command
            mid = 0.5 * (lo[part] + hi[part])
            rad = np.maximum(fast_step.rounding.sub_up(hi[part], mid),
                             fast_step.rounding.sub_up(mid, lo[part]))  # fmt: skip
            ug = np.zeros((m, part.size, width + m))
            ug[np.arange(m), :, width + np.arange(m)] = rad.T
            xp = (xp[0], _pad(xp[1], width + m), xp[2])
            u = (mid.T.copy(), ug, np.zeros((m, part.size)))
            e, b_lo, b_hi, p_ok = age_forms(ev, xp, u, np.full(part.size, h))
        else:
            u = (lo[part].T.copy(), np.zeros((m, part.size, width)), np.zeros((m, part.size)))
            e, b_lo, b_hi, p_ok, _ = fast_step.integrate_step(
                ev, xp, u, h, settings.validation_tries, None, settings.order,
                settings.remainder_generators, fast_step.FIRST_WIDEN)  # fmt: skip
        end[0][:, part], end[2][:, part] = e[0], e[2]
        end[1][:, part, : e[1].shape[-1]] = e[1]
        box_lo[:, part], box_hi[:, part] = b_lo, b_hi
        ok[part] = p_ok & np.all(np.isfinite(b_lo) & np.isfinite(b_hi), axis=0)
    return end, box_lo, box_hi, ok


def run_prefix(
    ev: fast_step.Evaluator,
    state: tuple[np.ndarray, np.ndarray, np.ndarray],
    stages: Sequence[PrefixStage],
    safe_codes: Callable[[np.ndarray, np.ndarray], np.ndarray],
    compact: Callable,
    max_chunk: float,
    settings,
) -> PrefixResult:
    """Carry the start forms (B, n) through the checked stages (module docstring).

    compact(c, g, r) -> (c, g, r): remainders into generators, at most max_generators kept
    (fast_reach's); safe_codes as fast_reach's (> 0: not proven clear); max_chunk [s]: the
    longest single step; settings: fast_reach's (validation tries, order, kept generators).
    """
    c, g, r = state
    batch, n = c.shape
    ok = np.ones(batch, dtype=bool)
    reasons = [""] * batch
    hull_lo, hull_hi = np.full((batch, n), np.inf), np.full((batch, n), -np.inf)
    each_lo = np.full((batch, len(stages), n), np.nan)
    each_hi = each_lo.copy()
    with np.errstate(all="ignore"):
        for k, stage in enumerate(stages):
            rows = np.flatnonzero(stage.active & ok)
            if rows.size == 0 or stage.duration <= 0.0:
                continue
            pieces = max(1, math.ceil(stage.duration / max_chunk))
            h = stage.duration / pieces
            lo, hi = stage.command_lo[rows], stage.command_hi[rows]
            # rows with bit-identical start forms and commands (every candidate shares the
            # estimate and the commands scheduled before it) are carried once, then copied
            first, copies = _distinct(c[rows], g[rows], r[rows], lo, hi)
            x = _transposed((c[rows[first]], g[rows[first]], r[rows[first]]))
            lo, hi = lo[first], hi[first]
            stage_lo, stage_hi = np.full((first.size, n), np.inf), np.full((first.size, n), -np.inf)
            live = np.ones(first.size, dtype=bool)
            for _ in range(pieces):
                x, b_lo, b_hi, chunk_ok = _chunk(ev, x, lo, hi, h, settings)
                live &= chunk_ok
                stage_lo, stage_hi = np.minimum(stage_lo, b_lo.T), np.maximum(stage_hi, b_hi.T)
                x = _transposed(compact(*_transposed(x)))
            if copies is not None:
                x = (x[0][:, copies], x[1][:, copies], x[2][:, copies])
                stage_lo, stage_hi, live = stage_lo[copies], stage_hi[copies], live[copies]
            codes = np.ones(rows.size, dtype=int)
            if live.any():
                codes[live] = np.asarray(safe_codes(stage_lo[live], stage_hi[live]))
            for i in np.flatnonzero(~live | (codes > 0)):
                what = "enclosure not validated" if not live[i] else "cage clearance not proven"
                reasons[rows[i]] = f"{what} before step 1 (stage {k})"
            clear = live & (codes <= 0)  # < 0 (a goal box, e.g. docked) is clear too
            ok[rows[~clear]] = False
            hull_lo[rows] = np.minimum(hull_lo[rows], stage_lo)
            each_lo[rows, k], each_hi[rows, k] = stage_lo, stage_hi
            hull_hi[rows] = np.maximum(hull_hi[rows], stage_hi)
            end_c, end_g, end_r = _transposed(x)
            width = max(g.shape[-1], end_g.shape[-1])
            g = _pad(g, width).copy()
            c, r = c.copy(), r.copy()
            c[rows], g[rows], r[rows] = end_c, _pad(end_g, width), end_r
    hull_lo[~ok], hull_hi[~ok] = np.nan, np.nan
    each_lo[~ok], each_hi[~ok] = np.nan, np.nan
    return PrefixResult((c, g, r), ok, tuple(reasons), hull_lo, hull_hi, each_lo, each_hi)
