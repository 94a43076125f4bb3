"""The batched simulator: agreement with single-vehicle stepping, events, freezing, errors."""

from __future__ import annotations

import numpy as np
import pytest

from shield.plant.geometry import body_collides, is_docked, load_cage
from shield.plant.params import load_vehicle
from shield.plant.simulate import MATH_OPS, rk4_period, simulate

PARAMS = load_vehicle()
CAGE = load_cage()


def _policy(states: np.ndarray) -> np.ndarray:
    """A simple PD docking controller (numpy, batched), saturating on purpose (gains > 1)."""
    x, y, z, psi, u, v, w, r = states.T
    goal = CAGE.dock_goal[0]
    return np.column_stack([1.5 * (goal - x) - 2 * u, -3 * y - 2 * v, -3 * z - 2 * w, -2 * psi - r])


def test_batched_rollouts_equal_single_vehicle_float_rollouts():
    rng = np.random.default_rng(0)
    state0 = np.column_stack([rng.uniform(-2.5, -1.2, 6), rng.uniform(-0.3, 0.3, (6, 7))])
    result = simulate(state0, _policy, 30, PARAMS)
    for i in range(6):
        s = list(state0[i])
        for k in range(30):
            command = np.clip(_policy(np.array(s)[None])[0], -1, 1)
            s = rk4_period(s, list(command), PARAMS, 0.1, 5, MATH_OPS)
            np.testing.assert_allclose(result.states[i, k + 1], s, rtol=1e-12, atol=1e-12)
    assert result.commands.shape == (6, 30, 4)
    assert np.all(np.abs(result.commands) <= 1.0)


def test_events_are_detected_and_vehicles_freeze():
    state0 = np.zeros((3, 8))
    state0[0, 0] = -1.5  # docks under the PD controller
    state0[1, [0, 4]] = (0.6, 0.8)  # inside, nose 3 cm from the back wall, moving at 0.8 m/s
    state0[2, 0] = -30.0  # too far to arrive within 150 steps: a timeout
    result = simulate(state0, _policy, 150, PARAMS, cage=CAGE)
    assert result.docked.tolist() == [True, False, False]
    assert result.collided.tolist() == [False, True, False]
    k = result.collision_step[1]
    assert k == 1
    assert np.array_equal(result.states[1, k], result.states[1, -1])  # frozen after the event
    assert np.all(result.commands[1, k:] == 0.0)
    d = result.docked_step[0]
    assert is_docked(result.states[0, d], CAGE)
    assert not is_docked(result.states[0, d - 1], CAGE)
    assert np.array_equal(result.states[0, d], result.final_states[0])
    assert np.array_equal(result.final_states, result.states[:, -1])
    # skipping finished vehicles changes nothing for a stateless policy
    skipping = simulate(state0, _policy, 150, PARAMS, cage=CAGE, skip_finished=True)
    np.testing.assert_array_equal(skipping.states, result.states)
    np.testing.assert_array_equal(skipping.commands, result.commands)
    # vehicles are simulated independently: the batch equals one-vehicle runs
    for i in range(3):
        alone = simulate(state0[i : i + 1], _policy, 150, PARAMS, cage=CAGE)
        np.testing.assert_array_equal(alone.states[0], result.states[i])
    assert not body_collides(result.states[1, 0], CAGE)  # it starts clear of the wall


def test_large_batch_without_recording():
    state0 = np.tile([-2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], (20_000, 1))
    state0[:, 1] = np.linspace(-0.4, 0.4, 20_000)
    result = simulate(state0, _policy, 3, PARAMS, cage=CAGE, record=False)
    assert result.states is None
    assert result.final_states.shape == (20_000, 8)
    assert np.all(result.final_states[:, 0] > -2.0)


@pytest.mark.parametrize(
    ("state0", "policy", "match"),
    [
        (np.zeros((2, 7)), _policy, "shape"),
        (np.full((2, 8), np.nan), _policy, "non-finite"),
        (np.zeros((2, 8)), lambda s: np.full((2, 4), np.inf), "non-finite"),
        (np.zeros((2, 8)), lambda s: np.zeros((3, 4)), "policy_fn"),
    ],
)
def test_bad_input_is_rejected(state0, policy, match):
    with pytest.raises(ValueError, match=match):
        simulate(state0, policy, 2, PARAMS)
