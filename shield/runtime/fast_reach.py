"""The shield's fast closed-loop reach: first-order (affine) models, all candidates in one batch.

Rows of one batch are (candidate, initial box) pairs: the proposal (step 1 its command, steps
2..N the policy network seeing the state plus a bounded observation error), a held command,
or an affine state feedback. Each step of a row:

1. control: the row's fixed command, the network on the state's affine form plus one fresh
   noise generator per input (fast_controls.network_controls), or u = sat(K (x + e) + o)
   (fast_controls.feedback_controls); every command saturated to [-1, 1] as the vehicle
   does (shield.plant.simulate saturates too; the network's tanh output needs no clip);
2. one validated step per period (fast_step.integrate_step: a priori enclosure proven by a
   Picard or a second-order Taylor test with epsilon inflation of the failing rows, the end
   state second order in h with an integral remainder, the whole-step box);
3. the whole-step box checked by `safe_codes` (e.g. CageCollisionCheck.check_batch):
   0 safe, > 0 not proven (the row stops, unverified), < 0 goal reached (the row stops,
   verified: e.g. the box is entirely docked);
4. remainders become generators (one per state); the least important generators (Girard's
   score) fold back into the remainders so at most `max_generators` stay.
A row is verified when its own number of steps (row_steps, default `steps`) is proven safe or
a goal code stops it. Everything is sound (rounding via shield.reach.rounding); the tests
check the boxes against simulated trajectories of the real BlueROV2 loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine
from shield.runtime.fast_controls import feedback_controls, network_controls
from shield.runtime.fast_step import (
    FEEDBACK_WIDEN,
    FIRST_WIDEN,
    Evaluator,
    bounds,
    integrate_step,
)

# names the coordinator's probe scripts use
_Evaluator, _bounds, _network_controls = Evaluator, bounds, network_controls

__all__ = ["FastReachSettings", "FastReachResult", "fast_reach"]


@dataclass(frozen=True)
class FastReachSettings:
    """substeps: integration steps per control period (a power of two: exact step sizes).
    max_generators: generators kept between steps (the rest fold into remainders).
    validation_tries: a priori enclosure attempts per step (retries: failing rows only).
    mode, symbolic: the network's ReLU handling and symbolic remainder (NetworkReachSettings).
    control_symbols: the network's own (neuron) symbols kept in the controls per row.
    max_halvings: a row whose step is not validated is redone as two half steps, this
    many times at most (the other rows keep their single step).
    order: 2 (x0 + h f0 + h^2/2 x''(P)) or 3 (x0 + h f0 + h^2/2 x''(x0) + h^3/6 x'''(P),
    the second-order term correlated with the start), see fast_step.
    remainder_generators: order 3 evaluates x'''(P) on forms with only this many
    generators per row (the others folded into remainders; the jets' cost grows with them).
    """

    substeps: int = 1
    max_generators: int = 24
    validation_tries: int = 6
    mode: str = "optimized"
    symbolic: bool = True
    control_symbols: int = 16
    max_halvings: int = 0
    order: int = 3
    remainder_generators: int = 10

    def __post_init__(self) -> None:
        if self.substeps < 1 or self.substeps & (self.substeps - 1):
            raise ValueError(f"substeps must be a power of two >= 1, got {self.substeps}")
        if self.order not in (2, 3):
            raise ValueError(f"order must be 2 or 3, got {self.order}")
        if self.max_generators < 1 or self.validation_tries < 1:
            raise ValueError("max_generators and validation_tries must be >= 1")


@dataclass(frozen=True)
class FastReachResult:
    """verified (B,) bool; reasons: per row "" (verified) or why not; steps_done (B,) int
    (steps analysed: the row's own horizon when verified, the goal step when a goal code
    stopped it); goal_reached (B,) bool (stopped verified by a negative safe code);
    period_lower/upper (B, K, n) whole-period boxes of steps 1..K (K = steps reached by any
    row): -inf/+inf after a row stopped and at a step that was not validated (an unproven
    cage check still has a sound box)."""

    verified: np.ndarray
    reasons: tuple[str, ...]
    steps_done: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray
    goal_reached: np.ndarray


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
        r = rounding.add_up(r, rounding.abs_sum_up(sorted_g[..., keep:]))
        g = sorted_g[..., :keep]
    new = np.zeros((batch, n, n))
    new[:, np.arange(n), np.arange(n)] = r
    return c, np.concatenate([g, new], axis=2), np.zeros_like(r)


def _rows_of(forms: list[Affine], rows: np.ndarray) -> list[Affine]:
    if rows.size == forms[0].c.shape[0] and np.array_equal(rows, np.arange(rows.size)):
        return forms  # every row, in order (forms are immutable: no copy)
    return [Affine(f.c[rows], f.g[rows], f.r[rows]) for f in forms]


def _held(values: np.ndarray) -> list[Affine]:
    """Fixed commands (B, m), saturated to [-1, 1] (exact), as forms."""
    values = np.clip(values, -1.0, 1.0)
    return [Affine.constant(values[:, j], 0) for j in range(values.shape[1])]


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


def _step_or_halve(ev: Evaluator, state, u: list[Affine], h: float, settings, trend, halvings,
                   widen=FIRST_WIDEN):  # fmt: skip
    """One step of length h (remainders appended as generators); rows whose enclosure was
    not validated are redone (from the same start) as two steps of h / 2, up to `halvings`
    times (h / 2^j stays exact).
    Returns (c, g, r), the box over the step, ok (B,), trend."""
    c, g, r = state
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


# ---------------------------------------------------------------------- the controls


def _controls(step, rows, state, held, later, network, use_network, feedback, noise, settings):
    """The m control forms of the live rows at `step` (all rows share one generator width)."""
    held_now = _rows_of(held if step == 1 else later, rows)
    if step == 1:
        return held_now
    c, g, r = state
    parts: list[tuple[np.ndarray, list[Affine]]] = []
    networked = use_network[rows]
    if np.any(networked):
        parts.append((networked, network_controls(
            network, c[networked], g[networked], r[networked], noise, settings)))  # fmt: skip
    if feedback is not None:
        fed = feedback[2][rows] & ~networked
        if np.any(fed):
            k_rows = rows[fed]
            law = feedback_controls(
                feedback[0][k_rows], feedback[1][k_rows], c[fed], g[fed], r[fed], noise
            )
            parts.append((fed, law))
    if not parts:
        return held_now
    width = max(f.g.shape[-1] for _, forms in parts for f in forms)
    controls = []
    for j, k in enumerate(held_now):
        cc, rr = k.c.copy(), k.r.copy()
        gg = np.zeros((rows.size, width))
        for mask, forms in parts:
            cc[mask], gg[mask], rr[mask] = forms[j].c, _pad(forms[j].g, width), forms[j].r
        controls.append(Affine(cc, gg, rr))
    return controls


def _checked_feedback(feedback, batch: int, m: int, n: int, use_network: np.ndarray):
    """(gain, offset, active (B,)) from the caller's (gain (B, m, n), offset (B, m))."""
    if feedback is None:
        return None
    gain = np.asarray(feedback[0], dtype=float)
    offset = np.asarray(feedback[1], dtype=float)
    if gain.shape != (batch, m, n) or offset.shape != (batch, m):
        raise ValueError(
            f"feedback: gain must be ({batch}, {m}, {n}) and offset ({batch}, {m}); got "
            f"{gain.shape} and {offset.shape}"
        )
    if not (np.all(np.isfinite(gain)) and np.all(np.isfinite(offset))):
        raise ValueError("feedback: gain and offset must be finite")
    active = np.any(gain != 0.0, axis=(1, 2)) & ~use_network
    return gain, offset, active


def _checked_row_steps(row_steps, batch: int, steps: int) -> np.ndarray:
    if row_steps is None:
        return np.full(batch, steps, dtype=int)
    row_steps = np.asarray(row_steps)
    if row_steps.shape != (batch,) or np.any(row_steps < 1) or np.any(row_steps > steps):
        raise ValueError(f"row_steps must be ({batch},) integers in 1..{steps}, got {row_steps}")
    return row_steps.astype(int)


# ---------------------------------------------------------------------- the batch


def fast_reach(
    dynamics: Any,
    network: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    first_control: np.ndarray,
    use_network: np.ndarray,
    steps: int,
    period: float,
    noise: np.ndarray | None,
    safe_codes: Callable[[np.ndarray, np.ndarray], np.ndarray],
    settings: FastReachSettings | None = None,
    later_control: np.ndarray | None = None,
    feedback: tuple[np.ndarray, np.ndarray] | None = None,
    row_steps: np.ndarray | None = None,
) -> FastReachResult:
    """Verify rows of initial boxes lo, hi (B, n).

    first_control (B, m): every row's command for step 1. use_network (B,) bool: steps 2..N
    from the network (True); otherwise the affine feedback (when given and the row's gain is
    not all zero) or a held command: later_control (B, m) when given (a backup plan after the
    first command), else first_control. feedback: (gain (B, m, n), offset (B, m)), u =
    sat(gain @ (x + e) + offset). noise: (n,) observation error half-widths e for the
    network's and the feedback's inputs, or None. safe_codes(lo (K, n), hi (K, n)) -> (K,)
    int codes: 0 safe, > 0 not proven, < 0 goal reached (the row is finished and verified).
    row_steps (B,) ints in 1..steps: each row's own horizon (default steps). Stops when
    every row has stopped.
    """
    settings = settings or FastReachSettings()
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    batch, n = lo.shape
    first_control = np.asarray(first_control, dtype=float)
    use_network = np.asarray(use_network, dtype=bool)
    fed = _checked_feedback(feedback, batch, first_control.shape[1], n, use_network)
    horizon = _checked_row_steps(row_steps, batch, steps)
    held = _held(first_control)
    later = held if later_control is None else _held(np.asarray(later_control, dtype=float))
    c, g, r = _from_box(lo, hi)
    h = period / settings.substeps
    reasons: list[str] = [""] * batch
    verified = np.zeros(batch, dtype=bool)
    goal = np.zeros(batch, dtype=bool)
    done = np.zeros(batch, dtype=int)
    period_lo, period_hi = [], []
    rows = np.arange(batch)  # the rows still in the computation
    evaluator = Evaluator(dynamics)
    trend = None  # per row, the box of x'' over the last step (see fast_step._a_priori)
    for step in range(1, int(horizon.max()) + 1):
        controls = _controls(step, rows, (c, g, r), held, later, network, use_network, fed,
                             noise, settings)  # fmt: skip
        state_dependent = use_network[rows] if fed is None else use_network[rows] | fed[2][rows]
        widen = np.where(state_dependent & (step == 2), FEEDBACK_WIDEN, FIRST_WIDEN)
        step_lo = np.full((rows.size, n), np.inf)
        step_hi = np.full((rows.size, n), -np.inf)
        ok_all = np.ones(rows.size, dtype=bool)
        with np.errstate(all="ignore"):  # a row that overflows is unproven, not an error
            for _ in range(settings.substeps):
                (c, g, r), b_lo, b_hi, ok, trend = _step_or_halve(
                    evaluator,
                    (c, g, r),
                    controls,
                    h,
                    settings,
                    trend,
                    settings.max_halvings,
                    widen,
                )
                step_lo, step_hi = np.minimum(step_lo, b_lo), np.maximum(step_hi, b_hi)
                ok_all &= ok
            c, g, r = _compact_and_symbolize(c, g, r, settings.max_generators)
        finite = np.all(np.isfinite(step_lo) & np.isfinite(step_hi), axis=1)
        checkable = ok_all & finite
        codes = np.ones(rows.size, dtype=int)
        if np.any(checkable):
            codes[checkable] = np.asarray(safe_codes(step_lo[checkable], step_hi[checkable]))
        for i, b in enumerate(rows):
            if not checkable[i]:
                reasons[b] = f"enclosure not validated at step {step}"
            elif codes[i] > 0:
                reasons[b] = f"cage clearance not proven at step {step}"
        done[rows] = step
        full_lo, full_hi = np.full((batch, n), -np.inf), np.full((batch, n), np.inf)
        # an unvalidated step's boxes enclose nothing: report them as unbounded
        full_lo[rows] = np.where(checkable[:, None], step_lo, -np.inf)
        full_hi[rows] = np.where(checkable[:, None], step_hi, np.inf)
        period_lo.append(full_lo)
        period_hi.append(full_hi)
        reached = checkable & (codes < 0)
        finished = checkable & (codes == 0) & (horizon[rows] == step)
        goal[rows[reached]] = True
        verified[rows[reached | finished]] = True
        keep = checkable & (codes == 0) & ~finished
        if not np.any(keep):
            break
        if not np.all(keep):  # drop the stopped rows: they cost work and prove nothing more
            rows = rows[keep]
            c, g, r = c[keep], g[keep], r[keep]
            trend = (trend[0][:, keep], trend[1][:, keep])
    return FastReachResult(
        verified=verified,
        reasons=tuple(reasons),
        steps_done=done,
        period_lower=np.stack(period_lo, axis=1),
        period_upper=np.stack(period_hi, axis=1),
        goal_reached=goal,
    )
