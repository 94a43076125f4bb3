"""Typed telemetry from ArduSub, decoded from pymavlink message objects.

One frozen dataclass per MAVLink message the driver uses; `decode_message` turns a received
message into one of them (or None for messages we do not use). Every dataclass has `stamp`:
the driver's monotonic receive time [s]. Angles in rad, positions in m, speeds in m/s.

ArduSub's custom flight-mode numbers are in ARDUSUB_MODES (HEARTBEAT.custom_mode and
MAV_CMD_DO_SET_MODE param2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from bus.messages import PASS_THROUGH_MODES  # the modes in which pilot input is the thrust

__all__ = [
    "ARDUSUB_MODES",
    "MODE_NUMBERS",
    "PASS_THROUGH_MODES",
    "Attitude",
    "CommandAck",
    "DepthReading",
    "LocalPosition",
    "ServoOutputs",
    "StatusText",
    "SystemStatus",
    "TelemetrySnapshot",
    "VehicleHeartbeat",
    "VfrHud",
    "decode_message",
    "depth_from_pressure",
    "mode_number",
]

# ArduSub custom_mode numbers (ArduSub/mode.h, Mode::Number).
ARDUSUB_MODES: dict[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    7: "CIRCLE",
    9: "SURFACE",
    16: "POSHOLD",
    19: "MANUAL",
    20: "MOTOR_DETECT",
    21: "SURFTRAK",
}
MODE_NUMBERS: dict[str, int] = {name: number for number, name in ARDUSUB_MODES.items()}

_MAV_MODE_FLAG_SAFETY_ARMED = 128
_STANDARD_GRAVITY = 9.80665


def mode_number(mode: str | int) -> int:
    """ArduSub custom mode number for a name ("MANUAL") or a number; ValueError if unknown."""
    if isinstance(mode, bool):
        raise ValueError(f"flight mode must be a name or number, got {mode!r}")
    if isinstance(mode, int):
        if mode not in ARDUSUB_MODES:
            raise ValueError(f"unknown ArduSub mode number {mode}; known: {ARDUSUB_MODES}")
        return mode
    name = str(mode).strip().upper().replace("DEPTH_HOLD", "ALT_HOLD")
    if name not in MODE_NUMBERS:
        raise ValueError(f"unknown ArduSub mode {mode!r}; known: {sorted(MODE_NUMBERS)}")
    return MODE_NUMBERS[name]


def depth_from_pressure(
    press_abs_hpa: float, surface_pressure_pa: float, fluid_density_kg_m3: float
) -> float:
    """Depth below the surface [m] from absolute pressure, as ArduSub computes it.

    depth = (p - p_surface) / (rho * g)
    """
    return (press_abs_hpa * 100.0 - surface_pressure_pa) / (fluid_density_kg_m3 * _STANDARD_GRAVITY)


@dataclass(frozen=True)
class VehicleHeartbeat:
    stamp: float
    system_id: int
    vehicle_type: int  # MAV_TYPE (12 = submarine)
    autopilot: int  # MAV_AUTOPILOT (3 = ArduPilotMega)
    armed: bool
    custom_mode: int
    mode: str  # ArduSub mode name, or "MODE_<n>" when unknown
    system_status: int


@dataclass(frozen=True)
class Attitude:
    stamp: float
    time_boot_ms: int
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED (on the stub: the cage frame, which faces north)."""

    stamp: float
    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


@dataclass(frozen=True)
class VfrHud:
    stamp: float
    groundspeed: float
    heading_deg: int
    throttle_pct: int
    alt_m: float  # ArduSub reports -depth
    climb_m_s: float


@dataclass(frozen=True)
class DepthReading:
    """SCALED_PRESSURE2 (ArduSub's external pressure sensor) and the depth from it."""

    stamp: float
    time_boot_ms: int
    press_abs_hpa: float
    temperature_c: float
    depth_m: float


@dataclass(frozen=True)
class ServoOutputs:
    stamp: float
    time_usec: int
    pwm_us: tuple[int, ...]  # servo1..servo8 [us]


@dataclass(frozen=True)
class SystemStatus:
    stamp: float
    voltage_v: float
    current_a: float  # -0.01 when unknown
    battery_remaining_pct: int  # -1 when unknown
    load_pct: float


