"""Simulation of a closed-loop problem and the counterexample search.

Two integrators of the same model, the control held over each period (zero-order hold):
- `simulate_batch`: batched fixed-step RK4 in numpy, B trajectories at once (the search);
- `simulate_precise`: scipy `solve_ivp` RK45 at rtol 1e-10, atol 1e-12, one trajectory
  (the confirmation of a counterexample, and the soundness tests).
Both return `Trajectories`: times (T,) [s], states (B, T, n) and `step_of_sample` (T,), the
control step (1-based; 0 = the initial instant) each sample belongs to. Each step's samples
end with its sampling instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach.verdict import Counterexample

__all__ = ["Trajectories", "search_counterexample", "simulate_batch", "simulate_precise"]


@dataclass(frozen=True)
class Trajectories:
    """times (T,) [s]; states (B, T, n); step_of_sample (T,) int."""

    times: np.ndarray
    states: np.ndarray
    step_of_sample: np.ndarray


def _controls(problem: Any, states: np.ndarray, step: int, noise: np.ndarray | None) -> np.ndarray:
    """(B, m) controls for control step `step` (1-based) from states (B, n)."""
    from shield.reach.network import network_forward

    if step == 1 and problem.first_control is not None:
        return np.broadcast_to(np.asarray(problem.first_control, float), (states.shape[0],
                               problem.dynamics.n_controls)).copy()  # fmt: skip
    inputs = states[:, list(problem.network_inputs)]
    if noise is not None:
        inputs = inputs + noise
    return np.asarray(network_forward(problem.network, inputs), dtype=float)


def _rhs(problem: Any, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """(B, n) derivative (or next state) from numpy arrays."""
    from shield.reach import NUMPY_OPS

    values = problem.dynamics.rhs(
        [states[:, i] for i in range(states.shape[1])],
        [controls[:, j] for j in range(controls.shape[1])],
        NUMPY_OPS,
    )
    return np.stack([np.broadcast_to(np.asarray(v, float), states.shape[:1]) for v in values], 1)


def _noise_samples(problem: Any, batch: int, rng: np.random.Generator) -> np.ndarray | None:
    """(steps, B, n_in) observation errors, uniform in the noise box, or None."""
    if problem.observation_noise is None:
        return None
    half = np.asarray(problem.observation_noise, float)
    return rng.uniform(-1.0, 1.0, (problem.steps, batch, half.size)) * half


def simulate_batch(
    problem: Any,
    initial_states: np.ndarray,
    substeps: int = 20,
    noise: np.ndarray | None = None,
) -> Trajectories:
    """Batched RK4 with `substeps` fixed steps per control period; states (B, n)."""
    state = np.array(initial_states, dtype=float, copy=True)
    period = problem.control_period
    h = period / substeps
    times, samples, steps_of = [0.0], [state.copy()], [0]
    for step in range(1, problem.steps + 1):
        control = _controls(problem, state, step, None if noise is None else noise[step - 1])
        if problem.dynamics.kind == "discrete":
            state = _rhs(problem, state, control)
            times.append(step * period)
            samples.append(state.copy())
            steps_of.append(step)
            continue
        for k in range(substeps):
            # RK4: x += h/6 (k1 + 2 k2 + 2 k3 + k4)
            k1 = _rhs(problem, state, control)
            k2 = _rhs(problem, state + 0.5 * h * k1, control)
            k3 = _rhs(problem, state + 0.5 * h * k2, control)
            k4 = _rhs(problem, state + h * k3, control)
            state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            times.append((step - 1) * period + (k + 1) * h)
            samples.append(state.copy())
            steps_of.append(step)
    return Trajectories(np.array(times), np.stack(samples, axis=1), np.array(steps_of))


def simulate_precise(
    problem: Any,
    initial_states: np.ndarray,
    samples_per_period: int = 10,
    noise: np.ndarray | None = None,
) -> Trajectories:
    """Trajectories by solve_ivp RK45 (rtol 1e-10, atol 1e-12) from states (B, n) or (n,).

    All B trajectories form one ODE system per control period (one solve_ivp call per
    period). noise: (steps, B, n_in) observation errors or None.
    """
    from scipy.integrate import solve_ivp

    state = np.array(initial_states, dtype=float, ndmin=2)
    batch, n = state.shape
    period = problem.control_period
    times, samples, steps_of = [0.0], [state.copy()], [0]
    for step in range(1, problem.steps + 1):
        control = _controls(problem, state, step, None if noise is None else noise[step - 1])
        t0 = (step - 1) * period
        if problem.dynamics.kind == "discrete":
            state = _rhs(problem, state, control)
            times.append(step * period)
            samples.append(state.copy())
            steps_of.append(step)
            continue
        local = np.linspace(0.0, period, samples_per_period + 1)[1:]
        solution = solve_ivp(
            lambda _t, flat, u=control: _rhs(problem, flat.reshape(batch, n), u).reshape(-1),
            (0.0, period),
            state.reshape(-1),
            method="RK45",
            t_eval=local,
            rtol=1e-10,
            atol=1e-12,
        )
        if not solution.success:
            raise RuntimeError(f"solve_ivp failed at step {step}: {solution.message}")
        for j, t in enumerate(local):
            times.append(t0 + t)
            samples.append(solution.y[:, j].reshape(batch, n).copy())
            steps_of.append(step)
        state = solution.y[:, -1].reshape(batch, n).copy()
    return Trajectories(np.array(times), np.stack(samples, axis=1), np.array(steps_of))


def sample_initial_states(
    lo: np.ndarray, hi: np.ndarray, n_random: int, rng: np.random.Generator, max_corners: int = 256
) -> np.ndarray:
    """(K, n): the box's corners (all of them up to max_corners, else random ones), its
    centre and n_random uniform points."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    free = np.nonzero(hi > lo)[0]
    if 2**free.size <= max_corners:
        bits = (np.arange(2**free.size)[:, None] >> np.arange(free.size)) & 1
    else:
        bits = rng.integers(0, 2, (max_corners, free.size))
    corners = np.repeat(lo[None, :], bits.shape[0], axis=0)
    corners[:, free] = np.where(bits == 1, hi[free], lo[free])
    random = lo + rng.uniform(0.0, 1.0, (n_random, lo.size)) * (hi - lo)
    return np.concatenate([corners, (0.5 * (lo + hi))[None, :], random])


