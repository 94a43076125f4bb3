"""Model sanity of the BlueROV2 dynamics: still water, terminal speeds, energy, signs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant.dynamics import kinetic_energy, state_derivative
from shield.plant.numpy_ops import PLANT_NUMPY_OPS
from shield.plant.params import load_vehicle
from shield.plant.simulate import MATH_OPS, rk4_period

PARAMS = load_vehicle()


def _run(state0, command, seconds, params=PARAMS, dt=0.1):
    s = list(map(float, state0))
    for _ in range(round(seconds / dt)):
        s = rk4_period(s, command, params, dt, 5, MATH_OPS)
    return np.array(s)


def _terminal_speed(force: float, linear: float, quadratic: float) -> float:
    """Positive root of force + linear*u + quadratic*u^2 = 0 (linear, quadratic < 0)."""
    return (-linear - math.sqrt(linear**2 - 4 * quadratic * force)) / (2 * quadratic)


def test_neutral_command_only_drifts_up_with_net_buoyancy():
    final = _run([0.0] * 8, [0.0] * 4, 20.0)
    assert np.all(np.abs(final[[0, 1, 3, 4, 5, 7]]) < 1e-12)
    # terminal heave speed where damping balances the net buoyancy (upwards, w < 0)
    w_term = -_terminal_speed(
        PARAMS.net_buoyancy_n, PARAMS.linear_damping[2], PARAMS.quadratic_damping[2]
    )
    assert final[6] == pytest.approx(w_term, rel=1e-3)
    assert -0.1 < w_term < 0.0  # "nearly still": a few cm/s
    assert -2.0 < final[2] < 0.0


def test_full_surge_reaches_the_terminal_speed_of_the_right_order():
    final = _run([0.0] * 8, [1.0, 0.0, 0.0, 0.0], 20.0)
    u_term = _terminal_speed(
        PARAMS.axis_max[0], PARAMS.linear_damping[0], PARAMS.quadratic_damping[0]
    )
    assert final[4] == pytest.approx(u_term, rel=1e-4)
    assert 0.9 < u_term < 1.6
    assert final[0] > 15.0  # moved forward along C's x at psi = 0


def test_commands_act_with_the_contract_signs():
    for axis, state_index in ((0, 4), (1, 5), (2, 6), (3, 7)):
        command = [0.0] * 4
        command[axis] = 0.5
        d = state_derivative([0.0] * 8, command, PARAMS, MATH_OPS)
        assert d[state_index] > 0.0  # surge fwd, sway stbd, heave down, yaw clockwise


def test_kinematics_rotate_body_velocity_into_the_cage_frame():
    state = [0.0, 0.0, 0.0, math.pi / 2, 1.0, 0.0, 0.3, 0.2]
    d = state_derivative(state, [0.0] * 4, PARAMS, MATH_OPS)
    # psi = +90 deg: body x points along C's +y
    assert d[0] == pytest.approx(0.0, abs=1e-15)
    assert d[1] == pytest.approx(1.0)
    assert d[2] == 0.3 and d[3] == 0.2


velocity = st.floats(-2.0, 2.0)


@settings(max_examples=200, deadline=None)
@given(st.tuples(velocity, velocity, velocity, st.floats(-1.5, 1.5), st.floats(-3.2, 3.2)))
def test_damping_dissipates_mechanical_energy(sample):
    """d/dt (T + V) = nu . M nu' + (B - W) w = -nu^T D(nu) nu <= 0 with zero thrust."""
    u, v, w, r, psi = sample
    state = [0.0, 0.0, 0.0, psi, u, v, w, r]
    d = state_derivative(state, [0.0] * 4, PARAMS, MATH_OPS)
    M = PARAMS.rigid_plus_added
    power = sum(Mi * nu * dnu for Mi, nu, dnu in zip(M, (u, v, w, r), d[4:], strict=True))
    # potential of net buoyancy in z-down coordinates: V = (B - W) z
    power += PARAMS.net_buoyancy_n * w
    dissipation = sum(
        -(lin * nu * nu + quad * abs(nu) * nu * nu)
        for lin, quad, nu in zip(
            PARAMS.linear_damping, PARAMS.quadratic_damping, (u, v, w, r), strict=True
        )
    )
    assert power == pytest.approx(-dissipation, rel=1e-9, abs=1e-9)
    assert power <= 1e-12


def test_kinetic_energy_decays_without_thrust_or_buoyancy():
    params = dataclasses.replace(PARAMS, net_buoyancy_n=0.0)
    rng = np.random.default_rng(3)
    states = rng.uniform(-1, 1, size=(64, 8))
    energies = [kinetic_energy(states, params)]
    for _ in range(30):
        comps = rk4_period(states.T, np.zeros((4, 64)), params, 0.1, 5, PLANT_NUMPY_OPS)
        states = np.stack(comps, axis=-1)
        energies.append(kinetic_energy(states, params))
    energies = np.array(energies)
    assert np.all(np.diff(energies, axis=0) < 0.0)
    assert np.all(energies[-1] < 0.05 * energies[0])


def test_allocation_is_diagonal_and_never_saturates_in_the_command_cube():
    K = np.array(PARAMS.wrench)
    A = np.array(PARAMS.allocation)
    tau = PARAMS.thruster_max_force_n * K @ A
    np.testing.assert_allclose(tau, np.diag(PARAMS.axis_max), atol=1e-9)
    # per-thruster normalised outputs at every vertex of [-1, 1]^4 (the extremes of a linear map)
    vertices = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4)).reshape(4, -1)
    assert np.max(np.abs(A @ vertices)) <= 1.0 + 1e-12
