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
a goal code stops it. The controls of all rows are built stacked (fast_controls.stacked_controls)
and handed to the step as such (no per-control forms); `warm_up` does the one-time tracing
before a node's first decision. Everything is sound (rounding via shield.reach.rounding); the tests
check the boxes against simulated trajectories of the real BlueROV2 loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine
from shield.runtime.compiled_levels import abs_sum_up
from shield.runtime.fast_controls import checked_feedback, network_controls, stacked_controls
from shield.runtime.fast_prefix import PrefixStage, checked_stages, run_prefix
from shield.runtime.fast_step import (
    FEEDBACK_WIDEN,
    FIRST_WIDEN,
    Evaluator,
    bounds,
    integrate_step,
)

# names the coordinator's probe scripts use
_Evaluator, _bounds, _network_controls = Evaluator, bounds, network_controls

__all__ = ["FastReachSettings", "FastReachResult", "fast_reach", "warm_up"]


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
    cage check still has a sound box). prefix_lower/upper (B, n): with a `prefix`, every
    state over the row's prefix (NaN where it failed; None without a prefix);
    prefix_stage_lower/upper (B, S, n): the same per stage (NaN: not applied or failed)."""

    verified: np.ndarray
    reasons: tuple[str, ...]
    steps_done: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray
    goal_reached: np.ndarray
    prefix_lower: np.ndarray | None = None
    prefix_upper: np.ndarray | None = None
    prefix_stage_lower: np.ndarray | None = None
    prefix_stage_upper: np.ndarray | None = None


def warm_up(dynamics: Any, settings: FastReachSettings | None = None) -> None:
    """Do fast_reach's one-time work now: trace the plant's jets (fast_step.Evaluator caches
    them per dynamics object) and import the network path. A node calls this at start so
    that its first decision costs what the others do (tracing alone is ~10 ms)."""
    settings = settings or FastReachSettings()
    evaluator = Evaluator(dynamics)
    for kind in ("jet2", "jet3") if settings.order == 3 else ("plain", "dual"):
        evaluator.get(kind)
    import shield.reach.interval_propagation  # noqa: F401  (network_controls' imports)
    import shield.reach.nn_reach  # noqa: F401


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


# ---------------------------------------------------------------------- the controls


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
    prefix: Sequence[PrefixStage] | None = None,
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
    every row has stopped. prefix (fast_prefix.PrefixStage, scheduled actuation): the rows
    start from lo, hi at an earlier instant and go through these stages (exact held commands
    or switch windows, on the affine forms) before step 1; a row whose prefix is not
    validated or not clear of the cage (safe_codes > 0 on a stage's box) stops unverified
    with steps_done 0. Without it the batch is computed exactly as before.
    """
    settings = settings or FastReachSettings()
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    batch, n = lo.shape
    first_control = np.asarray(first_control, dtype=float)
    use_network = np.asarray(use_network, dtype=bool)
    fed = checked_feedback(feedback, batch, first_control.shape[1], n, use_network)
    horizon = _checked_row_steps(row_steps, batch, steps)
    # fixed commands saturated to [-1, 1] (exact)
    held = np.clip(first_control, -1.0, 1.0)
    later = held if later_control is None else np.clip(np.asarray(later_control, float), -1, 1)
    c, g, r = _from_box(lo, hi)
    h = period / settings.substeps
    reasons: list[str] = [""] * batch
    verified = np.zeros(batch, dtype=bool)
    goal = np.zeros(batch, dtype=bool)
    done = np.zeros(batch, dtype=int)
    period_lo, period_hi = [], []
    rows = np.arange(batch)  # the rows still in the computation
    evaluator = Evaluator(dynamics)
    prefix_result = None
    if prefix is not None:
        prefix_result = run_prefix(
            evaluator, (c, g, r), checked_stages(prefix, batch, first_control.shape[1]),
            safe_codes, lambda *s: _compact_and_symbolize(*s, settings.max_generators),
            period, settings)  # fmt: skip
        for i in np.flatnonzero(~prefix_result.ok):
            reasons[i] = prefix_result.reasons[i]
        rows = np.flatnonzero(prefix_result.ok)
        c, g, r = (a[rows] for a in prefix_result.state)
        if rows.size == 0:  # nothing starts: one unbounded step per row
            period_lo.append(np.full((batch, n), -np.inf))
            period_hi.append(np.full((batch, n), np.inf))
            horizon = np.zeros(batch, dtype=int)
    trend = None  # per row, the box of x'' over the last step (see fast_step._a_priori)
    state_dependent = use_network if fed is None else use_network | fed[2]
    with np.errstate(all="ignore"):  # a row that overflows is unproven, not an error
        for step in range(1, int(horizon.max()) + 1 if rows.size else 1):
            controls = stacked_controls(step, rows, (c, g, r), held, later, network,
                                        use_network, fed, noise, settings)  # fmt: skip
            widen = (
                np.where(state_dependent[rows], FEEDBACK_WIDEN, FIRST_WIDEN)
                if step == 2
                else FIRST_WIDEN
            )
            (c, g, r), step_lo, step_hi, ok_all, trend = _period(
                evaluator, (c, g, r), controls, h, settings, trend, widen
            )
            checkable = ok_all & np.isfinite(step_lo).all(axis=1) & np.isfinite(step_hi).all(axis=1)
            codes = np.ones(rows.size, dtype=int)
            if checkable.all():
                codes = np.asarray(safe_codes(step_lo, step_hi))
            elif checkable.any():
                codes[checkable] = np.asarray(safe_codes(step_lo[checkable], step_hi[checkable]))
            for i in np.flatnonzero(~checkable | (codes > 0)):
                reasons[rows[i]] = (
                    f"enclosure not validated at step {step}"
                    if not checkable[i]
                    else f"cage clearance not proven at step {step}"
                )
            done[rows] = step
            full_lo, full_hi = np.full((batch, n), -np.inf), np.full((batch, n), np.inf)
            # an unvalidated step's boxes enclose nothing: report them as unbounded
            full_lo[rows] = np.where(checkable[:, None], step_lo, -np.inf)
            full_hi[rows] = np.where(checkable[:, None], step_hi, np.inf)
            period_lo.append(full_lo)
            period_hi.append(full_hi)
            proven = checkable & (codes <= 0)
            finished = proven & ((codes < 0) | (horizon[rows] == step))
            goal[rows[checkable & (codes < 0)]] = True
            verified[rows[finished]] = True
            keep = proven & ~finished
            if not keep.any():
                break
            if not keep.all():  # drop the stopped rows: they cost work and prove nothing more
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
        prefix_lower=None if prefix_result is None else prefix_result.hull_lo,
        prefix_upper=None if prefix_result is None else prefix_result.hull_hi,
        prefix_stage_lower=None if prefix_result is None else prefix_result.stage_lo,
        prefix_stage_upper=None if prefix_result is None else prefix_result.stage_hi,
    )
