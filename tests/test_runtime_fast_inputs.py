"""fast_reach's optional inputs (feedback, row_steps, goal codes), the sound saturation, and
the robust a priori enclosure: each checked against simulated trajectories of the real loop."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policy.actor import actor_network
from shield.plant import BlueROVDynamics, load_cage, load_vehicle
from shield.plant.box_check import CageCollisionCheck
from shield.plant.simulate import simulate
from shield.reach import affine_form as af
from shield.reach.network import network_forward
from shield.runtime.fast_reach import FastReachSettings, fast_reach

HALF = np.array([0.03, 0.03, 0.02, 0.03, 0.05, 0.05, 0.03, 0.05])
HOLD = 4  # simulation sub-periods per control period
NOISE = np.full(8, 0.02)
# u = sat(K (x + e) + o): surge pulls x back to -1.2 m, sway/yaw centre y and psi, depth held;
# big enough gains that the surge saturates over the start boxes below
GAIN = np.zeros((4, 8))
GAIN[0, [0, 4]] = -2.5, -1.5
GAIN[1, [1, 5]] = -1.5, -1.0
GAIN[2, [2, 6]] = -1.0, -0.8
GAIN[3, [3, 7]] = -1.2, -0.5
OFFSET = np.array([-2.5 * 1.2, 0.0, 0.034, 0.0])


@pytest.fixture(scope="module")
def plant():
    params, cage = load_vehicle(), load_cage()
    return params, BlueROVDynamics(params), CageCollisionCheck(cage).check_batch


def _simulate(x0, first, later_fn, steps, params, rng):
    """(K, HOLD * steps + 1, 8): `first` for the first period, then later_fn(seen states)."""
    calls = {"k": 0, "u": None}

    def controller(states: np.ndarray) -> np.ndarray:
        k = calls["k"]
        calls["k"] += 1
        if k % HOLD == 0:
            if k == 0:
                calls["u"] = np.tile(first, (len(states), 1))
            else:
                calls["u"] = later_fn(states + rng.uniform(-NOISE, NOISE, size=states.shape))
        return calls["u"]

    return simulate(x0, controller, steps * HOLD, params, dt_control=0.1 / HOLD, substeps=4,
                    record=True).states  # fmt: skip


def _starts(centre, rng, count=1000):
    x0 = rng.uniform(centre - HALF, centre + HALF, size=(count, 8))
    x0[:16] = centre + HALF * np.sign(rng.uniform(-1, 1, size=(16, 8)))  # corners
    return x0


def _assert_inside(states, result, row):
    for k in range(int(result.steps_done[row])):
        during = states[:, HOLD * k : HOLD * (k + 1) + 1].reshape(-1, 8)
        assert np.all(during >= result.period_lower[row, k]), (row, k)
        assert np.all(during <= result.period_upper[row, k]), (row, k)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4),
    st.lists(st.floats(0.0, 1.5), min_size=4, max_size=4),
    st.integers(0, 10_000),
)
def test_clip_unit_encloses_the_saturated_values_and_is_exact_inside(centre, spread, seed):
    rng = np.random.default_rng(seed)
    c = np.array(centre)
    g = rng.uniform(-1, 1, size=(4, 3)) * np.array(spread)[:, None] / 3
    form = af.Affine(c, g, np.array(spread) * 0.1)
    out = af.clip_unit(form)
    eps = rng.uniform(-1, 1, size=(500, 3))
    eps[:8] = np.sign(eps[:8])
    delta = rng.uniform(-1, 1, size=(500, 4))
    values = c + eps @ g.T + delta * form.r
    exact = np.clip(values, -1.0, 1.0)
    centre_out = out.c + eps @ out.g.T
    assert np.all(np.abs(exact - centre_out) <= out.r + 1e-12)
    lo, hi = form.bounds()
    inside = (lo >= -1) & (hi <= 1)
    np.testing.assert_array_equal(out.c[inside], form.c[inside])
    np.testing.assert_array_equal(out.r[inside], form.r[inside])
    # where it clips, the secant slope is below 1: the form varies less than the input
    clipped = ~inside & (hi > lo)
    assert np.all(np.abs(out.g[clipped]).sum(axis=-1) <= np.abs(g[clipped]).sum(axis=-1) + 1e-12)


def test_feedback_rows_are_sound_and_change_the_verdict(plant) -> None:
    """A row driving into the cage: held it is not proven; the feedback law (saturated surge
    back to x = -1.2 m) is verified; both rows' boxes contain simulated trajectories."""
    params, dynamics, check = plant
    centre = np.array([-0.75, 0.05, 0.0, 0.05, 0.25, 0.0, 0.0, 0.0])
    first = np.array([1.0, 0.0, 0.034, 0.3])
    lo, hi = np.tile(centre - HALF, (2, 1)), np.tile(centre + HALF, (2, 1))
    gain = np.stack([np.zeros((4, 8)), GAIN])
    offset = np.stack([np.zeros(4), OFFSET])
    result = fast_reach(dynamics, None, lo, hi, np.tile(first, (2, 1)), np.zeros(2, bool), 10,
                        0.1, NOISE, check, feedback=(gain, offset))  # fmt: skip
    assert not result.verified[0] and "cage" in result.reasons[0]
    assert result.verified[1], result.reasons[1]
    rng = np.random.default_rng(1)
    x0 = _starts(centre, rng)
    held = _simulate(x0, first, lambda seen: np.tile(first, (len(seen), 1)), 10, params, rng)
    fed = _simulate(x0, first, lambda s: np.clip(s @ GAIN.T + OFFSET, -1, 1), 10, params, rng)
    _assert_inside(held, result, 0)
    _assert_inside(fed, result, 1)
    # the law saturates over these boxes (the clip is exercised), and the vehicle backs off
    assert np.any(np.abs(x0 @ GAIN.T + OFFSET) > 1.0)
    assert result.period_upper[1, 6, 0] < result.period_upper[0, 6, 0] - 0.1


