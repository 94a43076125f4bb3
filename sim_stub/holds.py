"""The stub's stand-ins for ArduSub's hold controllers (ALT_HOLD, POSHOLD) at neutral sticks.

One law for the stub (vehicle_sim.VehicleSim) and for benchmarks/bench_deadman.py, vectorised
over rows of states (B, 8) or one state (8,): the docking state x, y, z, psi, u, v, w, r in the
cage frame (x into the cage, z down; u, v, w the body velocities, r the yaw rate).

- depth hold: heave = kp_z (z_target - z) - kd_z w, clamped to [-1, 1];
- position hold (POSHOLD, with a position source such as a DVL): the position error rotated
  into the body frame, e_b = R(psi)^T (p_target - p), then surge / sway = kp e_b - kd (u, v) and
  yaw = kp_psi wrap(psi_target - psi) - kd_psi r, each clamped to +- max_command (a share of
  full thrust, standing in for the limits of ArduSub's position controller).

These are not ArduSub's controllers (its PSC / attitude loops are more elaborate); they brake
and hold the way a tuned position hold does, which is what the dead-man's figures depend on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HoldGains", "depth_hold_heave", "position_hold_command"]


@dataclass(frozen=True)
class HoldGains:
    """Gains per unit of the normalised command: depth [1/m, s/m]; position [1/m, s/m]; yaw
    [1/rad, s/rad]; max_command: the clamp of the horizontal and yaw outputs, (0, 1]."""

    depth_kp: float = 2.0
    depth_kd: float = 1.0
    position_kp: float = 1.5
    position_kd: float = 2.0
    yaw_kp: float = 1.0
    yaw_kd: float = 0.5
    max_command: float = 0.5


def depth_hold_heave(state: np.ndarray, z_target: np.ndarray | float, gains: HoldGains):
    """heave = kp_z (z_target - z) - kd_z w in [-1, 1]; state (..., 8)."""
    state = np.asarray(state, dtype=float)
    heave = gains.depth_kp * (z_target - state[..., 2]) - gains.depth_kd * state[..., 6]
    return np.clip(heave, -1.0, 1.0)


def position_hold_command(state: np.ndarray, target: np.ndarray, gains: HoldGains) -> np.ndarray:
    """(surge, sway, heave, yaw) (..., 4) holding `target` = (x, y, z, psi) (..., 4)."""
    state = np.asarray(state, dtype=float)
    target = np.asarray(target, dtype=float)
    ex = target[..., 0] - state[..., 0]
    ey = target[..., 1] - state[..., 1]
    cos_psi, sin_psi = np.cos(state[..., 3]), np.sin(state[..., 3])
    # e_b = R(psi)^T e: the error in the body frame
    error_surge = cos_psi * ex + sin_psi * ey
    error_sway = -sin_psi * ex + cos_psi * ey
    limit = gains.max_command
    surge = np.clip(
        gains.position_kp * error_surge - gains.position_kd * state[..., 4], -limit, limit
    )
    sway = np.clip(
        gains.position_kp * error_sway - gains.position_kd * state[..., 5], -limit, limit
    )
    yaw_error = np.remainder(target[..., 3] - state[..., 3] + np.pi, 2.0 * np.pi) - np.pi
    yaw = np.clip(gains.yaw_kp * yaw_error - gains.yaw_kd * state[..., 7], -limit, limit)
    heave = depth_hold_heave(state, target[..., 2], gains)
    return np.stack([surge, sway, heave, yaw], axis=-1)
