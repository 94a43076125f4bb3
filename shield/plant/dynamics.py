"""The ONE definition of the BlueROV2 4-DOF dynamics (Fossen form), generic over number types.

    M nu' + C(nu) nu + D(nu) nu + g = tau,     eta' = J(psi) nu
with nu = (u, v, w, r), eta = (x, y, z, psi) in the cage frame C (z down), roll = pitch = 0.

    M      = diag(m + a_u, m + a_v, m + a_w, I_z + a_r)        (rigid body + added mass)
    C(nu)nu: rigid body  m (-v r, u r, 0, 0); added mass (-a_v v r, a_u u r, 0, (a_v - a_u) u v)
    D(nu)nu = -(X_u u + X_uu |u|u, ..., N_r r + N_rr |r|r)      (X_u, X_uu, ... <= 0)
    g       = (0, 0, -(B - W), 0)                               (net buoyancy pushes up, -z)
    tau     = axis_max * command                                (linear allocation, params.py)

`state_derivative` uses only +, -, * and ops.sin / ops.cos / ops.signed_square, so the same
code runs on floats, batched numpy arrays and Taylor models (ops = shield.reach.TM_OPS). The
command must lie in [-1, 1]^4 (callers saturate it: `saturate_command`); inside the cube the
allocation never saturates a thruster, so no clip is needed here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from shield.plant.numpy_ops import PLANT_NUMPY_OPS
from shield.plant.params import VehicleParams
from shield.plant.state import N_COMMANDS, N_STATES

__all__ = ["state_derivative", "BlueROVDynamics", "saturate_command", "kinetic_energy"]


def state_derivative(
    state: Sequence[Any], command: Sequence[Any], params: VehicleParams, ops: Any
) -> list[Any]:
    """d/dt of the docking state.

    state: 8 components (x, y, z, psi, u, v, w, r), each a float, an array (any common
    shape, batched) or a Taylor model; command: 4 components (surge, sway, heave, yaw) in
    [-1, 1]; ops: namespace with sin, cos, signed_square. Returns the 8 derivative components
    [m/s, m/s, m/s, rad/s, m/s^2, m/s^2, m/s^2, rad/s^2] of the same type.
    """
    _x, _y, _z, psi, u, v, w, r = state
    c_surge, c_sway, c_heave, c_yaw = command
    m = params.mass_kg
    a_u, a_v, a_w, a_r = params.added_mass
    X_u, Y_v, Z_w, N_r = params.linear_damping
    X_uu, Y_vv, Z_ww, N_rr = params.quadratic_damping
    F_surge, F_sway, F_heave, N_yaw = params.axis_max
    M_u, M_v, M_w, M_r = params.rigid_plus_added

    cos_psi = ops.cos(psi)
    sin_psi = ops.sin(psi)
    # eta' = J(psi) nu
    x_dot = u * cos_psi - v * sin_psi
    y_dot = u * sin_psi + v * cos_psi
    z_dot = w
    psi_dot = r

    # (m + a_u) u' = X + (m + a_v) v r + X_u u + X_uu |u| u
    u_dot = (F_surge * c_surge + (m + a_v) * (v * r) + X_u * u + X_uu * ops.signed_square(u)) * (
        1.0 / M_u
    )
    # (m + a_v) v' = Y - (m + a_u) u r + Y_v v + Y_vv |v| v
    v_dot = (F_sway * c_sway - (m + a_u) * (u * r) + Y_v * v + Y_vv * ops.signed_square(v)) * (
        1.0 / M_v
    )
    # (m + a_w) w' = Z - (B - W) + Z_w w + Z_ww |w| w
    w_dot = (F_heave * c_heave - params.net_buoyancy_n + Z_w * w + Z_ww * ops.signed_square(w)) * (
        1.0 / M_w
    )
    # (I_z + a_r) r' = N + (a_u - a_v) u v + N_r r + N_rr |r| r   (Munk moment)
    r_dot = (N_yaw * c_yaw + (a_u - a_v) * (u * v) + N_r * r + N_rr * ops.signed_square(r)) * (
        1.0 / M_r
    )
    return [x_dot, y_dot, z_dot, psi_dot, u_dot, v_dot, w_dot, r_dot]


def saturate_command(command: np.ndarray) -> np.ndarray:
    """Clip a numeric command (..., 4) into [-1, 1]^4; non-finite values raise ValueError."""
    command = np.asarray(command, dtype=float)
    if command.shape[-1] != N_COMMANDS:
        raise ValueError(f"command must have {N_COMMANDS} components, got shape {command.shape}")
    if not np.all(np.isfinite(command)):
        raise ValueError(f"command has non-finite values: {command}")
    return np.clip(command, -1.0, 1.0)


def kinetic_energy(state: np.ndarray, params: VehicleParams) -> np.ndarray:
    """T = 1/2 nu^T M nu [J] for states (..., 8) (M includes added mass)."""
    nu = np.asarray(state)[..., 4:8]
    return 0.5 * np.sum(np.asarray(params.rigid_plus_added) * nu * nu, axis=-1)


class BlueROVDynamics:
    """The closed-loop `Dynamics` protocol (contract section 4) over `state_derivative`."""

    n_states = N_STATES
    n_controls = N_COMMANDS
    kind = "ode"

    def __init__(self, params: VehicleParams) -> None:
        self.params = params

    def rhs(self, state: Sequence[Any], control: Sequence[Any], ops: Any = None) -> list[Any]:
        """Derivative of the 8 states under the 4 controls (ops defaults to numpy)."""
        return state_derivative(
            state, control, self.params, PLANT_NUMPY_OPS if ops is None else ops
        )