def test_feedback_shape_errors_say_what_is_wrong(plant) -> None:
    _, dynamics, check = plant
    lo, hi = -np.ones((2, 8)), np.ones((2, 8))
    with pytest.raises(ValueError, match="feedback: gain must be"):
        fast_reach(dynamics, None, lo, hi, np.zeros((2, 4)), np.zeros(2, bool), 3, 0.1, None,
                   check, feedback=(np.zeros((2, 4, 7)), np.zeros((2, 4))))  # fmt: skip
    with pytest.raises(ValueError, match="row_steps"):
        fast_reach(dynamics, None, lo, hi, np.zeros((2, 4)), np.zeros(2, bool), 3, 0.1, None,
                   check, row_steps=np.array([1, 4]))  # fmt: skip


def test_row_steps_verify_each_row_over_its_own_horizon(plant) -> None:
    """The same held command into the cage: proven for 5 steps, not for 10."""
    params, dynamics, check = plant
    centre = np.array([-0.75, 0.05, 0.0, 0.05, 0.25, 0.0, 0.0, 0.0])
    first = np.array([1.0, 0.0, 0.034, 0.3])
    lo, hi = np.tile(centre - HALF, (2, 1)), np.tile(centre + HALF, (2, 1))
    result = fast_reach(dynamics, None, lo, hi, np.tile(first, (2, 1)), np.zeros(2, bool), 10,
                        0.1, None, check, row_steps=np.array([5, 10]))  # fmt: skip
    assert result.verified[0] and result.steps_done[0] == 5 and result.reasons[0] == ""
    assert not result.verified[1] and result.steps_done[1] > 5
    assert np.all(np.isinf(result.period_lower[0, 5:]))  # nothing analysed after its horizon
    rng = np.random.default_rng(2)
    states = _simulate(_starts(centre, rng), first, lambda s: np.tile(first, (len(s), 1)), 10,
                       params, rng)  # fmt: skip
    _assert_inside(states, result, 0)
    _assert_inside(states, result, 1)


def test_goal_codes_finish_a_row_verified(plant) -> None:
    """A negative code (here: the whole box past x = -0.6 m) stops the row verified; without
    the goal the same row is not proven (it goes on into the cage)."""
    params, dynamics, check = plant
    centre = np.array([-0.75, 0.05, 0.0, 0.05, 0.25, 0.0, 0.0, 0.0])
    first = np.array([1.0, 0.0, 0.034, 0.3])

    def with_goal(box_lo, box_hi):
        codes = np.asarray(check(box_lo, box_hi)).copy()
        codes[(codes == 0) & (box_lo[:, 0] > -0.6)] = -1
        return codes

    lo, hi = (centre - HALF)[None], (centre + HALF)[None]
    plain = fast_reach(dynamics, None, lo, hi, first[None], np.zeros(1, bool), 10, 0.1, None, check)
    goal = fast_reach(dynamics, None, lo, hi, first[None], np.zeros(1, bool), 10, 0.1, None,
                      with_goal)  # fmt: skip
    assert not plain.verified[0] and not plain.goal_reached[0]
    assert goal.verified[0] and goal.goal_reached[0] and goal.steps_done[0] < 10
    assert goal.period_lower[0, goal.steps_done[0] - 1, 0] > -0.6
    rng = np.random.default_rng(3)
    states = _simulate(_starts(centre, rng), first, lambda s: np.tile(first, (len(s), 1)), 10,
                       params, rng)  # fmt: skip
    _assert_inside(states, goal, 0)


