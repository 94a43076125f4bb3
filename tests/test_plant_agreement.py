"""One definition, three number types: floats, batched arrays and Taylor models agree.

Also: Taylor-model enclosures of the derivative over a box contain the sampled derivatives
(what the verifier relies on when it integrates state_derivative on Taylor models).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant.dynamics import BlueROVDynamics, state_derivative
from shield.plant.numpy_ops import PLANT_NUMPY_OPS
from shield.plant.params import load_vehicle
from shield.plant.simulate import MATH_OPS
from shield.reach import NUMPY_OPS, TM_OPS, TaylorModel, bound, evaluate

PARAMS = load_vehicle()
STATE_LO = np.array([-2.5, -0.5, -0.4, -1.0, -1.2, -0.6, -0.6, -0.8])
STATE_HI = -STATE_LO


def _random(rng, n):
    return rng.uniform(STATE_LO, STATE_HI, (n, 8)), rng.uniform(-1, 1, (n, 4))


def test_floats_arrays_and_point_taylor_models_agree():
    rng = np.random.default_rng(0)
    states, commands = _random(rng, 64)
    batched = np.array(state_derivative(states.T, commands.T, PARAMS, PLANT_NUMPY_OPS)).T
    shared = np.array(state_derivative(states.T, commands.T, PARAMS, NUMPY_OPS)).T
    np.testing.assert_array_equal(batched, shared)
    tm = TaylorModel.from_box(states, states, 2)  # point models, batch (64, 8)
    tm_derivative = state_derivative([tm[..., i] for i in range(8)], commands.T, PARAMS, TM_OPS)
    for i in range(64):
        floats = state_derivative(list(states[i]), list(commands[i]), PARAMS, MATH_OPS)
        np.testing.assert_allclose(batched[i], floats, rtol=1e-14, atol=1e-15)
    for j, component in enumerate(tm_derivative):
        lo, hi = bound(component)
        assert np.all(lo <= batched[:, j]) and np.all(batched[:, j] <= hi)
        assert np.all(hi - lo <= 1e-12 * (1 + np.abs(batched[:, j])))


def test_dynamics_protocol_wraps_the_same_function():
    dynamics = BlueROVDynamics(PARAMS)
    assert (dynamics.n_states, dynamics.n_controls, dynamics.kind) == (8, 4, "ode")
    s = [0.1, 0.2, 0.0, 0.3, 0.4, -0.1, 0.05, 0.1]
    c = [0.2, -0.3, 0.1, 0.5]
    assert dynamics.rhs(s, c, MATH_OPS) == state_derivative(s, c, PARAMS, MATH_OPS)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.001, 0.2))
def test_taylor_model_derivative_encloses_sampled_derivatives(seed, width):
    rng = np.random.default_rng(seed)
    centre, command = _random(rng, 1)
    lo = centre - width
    hi = centre + width
    tm = TaylorModel.from_box(lo, hi, 3)  # batch (1, 8): model i = mid_i + rad_i t_i
    command_tm = list(command[0])
    derivative = state_derivative([tm[..., i] for i in range(8)], command_tm, PARAMS, TM_OPS)
    t = rng.uniform(-1, 1, (200, 1, 8))
    points = 0.5 * (lo + hi) + 0.5 * (hi - lo) * t[:, 0, :]
    truth = np.array(state_derivative(points.T, command[0], PARAMS, NUMPY_OPS)).T  # (200, 8)
    for j, component in enumerate(derivative):
        value = evaluate(component, t)  # (200, 1): polynomial part at the sample points
        slack = 1e-12 * (1 + np.abs(truth[:, j]))
        assert np.all(truth[:, j] >= value[:, 0] + component.rem_lo[0] - slack)
        assert np.all(truth[:, j] <= value[:, 0] + component.rem_hi[0] + slack)
        box_lo, box_hi = bound(component)
        assert np.all((box_lo <= truth[:, j]) & (truth[:, j] <= box_hi))