@dataclass(frozen=True)
class StatusText:
    stamp: float
    severity: int  # MAV_SEVERITY (0 emergency .. 7 debug)
    text: str


@dataclass(frozen=True)
class CommandAck:
    stamp: float
    command: int
    result: int  # MAV_RESULT (0 accepted)


@dataclass
class TelemetrySnapshot:
    """The latest of each kind (None until first received) plus the recent status texts."""

    heartbeat: VehicleHeartbeat | None = None
    attitude: Attitude | None = None
    local_position: LocalPosition | None = None
    vfr_hud: VfrHud | None = None
    depth: DepthReading | None = None
    servo_outputs: ServoOutputs | None = None
    system_status: SystemStatus | None = None
    status_texts: list[StatusText] = field(default_factory=list)

    def copy(self) -> TelemetrySnapshot:
        return TelemetrySnapshot(
            self.heartbeat,
            self.attitude,
            self.local_position,
            self.vfr_hud,
            self.depth,
            self.servo_outputs,
            self.system_status,
            list(self.status_texts),
        )


_SLOT_OF_TYPE = {
    VehicleHeartbeat: "heartbeat",
    Attitude: "attitude",
    LocalPosition: "local_position",
    VfrHud: "vfr_hud",
    DepthReading: "depth",
    ServoOutputs: "servo_outputs",
    SystemStatus: "system_status",
}


def slot_of(item: object) -> str | None:
    """TelemetrySnapshot attribute that holds this decoded item (None for StatusText/acks)."""
    return _SLOT_OF_TYPE.get(type(item))


def _finite(value: Any) -> float:
    number = float(value)
    return number if math.isfinite(number) else math.nan


def decode_message(
    message: Any,
    stamp: float,
    surface_pressure_pa: float = 101325.0,
    fluid_density_kg_m3: float = 1000.0,
) -> object | None:
    """Decode one pymavlink message into a telemetry dataclass (None if not used here)."""
    kind = message.get_type()
    if kind == "HEARTBEAT":
        custom_mode = int(message.custom_mode)
        return VehicleHeartbeat(
            stamp=stamp,
            system_id=int(message.get_srcSystem()),
            vehicle_type=int(message.type),
            autopilot=int(message.autopilot),
            armed=bool(int(message.base_mode) & _MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=custom_mode,
            mode=ARDUSUB_MODES.get(custom_mode, f"MODE_{custom_mode}"),
            system_status=int(message.system_status),
        )
    if kind == "ATTITUDE":
        return Attitude(
            stamp,
            int(message.time_boot_ms),
            _finite(message.roll),
            _finite(message.pitch),
            _finite(message.yaw),
            _finite(message.rollspeed),
            _finite(message.pitchspeed),
            _finite(message.yawspeed),
        )
    if kind == "LOCAL_POSITION_NED":
        return LocalPosition(
            stamp,
            int(message.time_boot_ms),
            _finite(message.x),
            _finite(message.y),
            _finite(message.z),
            _finite(message.vx),
            _finite(message.vy),
            _finite(message.vz),
        )
    if kind == "VFR_HUD":
        return VfrHud(
            stamp,
            _finite(message.groundspeed),
            int(message.heading),
            int(message.throttle),
            _finite(message.alt),
            _finite(message.climb),
        )
    if kind == "SCALED_PRESSURE2":
        press = _finite(message.press_abs)
        return DepthReading(
            stamp,
            int(message.time_boot_ms),
            press,
            int(message.temperature) / 100.0,
            depth_from_pressure(press, surface_pressure_pa, fluid_density_kg_m3),
        )
    if kind == "SERVO_OUTPUT_RAW":
        pwm = tuple(int(getattr(message, f"servo{i}_raw")) for i in range(1, 9))
        return ServoOutputs(stamp, int(message.time_usec), pwm)
    if kind == "SYS_STATUS":
        return SystemStatus(
            stamp,
            int(message.voltage_battery) / 1000.0,
            int(message.current_battery) / 100.0,
            int(message.battery_remaining),
            int(message.load) / 10.0,
        )
    if kind == "STATUSTEXT":
        text = message.text
        if isinstance(text, bytes):
            text = text.decode("utf-8", errors="replace")
        return StatusText(stamp, int(message.severity), str(text).rstrip("\x00"))
    if kind == "COMMAND_ACK":
        return CommandAck(stamp, int(message.command), int(message.result))
    return None