def test_wide_proposals_validate_and_stay_sound(plant) -> None:
    """A fast, turning approach (the policy's large command; coordinator probe5): the a priori
    enclosure of steps 1 and 2 validates (epsilon inflation, second-order test), and the boxes
    contain the simulated loop."""
    params, dynamics, check = plant
    network = actor_network()
    centre = np.array([-0.899, 0.253, 0.013, 0.053, 1.023, -0.429, 0.1, -0.252])
    half = np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
    first = network_forward(network, centre[None])[0]
    noise = np.full(8, 0.03)
    result = fast_reach(dynamics, network, (centre - half)[None], (centre + half)[None],
                        first[None], np.ones(1, bool), 10, 0.1, noise, check,
                        FastReachSettings())  # fmt: skip
    assert result.steps_done[0] >= 2
    assert "not validated at step 1" not in result.reasons[0]
    assert "not validated at step 2" not in result.reasons[0]
    rng = np.random.default_rng(4)
    x0 = rng.uniform(centre - half, centre + half, size=(1000, 8))
    x0[:16] = centre + half * np.sign(rng.uniform(-1, 1, size=(16, 8)))
    calls = {"k": 0, "u": None}

    def controller(states):
        if calls["k"] % HOLD == 0:
            if calls["k"] == 0:
                calls["u"] = np.tile(first, (len(states), 1))
            else:
                seen = states + rng.uniform(-noise, noise, size=states.shape)
                calls["u"] = network_forward(network, seen)
        calls["k"] += 1
        return calls["u"]

    states = simulate(x0, controller, 10 * HOLD, params, dt_control=0.1 / HOLD, substeps=4,
                      record=True).states  # fmt: skip
    finite = [k for k in range(int(result.steps_done[0]))
              if np.all(np.isfinite(result.period_lower[0, k]))]  # fmt: skip
    assert len(finite) >= 2
    for k in finite:
        during = states[:, HOLD * k : HOLD * (k + 1) + 1].reshape(-1, 8)
        assert np.all(during >= result.period_lower[0, k]) and np.all(
            during <= result.period_upper[0, k]
        ), k


def test_substeps_keep_the_controls_correlated_with_the_state(plant) -> None:
    """substeps = 4 with the network: generators are not reordered inside a period (the
    controls refer to the period start's columns), so the end boxes contain the loop."""
    params, dynamics, check = plant
    network = actor_network()
    centre = np.array([-1.6, 0.25, 0.05, 0.15, 0.25, 0.0, 0.0, 0.05])
    small = HALF * 0.2
    first = network_forward(network, centre[None])[0]
    result = fast_reach(dynamics, network, (centre - small)[None], (centre + small)[None],
                        first[None], np.ones(1, bool), 6, 0.1, None, check,
                        FastReachSettings(substeps=4, max_generators=8))  # fmt: skip
    assert result.steps_done[0] == 6 and np.all(np.isfinite(result.period_lower[0]))
    rng = np.random.default_rng(6)
    x0 = rng.uniform(centre - small, centre + small, size=(1000, 8))
    x0[:16] = centre + small * np.sign(rng.uniform(-1, 1, size=(16, 8)))
    calls = {"k": 0, "u": None}

    def controller(states):
        if calls["k"] % HOLD == 0:
            calls["u"] = (np.tile(first, (len(states), 1)) if calls["k"] == 0
                          else network_forward(network, states))  # fmt: skip
        calls["k"] += 1
        return calls["u"]

    states = simulate(x0, controller, 6 * HOLD, params, dt_control=0.1 / HOLD, substeps=4,
                      record=True).states  # fmt: skip
    for k in range(6):
        during = states[:, HOLD * k : HOLD * (k + 1) + 1].reshape(-1, 8)
        assert np.all(during >= result.period_lower[0, k]), k
        assert np.all(during <= result.period_upper[0, k]), k


def test_compiled_jets_enclose_the_solution_derivatives() -> None:
    """CompiledRhs(jet=3) contains x' = f, x'' = J f and x''' = d/dt x'' (nested central
    differences along the flow) at sample points of random state forms, held controls."""
    from shield.runtime.compiled_rhs import CompiledRhs
    from tests.test_runtime_fast_reach import random_state_forms

    params = load_vehicle()
    dynamics = BlueROVDynamics(params)
    rng = np.random.default_rng(7)
    batch, width = 3, 4
    state = random_state_forms(rng, batch, width)
    control = [af.Affine.constant(rng.uniform(-1, 1, batch), width) for _ in range(4)]
    jet = CompiledRhs(dynamics.rhs, 8, 4, jet=3)(state + control)
    step = 1e-4

    def f(x, u):
        return np.stack(dynamics.rhs(list(x.T), list(u.T)), axis=1)

    def second(x, u):  # x'' = J(x) f(x): the derivative of f along f
        v = f(x, u)
        return (f(x + step * v, u) - f(x - step * v, u)) / (2 * step)

    eps = rng.uniform(-1, 1, size=(400, width))
    for b in range(batch):
        x = np.stack([s.c[b] + eps @ s.g[b] + rng.uniform(-1, 1, 400) * s.r[b] for s in state], 1)
        u = np.tile([k.c[b] for k in control], (400, 1))
        v = f(x, u)
        third = (second(x + step * v, u) - second(x - step * v, u)) / (2 * step)
        for order, exact in enumerate((v, second(x, u), third)):
            for i in range(8):
                form = jet[8 * order + i]
                centre_value = form.c[b] + eps @ form.g[b]
                slack = 1e-12 if order == 0 else 1e-4 * (1 + np.abs(exact[:, i]))
                assert np.all(np.abs(exact[:, i] - centre_value) <= form.r[b] + slack), (order, i)
