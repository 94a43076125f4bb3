"""Closed-loop reachability of a network-controlled system (contract section 4).

One control step, for a batch of B initial boxes at once:

    state TM (B, n) --inputs (+ observation noise symbols)--> propagate_network --> control TM
    --validated integration over the period, control held--> next state TM (B, n)

Each step yields its Taylor model, its box at the sampling instant and the boxes of the
integration sub-steps that cover the whole period (so properties hold between sampling
instants too). After every sub-step the remainder becomes symbols (symbolic remainder),
kept compact by `shield.reach.symbols`. Verdicts: `Verified` when every property was proven
on the enclosures, `Violated` only with a simulated counterexample, else `Unknown(reason)`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np

from shield.reach.integrate import (
    IntegrationError,
    IntegrationSettings,
    discrete_step,
    integrate_period,
)
from shield.reach.properties import StepEnclosure
from shield.reach.simulate import search_counterexample
from shield.reach.symbols import compact_symbols, symbolize_remainder
from shield.reach.verdict import Unknown, Verdict, Verified, Violated

__all__ = [
    "BatchReachResult",
    "ClosedLoopProblem",
    "Dynamics",
    "ReachResult",
    "ReachSettings",
    "reach",
    "reach_batch",
]


class Dynamics(Protocol):
    """Plant model: `rhs(state, control, ops) -> list` (derivative, or next state).

    state: n components, control: m components (floats, arrays or Taylor models); `ops`
    is TM_OPS or NUMPY_OPS. kind: "ode" (continuous time, control held over the period)
    or "discrete" (x_{k+1} = rhs(x_k, u_k)).
    """

    @property
    def n_states(self) -> int: ...

    @property
    def n_controls(self) -> int: ...

    @property
    def kind(self) -> str: ...

    def rhs(self, state: Sequence[Any], control: Sequence[Any], ops: Any) -> list: ...


@dataclass(frozen=True)
class ClosedLoopProblem:
    """A closed-loop reachability problem.

    network_inputs: state indices fed to the network, in its input order.
    initial_lo, initial_hi: (n,) initial box. control_period [s]; steps: control periods.
    observation_noise: (n_inputs,) half-widths of a per-step error on the network's inputs
    (each step draws its own error), or None. first_control: (m,) fixed command for step 1
    (the shield's proposed command), later steps use the network. properties: GoalBox,
    AlwaysConstraint, AvoidBox, SafeSetProperty (shield.reach.properties).
    """

    dynamics: Dynamics
    network: Any
    network_inputs: tuple[int, ...]
    initial_lo: np.ndarray
    initial_hi: np.ndarray
    control_period: float
    steps: int
    observation_noise: np.ndarray | None = None
    first_control: np.ndarray | None = None
    properties: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        lo = np.asarray(self.initial_lo, dtype=float)
        hi = np.asarray(self.initial_hi, dtype=float)
        n = self.dynamics.n_states
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"initial box must have shape ({n},), got {lo.shape}, {hi.shape}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo > hi):
            raise ValueError("initial box must be finite with lo <= hi")
        if self.control_period <= 0 or self.steps < 1:
            raise ValueError("control_period must be > 0 and steps >= 1")
        object.__setattr__(self, "initial_lo", lo)
        object.__setattr__(self, "initial_hi", hi)
        object.__setattr__(self, "network_inputs", tuple(int(i) for i in self.network_inputs))
        object.__setattr__(self, "properties", tuple(self.properties))
        if self.observation_noise is not None:
            noise = np.asarray(self.observation_noise, dtype=float)
            if noise.shape != (len(self.network_inputs),) or np.any(~(noise >= 0)):
                raise ValueError("observation_noise: one finite half-width >= 0 per input")
            object.__setattr__(self, "observation_noise", noise)
        if self.first_control is not None:
            command = np.asarray(self.first_control, dtype=float)
            if command.shape != (self.dynamics.n_controls,) or not np.all(np.isfinite(command)):
                raise ValueError(f"first_control must be {self.dynamics.n_controls} finite values")
            object.__setattr__(self, "first_control", command)


@dataclass(frozen=True)
class ReachSettings:
    """Settings of `reach` / `reach_batch`.

    taylor_order, bernstein_order, mode: Taylor-model order and the network's activation
    handling ("optimized" | "polar", as in nn-bounds). substeps: initial integration
    sub-steps per period (power of two). max_symbols: symbols kept per box (None: 2 n;
    at least n). symbolic_remainder: turn remainders into symbols after each sub-step (else
    plain interval remainders), and inside the network after every fitted neuron.
    search: when to run the counterexample search ("unproven",
    "always", "never"); search_samples random initial states (plus corners).
    max_width: a step box wider than this in any state stops the analysis (Unknown).
    stop_when_unproven: stop as soon as every box has an unproven property (the shield).
    adaptive_steps: adapt the sub-step to the remainder (IntegrationSettings.adaptive);
    `substeps` is then the starting count.
    """

    taylor_order: int = 4
    bernstein_order: int = 4
    mode: Literal["optimized", "polar"] = "optimized"
    substeps: int = 4
    max_halvings: int = 5
    max_symbols: int | None = 64
    symbolic_remainder: bool = True
    search: Literal["unproven", "always", "never"] = "unproven"
    search_samples: int = 200
    seed: int = 0
    max_width: float = 1e6
    stop_when_unproven: bool = False
    adaptive_steps: bool = False

    def integration(self) -> IntegrationSettings:
        return IntegrationSettings(
            substeps=self.substeps, max_halvings=self.max_halvings, adaptive=self.adaptive_steps
        )


@dataclass(frozen=True)
class BatchReachResult:
    """Results for B initial boxes. Step k = 0..K (0 = the initial set); K <= steps when
    the analysis stopped early.

    lower, upper: (B, K+1, n) boxes at the sampling instants. period_lower/upper: (B, K, n)
    whole-period boxes of steps 1..K. piece_lower/upper: per step, (B, P, n) sub-step boxes.
    models: per step, the state Taylor model (B, n). verdicts: one per box. seconds: wall
    time of the whole call.
    """

    verdicts: tuple[Verdict, ...]
    lower: np.ndarray
    upper: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray
    piece_lower: tuple[np.ndarray, ...]
    piece_upper: tuple[np.ndarray, ...]
    models: tuple[Any, ...] = field(repr=False)
    seconds: float = 0.0

    def result(self, index: int) -> ReachResult:
        """The single-box view of box `index`."""
        return ReachResult(
            verdict=self.verdicts[index],
            lower=self.lower[index],
            upper=self.upper[index],
            period_lower=self.period_lower[index],
            period_upper=self.period_upper[index],
            piece_lower=tuple(p[index] for p in self.piece_lower),
            piece_upper=tuple(p[index] for p in self.piece_upper),
            models=tuple(m[index] for m in self.models),
            seconds=self.seconds,
        )


@dataclass(frozen=True)
class ReachResult:
    """Result for one initial box: as BatchReachResult without the batch axis."""

    verdict: Verdict
    lower: np.ndarray
    upper: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray
    piece_lower: tuple[np.ndarray, ...]
    piece_upper: tuple[np.ndarray, ...]
    models: tuple[Any, ...] = field(repr=False)
    seconds: float = 0.0

    @property
    def steps_done(self) -> int:
        return self.lower.shape[0] - 1


def initial_models(lo: np.ndarray, hi: np.ndarray, order: int) -> Any:
    """Models (B, n) of the boxes over only the states that vary in some box."""
    from shield.reach.basis import MonomialBasis
    from shield.reach.taylor_model import TaylorModel

    free = np.nonzero(np.any(hi > lo, axis=0))[0]
    n_vars = max(1, free.size)
    basis = MonomialBasis.get(n_vars, order)
    batch, n = lo.shape
    data = np.zeros((batch, n, 1 + n_vars))
    data[:, :, 0] = lo
    rem_lo, rem_hi = np.zeros((batch, n)), np.zeros((batch, n))
    if free.size:
        box = TaylorModel.from_box(lo[:, free], hi[:, free], order)
        data[:, free, :] = box.data
        rem_lo[:, free], rem_hi[:, free] = box.rem_lo, box.rem_hi
    return TaylorModel._unsafe(data, 1 + n_vars, rem_lo, rem_hi, basis, 1)


def _network_inputs(problem: ClosedLoopProblem, state: Any) -> Any:
    """Input models (B, n_in): the chosen states, plus new noise symbols if any."""
    from shield.reach.taylor_model import TaylorModel

    inputs = state[..., list(problem.network_inputs)]
    if problem.observation_noise is None:
        return inputs
    n_in = len(problem.network_inputs)
    # input_i + w_i * eps_new_i: one fresh symbol per input and step (exact coefficients)
    noise = np.zeros(inputs.shape + (n_in,))
    noise[..., np.arange(n_in), np.arange(n_in)] = problem.observation_noise
    data = np.concatenate([inputs.data, noise], axis=-1)
    return TaylorModel._unsafe(
        data, inputs.n_coeffs, inputs.rem_lo, inputs.rem_hi, inputs.basis, inputs.degree
    )


def _controls(problem: ClosedLoopProblem, state: Any, step: int, settings: ReachSettings) -> Any:
    from shield.reach.nn_reach import NetworkReachSettings, propagate_network
    from shield.reach.taylor_model import TaylorModel

    if step == 1 and problem.first_control is not None:
        values = np.broadcast_to(
            problem.first_control, state.shape[:-1] + (len(problem.first_control),)
        )
        return TaylorModel.constant(values, state.basis, 0)
    network_settings = NetworkReachSettings(
        taylor_order=settings.taylor_order,
        bernstein_order=settings.bernstein_order,
        mode=settings.mode,
        symbolic=settings.symbolic_remainder,
    )
    return propagate_network(problem.network, _network_inputs(problem, state), network_settings)


def _box(tm: Any) -> tuple[np.ndarray, np.ndarray]:
    from shield.reach.tight_bounds import tight_bound

    lo, hi = tight_bound(tm)
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for array in arrays:
        ok &= np.all(np.isfinite(array.reshape(array.shape[0], -1)), axis=1)
    return ok


def reach_batch(
    problem: ClosedLoopProblem,
    initial_lo: np.ndarray,
    initial_hi: np.ndarray,
    settings: ReachSettings | None = None,
) -> BatchReachResult:
    """Verify B initial boxes (initial_lo, initial_hi: (B, n)) of `problem` in one call."""
    settings = settings or ReachSettings()
    started = time.perf_counter()
    lo0 = np.atleast_2d(np.asarray(initial_lo, dtype=float))
    hi0 = np.atleast_2d(np.asarray(initial_hi, dtype=float))
    n = problem.dynamics.n_states
    if lo0.shape != hi0.shape or lo0.shape[1] != n:
        raise ValueError(f"initial boxes must be (B, {n}), got {lo0.shape} and {hi0.shape}")
    if not (np.all(np.isfinite(lo0)) and np.all(np.isfinite(hi0))) or np.any(lo0 > hi0):
        raise ValueError("initial boxes must be finite with lo <= hi")
    batch = lo0.shape[0]
    max_symbols = max(settings.max_symbols or 2 * n, n)

    def after_substep(tm: Any, control: Any) -> tuple[Any, Any]:
        if not settings.symbolic_remainder:
            return tm, control
        # the control shares the state's symbols: compact both the same way, then put the
        # new remainder symbols after every column either of them uses
        tm, control = compact_symbols(tm, max(0, max_symbols - n), control)
        return symbolize_remainder(tm, control.n_symbols), control

    state = initial_models(lo0, hi0, settings.taylor_order)
    lowers, uppers = [lo0.copy()], [hi0.copy()]
    period_lo, period_hi, piece_lo, piece_hi, models = [], [], [], [], [state]
    unproven: list[str | None] = [None] * batch
    alive = np.ones(batch, dtype=bool)
    integration = settings.integration()
    for step in range(1, problem.steps + 1):
        try:
            control = _controls(problem, state, step, settings)
            if problem.dynamics.kind == "discrete":
                state, _ = after_substep(
                    discrete_step(problem.dynamics.rhs, state, control), control
                )
                lo, hi = _box(state)
                # a step's instants are its start and its end (no states in between)
                pieces = ()
                p_lo = np.stack([lowers[-1], lo], axis=1)
                p_hi = np.stack([uppers[-1], hi], axis=1)
            else:
                flow = integrate_period(
                    problem.dynamics.rhs,
                    state,
                    control,
                    problem.control_period,
                    integration,
                    after_substep,
                )
                integration = replace(integration, substeps=flow.next_substeps)
                state = flow.end
                lo, hi = _box(state)
                pieces = tuple(piece.flowpipe for piece in flow.substeps)
                p_lo = np.stack([piece.lo for piece in flow.substeps], axis=1)
                p_hi = np.stack([piece.hi for piece in flow.substeps], axis=1)
        except (IntegrationError, FloatingPointError, ValueError, OverflowError) as error:
            for b in range(batch):
                unproven[b] = unproven[b] or f"step {step}: {error}"
            break
        finite = _finite_rows(lo, hi, p_lo, p_hi)
        wide = np.any(np.where(np.isfinite(hi - lo), hi - lo, np.inf) > settings.max_width, axis=1)
        lowers.append(lo)
        uppers.append(hi)
        period_lo.append(p_lo.min(axis=1))
        period_hi.append(p_hi.max(axis=1))
        piece_lo.append(p_lo)
        piece_hi.append(p_hi)
        models.append(state)
        enclosure = StepEnclosure(step, lo, hi, p_lo, p_hi, pieces)
        for prop in problem.properties:
            ok = prop.proven(enclosure)
            for b in np.nonzero(~ok)[0]:
                unproven[b] = unproven[b] or f"{prop.description} not proven at step {step}"
        for b in np.nonzero(~finite | wide)[0]:
            unproven[b] = unproven[b] or f"enclosure too wide or not finite at step {step}"
        alive &= finite & ~wide
        if not np.any(alive):
            break
        if settings.stop_when_unproven and all(reason is not None for reason in unproven):
            break
    if len(lowers) - 1 < problem.steps:
        for b in range(batch):
            unproven[b] = unproven[b] or f"analysis stopped after step {len(lowers) - 1}"

    verdicts: list[Verdict] = []
    for b in range(batch):
        verdict: Verdict = Verified() if unproven[b] is None else Unknown(str(unproven[b]))
        if settings.search == "always" or (settings.search == "unproven" and unproven[b]):
            example = search_counterexample(
                problem, lo0[b], hi0[b], settings.search_samples, settings.seed
            )
            if example is not None:
                verdict = Violated(example)
        verdicts.append(verdict)
    empty = np.zeros((batch, 0, n))
    return BatchReachResult(
        verdicts=tuple(verdicts),
        lower=np.stack(lowers, axis=1),
        upper=np.stack(uppers, axis=1),
        period_lower=np.stack(period_lo, axis=1) if period_lo else empty,
        period_upper=np.stack(period_hi, axis=1) if period_hi else empty,
        piece_lower=tuple(piece_lo),
        piece_upper=tuple(piece_hi),
        models=tuple(models),
        seconds=time.perf_counter() - started,
    )


def reach(problem: ClosedLoopProblem, settings: ReachSettings | None = None) -> ReachResult:
    """Verify the problem's initial box: sound per-step enclosures and a typed verdict."""
    batch = reach_batch(problem, problem.initial_lo[None], problem.initial_hi[None], settings)
    return batch.result(0)


def with_settings_hints(settings: ReachSettings, hints: dict[str, float]) -> ReachSettings:
    """Apply a spec's `settings` hints (taylor_order, bernstein_order, substeps, ...)."""
    changes: dict[str, Any] = {}
    for key in ("taylor_order", "bernstein_order", "substeps"):
        if key in hints:
            changes[key] = int(hints[key])
    return replace(settings, **changes)
