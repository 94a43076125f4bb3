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
a goal code stops it; a caller's `settle` hook may stop rows whose outcome no longer matters
to it (they end unverified, reason NOT_NEEDED). The controls of all rows are built stacked
(fast_controls.stacked_controls) and handed to the step as such (no per-control forms); steps
2-4 of a period are in fast_period.py; `warm_up` does the one-time tracing and kernel
compilation before a node's first decision. Everything is sound (rounding via
shield.reach.rounding); the tests check the boxes against simulated trajectories of the real
BlueROV2 loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.runtime.fast_controls import checked_feedback, network_controls, stacked_controls
from shield.runtime.fast_period import (  # noqa: F401  (re-exported: reliability.fast_engine)
    _NO_COMPACTION,
    _compact_and_symbolize,
    _from_box,
    _period,
    _step,
)
from shield.runtime.fast_prefix import PrefixStage, checked_stages, run_prefix
from shield.runtime.fast_step import FEEDBACK_WIDEN, FIRST_WIDEN, Evaluator, bounds

# names the coordinator's probe scripts use
_Evaluator, _bounds, _network_controls = Evaluator, bounds, network_controls

__all__ = ["FastReachSettings", "FastReachResult", "NOT_NEEDED", "fast_reach", "warm_up"]

# the reason of a row stopped by fast_reach's `settle` hook (its outcome no longer mattered)
NOT_NEEDED = "not needed"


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
    them per dynamics object), evaluate each once (compiling or loading the compiled level
    kernels, compiled_levels / level_kernels: measured 1.9 s to compile on a fresh cache,
    0.4 s with numba's on-disk cache, numba's import included) and import the network path.
    A node calls this at start so that its first decision costs what the others do."""
    settings = settings or FastReachSettings()
    evaluator = Evaluator(dynamics)
    kinds = ("jet2", "jet3") if settings.order == 3 else ("plain", "dual")
    for kind in (*kinds, "plain"):  # plain: the scheduled prefix's switching stages
        compiled = evaluator.get(kind)
        n_in = compiled.n_inputs
        compiled.evaluate((np.zeros((n_in, 1)), np.zeros((n_in, 1, 1)), np.zeros((n_in, 1))))
    import shield.reach.interval_propagation  # noqa: F401  (network_controls' imports)
    import shield.reach.nn_reach  # noqa: F401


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
    settle: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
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
    settle(verified (B,), running (B,)) -> (B,) bool, called after every step that leaves
    rows running, with verified = proven over the row's whole horizon (a row stopped early by
    a goal code counts as not verified here: it is neither, like a row stopped unverified):
    the running rows it marks stop at once, unverified, with a reason starting with
    NOT_NEEDED (the caller's decision no longer depends on them; their boxes so far stay
    sound). Every other row is computed exactly as without it.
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
            if settle is not None and keep.any():
                running = np.zeros(batch, dtype=bool)
                running[rows[keep]] = True
                full = verified & ~goal  # proven over the whole horizon
                moot = keep & np.asarray(settle(full, running), dtype=bool)[rows]
                for i in np.flatnonzero(moot):
                    reasons[rows[i]] = f"{NOT_NEEDED} after step {step}"
                keep &= ~moot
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
