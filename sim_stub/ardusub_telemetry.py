"""The stub's telemetry messages: what ArduSub would report about the simulated vehicle.

`TelemetryBuilder(mav, sim, settings)` builds each message from the VehicleSim's state with
the pymavlink encoder `mav` (a MavlinkCodec's .mav). Frames: the cage frame is NED (the cage
faces north), so LOCAL_POSITION_NED is the cage-frame position; depth = cage origin depth + z.
Sensor noise (configs/sim.toml [noise]) is drawn from the sim's seeded generator.
"""

from __future__ import annotations

import math
import time
from typing import Any

from sim_stub.ardusub_input import thruster_pwm
from sim_stub.sim_settings import SimSettings
from sim_stub.vehicle_sim import VehicleSim

__all__ = ["TelemetryBuilder"]

_MAV_TYPE_SUBMARINE = 12
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_MAV_MODE_FLAG_STABILIZE_ENABLED = 16
_MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
_MAV_MODE_FLAG_SAFETY_ARMED = 128
_MAV_STATE_STANDBY = 3
_MAV_STATE_ACTIVE = 4
_GRAVITY = 9.80665


class TelemetryBuilder:
    """One method per message; each returns a pymavlink message ready for MavlinkCodec.pack."""

    def __init__(self, mav: Any, sim: VehicleSim, settings: SimSettings) -> None:
        self.mav = mav
        self.sim = sim
        self.settings = settings

    def boot_ms(self) -> int:
        return int(self.sim.time_s * 1000) & 0xFFFFFFFF

    def heartbeat(self) -> Any:
        sim = self.sim
        base_mode = (
            _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | _MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | _MAV_MODE_FLAG_STABILIZE_ENABLED
        )
        if sim.armed:
            base_mode |= _MAV_MODE_FLAG_SAFETY_ARMED
        status = _MAV_STATE_ACTIVE if sim.armed else _MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            _MAV_TYPE_SUBMARINE, _MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode, sim.mode, status
        )

    def _noisy(self, value: float, std: float) -> float:
        return value + float(self.sim.rng.normal(0.0, std)) if std > 0 else value

    def _yaw(self) -> float:
        yaw = self._noisy(self.sim.state[3], self.settings.noise_yaw_rad)
        return math.atan2(math.sin(yaw), math.cos(yaw))

    def _ned_velocity(self, dvl_std: float = 0.0) -> tuple[float, float, float]:
        """The velocity in NED; dvl_std: Gaussian noise std on each body axis (a DVL measures
        u, v, w; ArduSub turns them into NED)."""
        _, _, _, psi, u, v, w, _ = self.sim.state
        u, v, w = (self._noisy(value, dvl_std) for value in (u, v, w))
        # (vx, vy) = R(psi) (u, v): body velocity into the cage frame (= NED)
        return (u * math.cos(psi) - v * math.sin(psi), u * math.sin(psi) + v * math.cos(psi), w)

    def depth_m(self) -> float:
        return self.settings.cage_origin_depth_m + self.sim.state[2]

    def sys_status(self) -> Any:
        sensors = 0x3FFFFFFF & (1 | 2 | 4 | 8 | 32 | 1024 | 2048)
        return self.mav.sys_status_encode(
            sensors,
            sensors,
            sensors,
            250,
            16000,
            150 if self.sim.armed else 20,
            90,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def attitude(self) -> Any:
        # yawspeed: the gyro's body z rate (= r, roll and pitch held at zero), with its noise.
        r = self._noisy(self.sim.state[7], self.settings.noise_yaw_rate_rad_s)
        return self.mav.attitude_encode(self.boot_ms(), 0.0, 0.0, self._yaw(), 0.0, 0.0, r)

    def local_position(self) -> Any:
        x, y, z = self.sim.state[:3]
        std = self.settings.noise_position_m
        vx, vy, vz = self._ned_velocity(self.settings.noise_velocity_m_s)
        return self.mav.local_position_ned_encode(
            self.boot_ms(),
            self._noisy(x, std),
            self._noisy(y, std),
            self._noisy(z, std),
            vx,
            vy,
            vz,
        )

    def vfr_hud(self) -> Any:
        vx, vy, vz = self._ned_velocity()
        heading = int(round(math.degrees(self.sim.state[3]))) % 360
        throttle = int(round(50 - 50 * self.sim.applied_command[2]))
        return self.mav.vfr_hud_encode(
            0.0, math.hypot(vx, vy), heading, throttle, -self.depth_m(), -vz
        )

    def scaled_pressure2(self) -> Any:
        s = self.settings
        depth = self._noisy(self.depth_m(), s.noise_depth_m)
        # p = p_surface + rho g depth   [Pa] -> hPa
        press_hpa = (s.surface_pressure_pa + s.fluid_density_kg_m3 * _GRAVITY * depth) / 100.0
        return self.mav.scaled_pressure2_encode(
            self.boot_ms(), press_hpa, 0.0, int(round(s.water_temperature_c * 100))
        )

    def servo_output_raw(self) -> Any:
        pwm = thruster_pwm(self.sim.applied_command, self.sim.armed)
        time_usec = int(self.sim.time_s * 1e6) & 0xFFFFFFFF
        return self.mav.servo_output_raw_encode(time_usec, 0, *pwm)

    def system_time(self) -> Any:
        return self.mav.system_time_encode(int(time.time() * 1e6), self.boot_ms())

    def autopilot_version(self) -> Any:
        capabilities = 1 | 2 | 4 | 8 | 256 | 8192 | 65536  # incl. MAVLINK2 and COMMAND_INT
        return self.mav.autopilot_version_encode(
            capabilities, 0x04010000, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, 0
        )
