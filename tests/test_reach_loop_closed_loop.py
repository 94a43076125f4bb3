"""Closed loop: typed verdicts, counterexamples, noise, first command, batches, splitting,
the SafeSetCheck hook and the symbolic remainder's effect."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from shield.reach.closed_loop import ClosedLoopProblem, ReachSettings, reach, reach_batch
from shield.reach.network import Layer, Network
from shield.reach.properties import AvoidBox, GoalBox, SafeSetProperty
from shield.reach.refine import reach_with_splitting, split_widest
from shield.reach.simulate import sample_initial_states, simulate_batch, simulate_precise
from shield.reach.spec import ExpressionDynamics, load_spec
from shield.reach.verdict import Unknown, Verified, Violated

BENCHMARKS = Path(__file__).parents[1].parent / "shared" / "benchmarks"
FAST = ReachSettings(substeps=2, search="never")


def quadratic_map_spec(tmp_path: Path, goal_hi: float) -> Path:
    """x_{k+1} = x - x^2 + u, u = 0 (an affine network of zero weight), x0 in [0, 0.5]."""
    (tmp_path / "zero.txt").write_text("1\n1\n0\nAffine\n0.0\n0.0\n0\n1\n")
    spec = {
        "format": "rovshield-reach/1",
        "name": "quadratic-map",
        "states": ["x"],
        "controls": ["u"],
        "dynamics": {"kind": "discrete", "rhs": {"x": "x - x^2 + u"}},
        "controller": {
            "network": "zero.txt",
            "format": "polar",
            "inputs": ["x"],
            "outputs": ["u"],
        },  # fmt: skip
        "control_period": 1.0,
        "steps": 1,
        "initial_set": {"x": [0.0, 0.5]},
        "goal": {"at_step": 1, "box": {"x": [-0.01, goal_hi]}},
        "settings": {"taylor_order": 1},
    }
    path = tmp_path / "quadratic.json"
    path.write_text(json.dumps(spec))
    return path


def test_violated_only_with_a_concrete_counterexample(tmp_path: Path) -> None:
    spec = load_spec(quadratic_map_spec(tmp_path, goal_hi=0.2))  # true maximum 0.25 at x=0.5
    result = reach(spec.to_problem(), spec.reach_settings())
    assert isinstance(result.verdict, Violated)
    example = result.verdict.counterexample
    x0 = example.initial_state[0]
    assert 0.0 <= x0 <= 0.5
    assert example.states[-1, 0] == pytest.approx(x0 - x0**2)
    assert example.states[-1, 0] > 0.2 and example.margin > 0


def test_unknown_then_verified_by_splitting(tmp_path: Path) -> None:
    # order 1 bounds x - x^2 over [0, 0.5] by [0, 0.3125]; the truth is [0, 0.25]
    spec = load_spec(quadratic_map_spec(tmp_path, goal_hi=0.26))
    problem, settings = spec.to_problem(), spec.reach_settings()
    assert isinstance(reach(problem, settings).verdict, Unknown)
    split = reach_with_splitting(problem, settings, budget=16)
    assert isinstance(split.verdict, Verified)
    assert split.leaves_lo.shape[0] > 1 and split.boxes_analysed <= 16
    assert split.upper[1, 0] <= 0.26
    # the leaves tile the initial box
    assert split.leaves_lo.min() == 0.0 and split.leaves_hi.max() == 0.5
    assert np.isclose(np.sum(split.leaves_hi - split.leaves_lo), 0.5)
    # too small a budget: still unknown, never a guess
    assert isinstance(reach_with_splitting(problem, settings, budget=1).verdict, Unknown)


def test_split_widest_relative_to_scale() -> None:
    lo, hi = np.array([[0.0, 0.0]]), np.array([[1.0, 10.0]])
    a_lo, a_hi = split_widest(lo, hi, np.array([0.5, 100.0]))
    np.testing.assert_array_equal(a_lo, [[0.0, 0.0], [0.5, 0.0]])
    np.testing.assert_array_equal(a_hi, [[0.5, 10.0], [1.0, 10.0]])


def test_integration_failure_is_unknown_with_reason() -> None:
    dynamics = ExpressionDynamics(("x",), ("u",), "ode", ("x^2",), ())
    from shield.reach.expressions import compile_expression

    dynamics = replace(dynamics, compiled=(compile_expression("x^2 + u", ["x", "u"]),))
    network = Network((Layer(np.zeros((1, 1)), np.zeros(1), "affine"),))
    problem = ClosedLoopProblem(
        dynamics, network, (0,), np.array([1.0]), np.array([1.0]), 2.0, 2,
        properties=(GoalBox(2, np.array([-10.0]), np.array([10.0])),),
    )  # fmt: skip
    result = reach(problem, replace(FAST, max_halvings=3))
    assert isinstance(result.verdict, Unknown)
    assert "not validated" in result.verdict.reason


@pytest.fixture(scope="module")
def b1():
    path = BENCHMARKS / "b1-relu.json"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return replace(load_spec(path).to_problem(), steps=8, properties=())


def test_observation_noise_widens_and_stays_sound(b1) -> None:
    noisy = replace(b1, observation_noise=np.array([0.01, 0.01]))
    clean_result, noisy_result = reach(b1, FAST), reach(noisy, FAST)
    assert np.all(noisy_result.lower[1:] <= clean_result.lower[1:] + 1e-12)
    assert np.all(noisy_result.upper[1:] >= clean_result.upper[1:] - 1e-12)
    assert np.sum(noisy_result.upper[-1] - noisy_result.lower[-1]) > np.sum(
        clean_result.upper[-1] - clean_result.lower[-1]
    )
    rng = np.random.default_rng(2)
    starts = sample_initial_states(b1.initial_lo, b1.initial_hi, 100, rng)
    noise = rng.uniform(-1, 1, (b1.steps, starts.shape[0], 2)) * 0.01
    noise[:, :4] = np.sign(noise[:, :4]) * 0.01  # some at the noise box's corners
    runs = simulate_batch(noisy, starts, substeps=20, noise=noise)
    for step in range(b1.steps + 1):
        index = np.nonzero(runs.step_of_sample == step)[0][-1]
        points = runs.states[:, index]
        assert np.all(points >= noisy_result.lower[step] - 1e-6)
        assert np.all(points <= noisy_result.upper[step] + 1e-6)


def test_first_control_is_used_for_step_one_only(b1) -> None:
    command = np.array([-3.0])
    fixed = replace(b1, first_control=command, steps=3)
    result = reach(fixed, FAST)
    runs = simulate_precise(fixed, sample_initial_states(b1.initial_lo, b1.initial_hi, 10,
                                                         np.random.default_rng(0)))  # fmt: skip
    policy = reach(replace(b1, steps=3), FAST)
    assert not np.allclose(result.upper[1], policy.upper[1])
    for step in range(4):
        index = np.nonzero(runs.step_of_sample == step)[0][-1]
        assert np.all(runs.states[:, index] >= result.lower[step] - 1e-9)
        assert np.all(runs.states[:, index] <= result.upper[step] + 1e-9)


def test_reach_batch_matches_single_boxes(b1) -> None:
    lo = np.array([[0.8, 0.5], [0.85, 0.55]])
    hi = np.array([[0.85, 0.55], [0.9, 0.6]])
    batch = reach_batch(b1, lo, hi, FAST)
    assert len(batch.verdicts) == 2 and batch.lower.shape == (2, b1.steps + 1, 2)
    for b in range(2):
        single = reach(replace(b1, initial_lo=lo[b], initial_hi=hi[b]), FAST)
        np.testing.assert_allclose(batch.lower[b], single.lower, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(batch.upper[b], single.upper, rtol=1e-9, atol=1e-12)


class ThresholdCheck:
    """Safe while x0 < limit."""

    def __init__(self, limit: float) -> None:
        self.limit = limit

    def check(self, box_lo: np.ndarray, box_hi: np.ndarray) -> str:
        if box_hi[0] < self.limit:
            return "safe"
        return "unsafe" if box_lo[0] >= self.limit else "unknown"


def test_safe_set_hook_and_avoid_boxes(b1) -> None:
    settings = replace(FAST, search="unproven")
    # x0 rises from 0.9 to about 1.05 within the first steps
    assert isinstance(
        reach(replace(b1, properties=(SafeSetProperty(ThresholdCheck(2.0)),)), settings).verdict,
        Verified,
    )
    violated = reach(replace(b1, properties=(SafeSetProperty(ThresholdCheck(1.0)),)), settings)
    assert isinstance(violated.verdict, Violated)
    assert violated.verdict.counterexample.states[:, 0].max() >= 1.0
    far = AvoidBox(np.array([5.0, 5.0]), np.array([6.0, 6.0]))
    assert isinstance(reach(replace(b1, properties=(far,)), settings).verdict, Verified)
    on_path = AvoidBox(np.array([0.95, -np.inf]), np.array([np.inf, np.inf]))
    verdict = reach(replace(b1, properties=(on_path,)), settings).verdict
    assert isinstance(verdict, Violated)


def test_symbolic_remainder_is_tighter_than_plain(b1) -> None:
    symbolic = reach(b1, FAST)
    plain = reach(b1, replace(FAST, symbolic_remainder=False))
    width_symbolic = symbolic.upper[-1] - symbolic.lower[-1]
    width_plain = plain.upper[-1] - plain.lower[-1]
    assert np.all(width_symbolic < width_plain)
    # both sound: every plain box contains the true set, so it contains the sampled one
    assert np.all(plain.lower[-1] <= symbolic.upper[-1])


def test_discrete_always_checks_the_initial_instant(tmp_path: Path) -> None:
    data = json.loads(quadratic_map_spec(tmp_path, 1.0).read_text())
    data["dynamics"]["rhs"]["x"] = "0.5 + u"  # x_1 = 0.5 >= 0.1, but x_0 may be 0
    data.pop("goal")
    data["always"] = ["x >= 0.1"]
    path = tmp_path / "always.json"
    path.write_text(json.dumps(data))
    spec = load_spec(path)
    result = reach(spec.to_problem(), spec.reach_settings())
    assert isinstance(result.verdict, Violated)
    assert result.verdict.counterexample.step == 0
    assert result.verdict.counterexample.initial_state[0] < 0.1
