"""Vehicle-model prediction for the Kalman filter when the applied command is known.

The filter state s = (x, y, z, psi, x', y', z', psi') (cage-frame rates) is mapped to the
docking state d = (x, y, z, psi, u, v, w, r), integrated over dt with the ONE plant model
(shield.plant: state_derivative through its RK4 `rk4_period`, command held), and mapped back:
    s_k+1 = g(s_k, command) = to_cage(rk4(to_docking(s_k), command, dt))
The Jacobian G = dg/ds is taken by central differences (8 states, cheap next to the image
work). What the model cannot know (currents, thrust and drag errors) enters as white
acceleration noise of std model_accel_std ([filter] in configs/perception.toml).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["model_jacobian", "model_step", "to_cage_rates", "to_docking"]

RK4_SUBSTEPS = 2
JACOBIAN_STEP = 1e-5


def to_docking(s: np.ndarray) -> np.ndarray:
    """(x, y, z, psi, x', y', z', psi') -> (x, y, z, psi, u, v, w, r); u = R_z(psi)^T (x', y')."""
    c, sn = math.cos(s[3]), math.sin(s[3])
    return np.array(
        [s[0], s[1], s[2], s[3], c * s[4] + sn * s[5], -sn * s[4] + c * s[5], s[6], s[7]]
    )


def to_cage_rates(d: np.ndarray) -> np.ndarray:
    """(x, y, z, psi, u, v, w, r) -> cage rates; (x', y') = R_z(psi) (u, v)."""
    c, sn = math.cos(d[3]), math.sin(d[3])
    return np.array(
        [d[0], d[1], d[2], d[3], c * d[4] - sn * d[5], sn * d[4] + c * d[5], d[6], d[7]]
    )


def _plant():
    """The plant's RK4 over one period and its float ops (imported late: numpy-heavy)."""
    from shield.plant.simulate import MATH_OPS, rk4_period

    return rk4_period, MATH_OPS


def model_step(s: np.ndarray, command: np.ndarray, dt: float, vehicle) -> np.ndarray:
    """g(s, command): the filter state (8,) after dt [s] under the held command (4,)."""
    rk4_period, ops = _plant()
    d = rk4_period(
        [float(v) for v in to_docking(s)],
        [float(v) for v in command],
        vehicle,
        dt,
        RK4_SUBSTEPS,
        ops,
    )
    return to_cage_rates(np.asarray(d, dtype=np.float64))


def model_jacobian(s: np.ndarray, command: np.ndarray, dt: float, vehicle) -> np.ndarray:
    """G = dg/ds (8, 8) by central differences."""
    jacobian = np.empty((8, 8))
    for j in range(8):
        step = np.zeros(8)
        step[j] = JACOBIAN_STEP
        forward = model_step(s + step, command, dt, vehicle)
        backward = model_step(s - step, command, dt, vehicle)
        jacobian[:, j] = (forward - backward) / (2.0 * JACOBIAN_STEP)
    return jacobian
