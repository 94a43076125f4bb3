"""The simulated vehicle: ArduSub's arming, modes and failsafes over the BlueROV2 plant.

No I/O and no wall clock: `VehicleSim.step()` advances simulated time by one physics step;
the MAVLink endpoint (sim_stub/mavlink_endpoint.py) feeds it pilot input, GCS heartbeats and
commands, and paces it against the wall clock with the speed-up factor. Deterministic: the
same seed and the same inputs at the same steps give the same trajectory.

Dynamics and cage come from shield.plant (state_derivative through its RK4 `rk4_period`,
body_collides, is_docked): nothing here models the vehicle. On a collision the stub stops
the vehicle where it was before the step (position kept, velocities zeroed) and reports it;
at the surface (depth 0) a buoyant vehicle stops rising.

ArduSub behaviours reproduced (ArduSub/failsafe.cpp, joystick.cpp):
- MANUAL_CONTROL only from the GCS system id (MAV_GCS_SYSID, 255) and target = our id;
- pilot-input failsafe: no MANUAL_CONTROL for FS_PILOT_TIMEOUT (3 s) -> STATUSTEXT
  "Lost manual control", neutral, disarm (once per loss);
- GCS failsafe: once a GCS heartbeat was seen, none for FS_GCS_TIMEOUT (5 s) while armed ->
  STATUSTEXT "MYGCS: 255, heartbeat lost", disarm;
- modes: MANUAL / STABILIZE / ACRO pass the pilot's command through (roll and pitch are held
  by the 4-DOF model anyway); ALT_HOLD / POSHOLD / SURFTRAK hold depth while the pilot's heave
  is in the dead band; POSHOLD also holds the horizontal position while surge and sway are in
  it, and the heading while yaw is (a vehicle with a position source, e.g. a DVL; the laws are
  sim_stub/holds.py); SURFACE ascends; GUIDED / AUTO / CIRCLE hold neutral. Disarmed: neutral.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from drivers.telemetry import ARDUSUB_MODES, MODE_NUMBERS
from sim_stub.ardusub_input import manual_control_to_rc, rc_to_command
from sim_stub.holds import position_hold_command
from sim_stub.sim_settings import SimSettings

__all__ = ["MAV_RESULT", "PlantModel", "SimCounters", "VehicleSim", "load_plant_model"]

MAV_RESULT = {"ACCEPTED": 0, "DENIED": 2, "UNSUPPORTED": 3, "FAILED": 4}
_MAV_SEVERITY_CRITICAL = 2
_MAV_SEVERITY_WARNING = 4
_MAV_SEVERITY_INFO = 6
_PASSTHROUGH_MODES = {"MANUAL", "STABILIZE", "ACRO"}
_DEPTH_HOLD_MODES = {"ALT_HOLD", "POSHOLD", "SURFTRAK"}
_NEUTRAL = (0.0, 0.0, 0.0, 0.0)
# Contacts closer together than this [s] are one collision (one STATUSTEXT).
_CONTACT_GAP_S = 1.0


class PlantModel:
    """The plant's pieces the stub uses (shield.plant; loaded by load_plant_model)."""

    def __init__(self, params: object, cage: object) -> None:
        from shield.plant.geometry import body_collides, is_docked
        from shield.plant.simulate import MATH_OPS, rk4_period

        self.params = params
        self.cage = cage
        self._rk4 = rk4_period
        self._ops = MATH_OPS
        self._collides = body_collides
        self._docked = is_docked

    def step(self, state: list[float], command: tuple[float, ...], dt: float) -> list[float]:
        """One RK4 step of dt [s] with the command held (floats in, floats out)."""
        return self._rk4(state, command, self.params, dt, 1, self._ops)

    def collides(self, state: list[float]) -> bool:
        return bool(self._collides(np.asarray(state, dtype=float), self.cage))

    def docked(self, state: list[float]) -> bool:
        return bool(self._docked(np.asarray(state, dtype=float), self.cage))


def load_plant_model() -> PlantModel:
    """The default vehicle (configs/bluerov2.toml) and cage (configs/cage.toml)."""
    from shield.plant.geometry import load_cage
    from shield.plant.params import load_vehicle

    return PlantModel(load_vehicle(), load_cage())


@dataclass
class SimCounters:
    manual_control_accepted: int = 0
    manual_control_ignored: int = 0
    gcs_heartbeats: int = 0
    collisions: int = 0
    failsafe_pilot_input: int = 0
    failsafe_gcs: int = 0
    arm_events: int = 0
    disarm_events: int = 0


@dataclass
class _Failsafes:
    pilot_input_active: bool = False
    gcs_active: bool = False
    last_gcs_warn: float = -math.inf


