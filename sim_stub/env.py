"""gymnasium environment `rovshield/BlueROVDock-v0`: the BlueROV2 docking into the cage.

Observation: the docking state (x, y, z, psi, u, v, w, r) as float32 (8,), cage frame C.
Action: the normalised command (surge, sway, heave, yaw) in [-1, 1]^4, held for one control
period (0.1 s by default, configs/profile.toml); values outside the box are saturated.
Initial states: uniform over the operational profile (configs/profile.toml).
Dynamics: shield.plant.state_derivative integrated with RK4 (shield.plant.rk4_period), the
same code the Monte Carlo simulator and the verifier use.

Reward (as in the paper, safety is deliberately NOT part of it):
    r_k = progress_gain * (d_{k-1} - d_k) - time_penalty + docking_bonus * [docked]
          - effort_penalty * |a_k|^2 - action_change_penalty * |a_k - a_{k-1}|^2
with d = |position - dock goal| + yaw_weight * |psi|, a_k the saturated command of step k
(a_0 = 0 after a reset). The two control-effort terms are ordinary effort shaping: they make
the command vary smoothly with the state (a bang-bang policy cannot be verified by the shield).
The episode terminates on docking (bonus), on collision with a wall (no bonus, no penalty),
or when the vehicle strays farther than max_distance_m from the goal; it is truncated after
max_steps.
info["outcome"] is "running", "docked", "collision", "lost" or "timeout".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from shield.plant.geometry import CageGeometry, body_collides, is_docked, load_cage
from shield.plant.params import VehicleParams, load_vehicle
from shield.plant.profile import OperationalProfile, load_profile
from shield.plant.simulate import MATH_OPS, rk4_period
from shield.plant.state import N_COMMANDS, N_STATES

__all__ = ["BlueROVDockEnv", "RewardSettings"]


@dataclass(frozen=True)
class RewardSettings:
    """Reward shaping: progress [1/m], time penalty per step, docking bonus, yaw weight [m/rad],
    control effort per step (on |a|^2 and on |a_k - a_{k-1}|^2, commands in [-1, 1]^4)."""

    progress_gain: float = 10.0
    time_penalty: float = 0.05
    docking_bonus: float = 50.0
    yaw_weight: float = 0.3
    max_distance_m: float = 6.0
    effort_penalty: float = 0.1
    action_change_penalty: float = 0.2

    def __post_init__(self) -> None:
        for name in ("effort_penalty", "action_change_penalty", "time_penalty"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"RewardSettings.{name} must be finite and >= 0, got {value}")


class BlueROVDockEnv(gym.Env):
    """BlueROV2 docking env; see the module docstring for spaces, reward and termination."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        profile: OperationalProfile | str | Path | None = None,
        vehicle: VehicleParams | str | Path | None = None,
        cage: CageGeometry | str | Path | None = None,
        reward: RewardSettings | None = None,
    ) -> None:
        self.profile = profile if isinstance(profile, OperationalProfile) else load_profile(profile)
        self.vehicle = vehicle if isinstance(vehicle, VehicleParams) else load_vehicle(vehicle)
        self.cage = cage if isinstance(cage, CageGeometry) else load_cage(cage)
        self.reward_settings = reward or RewardSettings()
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(N_STATES,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(N_COMMANDS,), dtype=np.float32)
        self._goal = self.cage.dock_goal
        self._state: list[float] = [0.0] * N_STATES
        self._steps = 0
        self._distance = 0.0
        self._previous_command = [0.0] * N_COMMANDS

    @property
    def state(self) -> np.ndarray:
        """The true docking state (8,) float64."""
        return np.array(self._state)

    def _goal_distance(self, s: list[float]) -> float:
        gx, gy, gz = self._goal
        position = math.sqrt((s[0] - gx) ** 2 + (s[1] - gy) ** 2 + (s[2] - gz) ** 2)
        return position + self.reward_settings.yaw_weight * abs(s[3])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw an initial state from the profile (or options["initial_state"], (8,))."""
        super().reset(seed=seed)
        if options and "initial_state" in options:
            initial = np.asarray(options["initial_state"], dtype=float)
            if initial.shape != (N_STATES,) or not np.all(np.isfinite(initial)):
                raise ValueError(
                    f"options['initial_state'] must be 8 finite numbers, got {initial}"
                )
        else:
            initial = self.profile.sample(self.np_random)
        self._state = [float(v) for v in initial]
        self._steps = 0
        self._distance = self._goal_distance(self._state)
        self._previous_command = [0.0] * N_COMMANDS
        return self._observation(), {"outcome": "running"}

    def _observation(self) -> np.ndarray:
        return np.asarray(self._state, dtype=np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        command = np.asarray(action, dtype=float).reshape(-1)
        if command.shape != (N_COMMANDS,) or not np.all(np.isfinite(command)):
            raise ValueError(f"action must be {N_COMMANDS} finite numbers, got {action!r}")
        command = [float(c) for c in np.clip(command, -1.0, 1.0)]
        collided = [False]

        def check(components: list[float]) -> None:
            if not collided[0] and bool(body_collides(np.asarray(components), self.cage)):
                collided[0] = True

        p = self.profile
        self._state = rk4_period(
            self._state, command, self.vehicle, p.control_period_s, p.substeps, MATH_OPS, check
        )
        self._steps += 1
        rs = self.reward_settings
        distance = self._goal_distance(self._state)
        reward = rs.progress_gain * (self._distance - distance) - rs.time_penalty
        # control effort: -c_e |a_k|^2 - c_d |a_k - a_{k-1}|^2
        effort = sum(c * c for c in command)
        change = sum((c - b) ** 2 for c, b in zip(command, self._previous_command, strict=True))
        reward -= rs.effort_penalty * effort + rs.action_change_penalty * change
        self._previous_command = command
        self._distance = distance
        terminated = False
        if not all(math.isfinite(v) for v in self._state):
            raise FloatingPointError(f"simulation diverged: state {self._state}")
        if collided[0]:
            outcome, terminated = "collision", True
        elif bool(is_docked(np.asarray(self._state), self.cage)):
            outcome, terminated = "docked", True
            reward += rs.docking_bonus
        elif distance > rs.max_distance_m:
            outcome, terminated = "lost", True
        else:
            outcome = "running"
        truncated = not terminated and self._steps >= p.max_steps
        if truncated:
            outcome = "timeout"
        info = {"outcome": outcome, "time_s": self._steps * p.control_period_s}
        return self._observation(), float(reward), terminated, truncated, info
