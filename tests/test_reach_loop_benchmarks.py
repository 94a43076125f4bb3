"""Every shared benchmark spec: verified, all steps done, and sound against simulation.

Trajectories from the box corners, the centre and random points (solve_ivp RK45,
rtol 1e-10) must lie in every step's box at the sampling instants and in the step's
whole-period box at intermediate times; a larger batched-RK4 sample checks the sampling
instants too.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from shield.reach.closed_loop import reach
from shield.reach.simulate import sample_initial_states, simulate_batch, simulate_precise
from shield.reach.spec import load_spec

BENCHMARKS = Path(__file__).parents[1].parent / "shared" / "benchmarks"
SPECS = sorted(BENCHMARKS.glob("*.json")) if BENCHMARKS.is_dir() else []
pytestmark = pytest.mark.skipif(
    not SPECS, reason=f"shared benchmark specs not found in {BENCHMARKS}"
)
# solve_ivp at rtol 1e-10 vs. the exact flow; RK4 at 20 steps per period is looser
TOLERANCE_PRECISE = 1e-8
TOLERANCE_RK4 = 1e-6


@cache
def analysed(path: Path):
    spec = load_spec(path)
    problem = spec.to_problem()
    return spec, problem, reach(problem, spec.reach_settings())


def outside(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, tolerance: float) -> np.ndarray:
    """(B,) how far each point lies outside [lo, hi] (<= 0 inside), relative to scale."""
    scale = 1.0 + np.maximum(np.abs(lo), np.abs(hi))
    return np.max(np.maximum(lo - points, points - hi) / scale, axis=-1) - tolerance


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_benchmark_is_verified_over_all_steps(path: Path) -> None:
    spec, problem, result = analysed(path)
    assert result.steps_done == spec.steps  # acc-relu: all 50 (POLAR stops at 49)
    assert result.verdict.name == "verified", getattr(result.verdict, "reason", "")
    assert np.all(np.isfinite(result.lower)) and np.all(np.isfinite(result.upper))
    if spec.goal is not None:
        final = spec.goal.at_step
        assert np.all(result.lower[final] >= spec.goal.lo)
        assert np.all(result.upper[final] <= spec.goal.hi)


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_simulated_trajectories_stay_in_every_box(path: Path) -> None:
    spec, problem, result = analysed(path)
    rng = np.random.default_rng(11)
    starts = sample_initial_states(problem.initial_lo, problem.initial_hi, 6, rng, 16)
    runs = simulate_precise(problem, starts, samples_per_period=4)
    for index, step in enumerate(runs.step_of_sample):
        points = runs.states[:, index]
        at_instant = index == runs.step_of_sample.size - 1 or runs.step_of_sample[index + 1] != step
        if step == 0 or at_instant:
            miss = outside(points, result.lower[step], result.upper[step], TOLERANCE_PRECISE)
        else:
            miss = outside(
                points,
                result.period_lower[step - 1],
                result.period_upper[step - 1],
                TOLERANCE_PRECISE,
            )
        assert np.all(miss <= 0), f"step {step} t={runs.times[index]:.3f}: {points[miss > 0][:2]}"
    # many more initial states at the sampling instants (batched RK4)
    more = sample_initial_states(problem.initial_lo, problem.initial_hi, 200, rng, 16)
    coarse = simulate_batch(problem, more, substeps=20)
    for step in range(spec.steps + 1):
        index = np.nonzero(coarse.step_of_sample == step)[0][-1]
        miss = outside(
            coarse.states[:, index], result.lower[step], result.upper[step], TOLERANCE_RK4
        )
        assert np.all(miss <= 0), f"RK4 step {step}"


def test_tora_relu_bound_covers_the_trajectory_polar_misses() -> None:
    path = BENCHMARKS / "b6-tora-relu.json"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    spec, problem, result = analysed(path)
    rng = np.random.default_rng(5)
    starts = sample_initial_states(problem.initial_lo, problem.initial_hi, 300, rng)
    final = simulate_precise(problem, starts, samples_per_period=1).states[:, -1]
    reached = float(final[:, 0].max())
    assert reached > 0.0749  # POLAR's upper bound misses this trajectory ...
    assert result.upper[-1, 0] >= reached  # ... ours does not