@dataclass
class VehicleSim:
    """ArduSub + BlueROV2 in front of the cage, stepped in simulated time."""

    settings: SimSettings
    plant: PlantModel
    state: list[float] = field(init=False)
    time_s: float = 0.0
    armed: bool = False
    mode: int = 19
    pilot_command: tuple[float, float, float, float] = _NEUTRAL
    applied_command: tuple[float, float, float, float] = _NEUTRAL
    last_manual_control: tuple[int, int, int, int, float] | None = None  # x, y, z, r, time
    collided: bool = False
    docked: bool = False
    mission_id: str = ""

    def __post_init__(self) -> None:
        s = self.settings
        rng = np.random.default_rng(s.seed)
        # The initial-state spread is drawn first, the sensor noise after: same seed, same run.
        spread = np.asarray(s.initial_spread, dtype=float)
        offset = rng.uniform(-1.0, 1.0, size=8) * spread
        self.state = [float(v) for v in np.asarray(s.initial_state, dtype=float) + offset]
        self.rng = rng
        self.mode = MODE_NUMBERS[s.initial_mode]
        self.counters = SimCounters()
        self.events: list[tuple[int, str]] = []  # (severity, text) for STATUSTEXT
        self.event_log: deque[tuple[float, int, str]] = deque(maxlen=50)  # (time, sev, text)
        self._failsafe = _Failsafes()
        self._last_pilot_input = 0.0  # ArduSub starts the clock at boot
        self._last_gcs_heartbeat: float | None = None
        self._hold_target = list(self.state[:4])  # x, y, z, psi the hold modes keep
        self._hold_gains = s.hold_gains  # built once: _mode_command runs every physics step
        self._last_contact = -math.inf
        self._pending_reset: tuple[list[float], str] | None = None
        if self.plant.collides(self.state):
            raise ValueError(f"initial state {self.state} already touches the cage")

    # -- inputs ----------------------------------------------------------------------------

    @property
    def mode_name(self) -> str:
        return ARDUSUB_MODES.get(self.mode, f"MODE_{self.mode}")

    def on_manual_control(
        self, source_system: int, target: int, x: int, y: int, z: int, r: int
    ) -> bool:
        """A MANUAL_CONTROL message; returns True if accepted."""
        s = self.settings
        if source_system != s.gcs_system_id or target != s.system_id:
            self.counters.manual_control_ignored += 1
            return False
        rc = manual_control_to_rc(x, y, z, r, s.pilot_gain, s.throttle_gain)
        self.pilot_command = rc_to_command(rc)
        self._last_pilot_input = self.time_s
        self._failsafe.pilot_input_active = False
        self.last_manual_control = (x, y, z, r, self.time_s)
        self.counters.manual_control_accepted += 1
        return True

    def on_heartbeat(self, source_system: int) -> None:
        if source_system == self.settings.gcs_system_id:
            self._last_gcs_heartbeat = self.time_s
            self._failsafe.gcs_active = False
            self.counters.gcs_heartbeats += 1

    def arm(self, arm: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM; returns the MAV_RESULT."""
        if arm and not self.armed:
            self.armed = True
            self.counters.arm_events += 1
            self._hold_target = list(self.state[:4])
            self._emit((_MAV_SEVERITY_INFO, "Arming motors"))
        elif not arm and self.armed:
            self._disarm("Disarming motors")
        return MAV_RESULT["ACCEPTED"]

    def set_mode(self, custom_mode: int) -> int:
        """MAV_CMD_DO_SET_MODE with a custom mode; returns the MAV_RESULT."""
        if custom_mode not in ARDUSUB_MODES or ARDUSUB_MODES[custom_mode] == "MOTOR_DETECT":
            return MAV_RESULT["FAILED"]
        self.mode = custom_mode
        self._hold_target = list(self.state[:4])
        return MAV_RESULT["ACCEPTED"]

    def _disarm(self, text: str, severity: int = _MAV_SEVERITY_INFO) -> None:
        if self.armed:
            self.armed = False
            self.counters.disarm_events += 1
            self._emit((severity, text))

    def request_reset(self, state: tuple[float, ...], mission_id: str) -> None:
        """Move the vehicle to `state` at the next physics step (a mission start).

        Safe to call from another thread: the request is one attribute assignment and step()
        applies it between physics steps. A state that is not finite, not 8 long or touches
        the cage is refused with ValueError and changes nothing.
        """
        new_state = [float(v) for v in state]
        if len(new_state) != 8 or not all(math.isfinite(v) for v in new_state):
            raise ValueError(f"reset state must be 8 finite numbers, got {state!r}")
        if self.plant.collides(new_state):
            raise ValueError(f"reset state {new_state} touches the cage")
        self._pending_reset = (new_state, str(mission_id))

    def _apply_reset(self) -> None:
        pending = self._pending_reset
        if pending is None:
            return
        self._pending_reset = None
        self.state, self.mission_id = pending
        self.collided = False
        self.docked = self.plant.docked(self.state)
        self._last_contact = -math.inf
        self._hold_target = list(self.state[:4])

    # -- time ------------------------------------------------------------------------------

    def step(self) -> None:
        """Advance one physics step: failsafes, mode controller, plant, collision."""
        self._apply_reset()
        s = self.settings
        dt = s.physics_dt_s
        self._check_failsafes()
        command = self._mode_command() if self.armed else _NEUTRAL
        self.applied_command = command
        new_state = self.plant.step(self.state, command, dt)
        self.time_s += dt
        if not all(math.isfinite(v) for v in new_state):
            self._disarm("Simulation diverged", _MAV_SEVERITY_CRITICAL)
            new_state = self.state[:4] + [0.0, 0.0, 0.0, 0.0]
        if self.plant.collides(new_state):
            # One report per contact: pressing on a wall re-collides every step.
            if self.time_s - self._last_contact > _CONTACT_GAP_S:
                self.counters.collisions += 1
                x, y, z = self.state[:3]
                self._emit(
                    (_MAV_SEVERITY_WARNING, f"Collision with cage at x={x:.2f} y={y:.2f} z={z:.2f}")
                )
            self.collided = True
            self._last_contact = self.time_s
            new_state = self.state[:4] + [0.0, 0.0, 0.0, 0.0]
        else:
            self.collided = self.time_s - self._last_contact <= _CONTACT_GAP_S
        # The surface: a floating vehicle stops at depth 0 (z = -cage_origin_depth_m).
        surface_z = -s.cage_origin_depth_m
        if new_state[2] < surface_z:
            new_state = list(new_state)
            new_state[2] = surface_z
            new_state[6] = max(new_state[6], 0.0)
        self.state = [float(v) for v in new_state]
        self.docked = self.plant.docked(self.state)

    def _check_failsafes(self) -> None:
        s = self.settings
        now = self.time_s
        fs = self._failsafe
        if (
            s.pilot_input_failsafe != "disabled"
            and now >= self._last_pilot_input + s.pilot_input_timeout_s
            and not fs.pilot_input_active
        ):
            fs.pilot_input_active = True
            self.counters.failsafe_pilot_input += 1
            self._emit((_MAV_SEVERITY_CRITICAL, "Lost manual control"))
            self.pilot_command = _NEUTRAL
            if s.pilot_input_failsafe == "disarm":
                self._disarm("Disarming motors", _MAV_SEVERITY_CRITICAL)
        last = self._last_gcs_heartbeat
        if s.gcs_failsafe == "disabled" or last is None or now - last < s.gcs_timeout_s:
            return
        if now - fs.last_gcs_warn > 30.0:
            fs.last_gcs_warn = now
            self._emit((_MAV_SEVERITY_WARNING, f"MYGCS: {s.gcs_system_id}, heartbeat lost"))
        if fs.gcs_active or not self.armed:
            return
        fs.gcs_active = True
        self.counters.failsafe_gcs += 1
        if s.gcs_failsafe == "disarm":
            self._disarm("Disarming motors", _MAV_SEVERITY_CRITICAL)

    def _mode_command(self) -> tuple[float, float, float, float]:
        name = self.mode_name
        surge, sway, heave, yaw = self.pilot_command
        if name in _PASSTHROUGH_MODES:
            return self.pilot_command
        if name in _DEPTH_HOLD_MODES:
            s = self.settings
            deadband = s.depth_hold_deadband
            target = self._hold_target
            # what the holds command at neutral sticks (its heave is the depth hold's)
            held = position_hold_command(
                np.asarray(self.state, dtype=float), np.asarray(target), self._hold_gains
            )
            if abs(heave) > deadband:
                target[2] = self.state[2]
            else:
                heave = float(held[2])
            if name == "POSHOLD":
                if abs(surge) > deadband or abs(sway) > deadband:
                    target[0], target[1] = self.state[0], self.state[1]
                else:
                    surge, sway = float(held[0]), float(held[1])
                if abs(yaw) > deadband:
                    target[3] = self.state[3]
                else:
                    yaw = float(held[3])
            return (surge, sway, heave, yaw)
        if name == "SURFACE":
            return (0.0, 0.0, -1.0, 0.0)
        return _NEUTRAL

    @property
    def last_gcs_heartbeat_s(self) -> float | None:
        return self._last_gcs_heartbeat

    def take_events(self) -> list[tuple[int, str]]:
        """The STATUSTEXTs raised since the last call (`event_log` keeps them with times)."""
        events, self.events = self.events, []
        return events

    def _emit(self, event: tuple[int, str]) -> None:
        self.events.append(event)
        self.event_log.append((self.time_s, *event))