def search_counterexample(
    problem: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    n_random: int = 200,
    seed: int = 0,
    substeps: int = 20,
    tolerance: float = 1e-7,
) -> Counterexample | None:
    """Look for a trajectory from [lo, hi] that violates a property; confirm it precisely.

    Simulates corners + random points with batched RK4; the worst violation (margin >
    `tolerance`) is re-simulated with RK45 at rtol 1e-10 and returned only if it still
    violates by more than `tolerance`.
    """
    rng = np.random.default_rng(seed)
    starts = sample_initial_states(lo, hi, n_random, rng)
    noise = _noise_samples(problem, starts.shape[0], rng)
    with np.errstate(all="ignore"):
        coarse = simulate_batch(problem, starts, substeps=substeps, noise=noise)
    best: tuple[float, int, Any] | None = None
    for prop in problem.properties:
        margins = prop.margin_violated(coarse.times, coarse.states, coarse.step_of_sample)
        margins = np.where(np.isfinite(margins), margins, -np.inf)
        index = int(np.argmax(margins))
        if margins[index] > tolerance and (best is None or margins[index] > best[0]):
            best = (float(margins[index]), index, prop)
    if best is None:
        return None
    _, index, prop = best
    trajectory_noise = None if noise is None else noise[:, index : index + 1, :]
    fine = simulate_precise(problem, starts[index], noise=trajectory_noise)
    margin = float(prop.margin_violated(fine.times, fine.states, fine.step_of_sample)[0])
    if not margin > tolerance:
        return None
    per_sample = [
        prop.margin_violated(fine.times, fine.states[:, : t + 1], fine.step_of_sample[: t + 1])[0]
        for t in range(fine.times.size)
    ]
    first = next(t for t, m in enumerate(per_sample) if m > tolerance)
    return Counterexample(
        initial_state=starts[index].copy(),
        times=fine.times,
        states=fine.states[0],
        property=prop.description,
        step=int(fine.step_of_sample[first]),
        margin=margin,
        noise=None if trajectory_noise is None else trajectory_noise[:, 0, :].copy(),
    )
