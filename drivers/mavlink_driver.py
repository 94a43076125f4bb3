"""The ArduSub driver: its interface, its settings (configs/driver.toml) and the backend choice.

The driver is the only MAVLink writer on the vehicle. It acts as the ground station
(system id 255, which ArduSub requires for MANUAL_CONTROL), sends a heartbeat at 1 Hz and
MANUAL_CONTROL at the control rate from the latest *approved* command, gated by the dead-man
(drivers/command_gate.py), asks for telemetry rates with MAV_CMD_SET_MESSAGE_INTERVAL, arms,
disarms and changes modes with COMMAND_ACK checked, and decodes telemetry into the
dataclasses of drivers/telemetry.py.

Backends (configs/driver.toml `driver.backend`):
    "pymavlink"  drivers/pymavlink_backend.py  (default)
    "mavsdk"     drivers/mavsdk_backend.py     (mavsdk 4.x; same behaviour)

Usage:
    settings = load_driver_settings()            # or DriverSettings(connection=...)
    with make_driver(settings) as driver:
        driver.wait_heartbeat(10.0)
        driver.set_mode("MANUAL"); driver.arm()
        driver.submit_command(0.5, 0.0, 0.0, 0.0)   # repeat faster than the dead-man timeout
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from drivers.telemetry import TelemetrySnapshot, VehicleHeartbeat

__all__ = [
    "BACKENDS",
    "DEFAULT_TELEMETRY_RATES_HZ",
    "CommandRefusedError",
    "CommandTimeoutError",
    "DriverError",
    "DriverSettings",
    "VehicleDriver",
    "load_driver_settings",
    "make_driver",
]

BACKENDS = ("pymavlink", "mavsdk")

# Telemetry asked for on every (re)connection, message name -> rate [Hz].
DEFAULT_TELEMETRY_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "VFR_HUD": 4.0,
    "SCALED_PRESSURE2": 10.0,
    "SERVO_OUTPUT_RAW": 4.0,
    "SYS_STATUS": 1.0,
}


class DriverError(RuntimeError):
    """A vehicle command failed; the message says which command and why."""


class CommandRefusedError(DriverError):
    """The vehicle answered COMMAND_ACK with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, what: str, command: int, result: int) -> None:
        names = {1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
        super().__init__(
            f"{what}: vehicle refused MAV_CMD {command} with MAV_RESULT {result} "
            f"({names.get(result, 'unknown')})"
        )
        self.command = command
        self.result = result


class CommandTimeoutError(DriverError):
    """No COMMAND_ACK arrived in time (link down, wrong target, or signing mismatch)."""


@dataclass(frozen=True)
class DriverSettings:
    """Driver settings (configs/driver.toml, [driver] table). Times in s, rates in Hz."""

    connection: str = "tcp:127.0.0.1:5777"
    backend: str = "pymavlink"
    target_system: int = 1
    target_component: int = 1
    control_rate_hz: float = 20.0
    heartbeat_rate_hz: float = 1.0
    deadman_timeout_s: float = 0.3
    # No vehicle heartbeat for this long = link lost (ArduSub sends one per second).
    link_timeout_s: float = 3.0
    reconnect_interval_s: float = 0.5
    command_ack_timeout_s: float = 1.0
    command_attempts: int = 3
    signing_key_file: str | None = None
    surface_pressure_pa: float = 101325.0
    fluid_density_kg_m3: float = 1000.0
    telemetry_rates_hz: dict[str, float] = field(
        default_factory=lambda: dict(DEFAULT_TELEMETRY_RATES_HZ)
    )

    def __post_init__(self) -> None:
        problems = []
        if self.backend not in BACKENDS:
            problems.append(f"backend {self.backend!r} is not one of {BACKENDS}")
        checks = {
            "control_rate_hz": (self.control_rate_hz, 1.0, 100.0),
            "heartbeat_rate_hz": (self.heartbeat_rate_hz, 0.2, 50.0),
            "deadman_timeout_s": (self.deadman_timeout_s, 0.01, 5.0),
            "link_timeout_s": (self.link_timeout_s, 0.1, 60.0),
            "reconnect_interval_s": (self.reconnect_interval_s, 0.01, 60.0),
            "command_ack_timeout_s": (self.command_ack_timeout_s, 0.05, 30.0),
        }
        for name, (value, lo, hi) in checks.items():
            if not lo <= value <= hi:
                problems.append(f"{name} = {value} is outside [{lo}, {hi}]")
        if not 1 <= self.command_attempts <= 10:
            problems.append(f"command_attempts = {self.command_attempts} is outside [1, 10]")
        if problems:
            raise ValueError("DriverSettings: " + "; ".join(problems))


def load_driver_settings(path: str | Path | None = None, **overrides: object) -> DriverSettings:
    """Read configs/driver.toml (or `path`); errors name the file, key and allowed range.

    Keyword overrides replace single settings after validation of the file (e.g. the CLI's
    connection string).
    """
    from shield.plant.config_io import ConfigError, ConfigReader, repo_config_path

    cfg = ConfigReader.open(path if path is not None else repo_config_path("driver.toml"))
    key_file = cfg.raw("driver.signing_key_file")
    if not isinstance(key_file, str):
        raise cfg.error("driver.signing_key_file", 'must be a string ("" for no signing)')
    connection = cfg.raw("driver.connection")
    if not isinstance(connection, str) or not connection:
        raise cfg.error("driver.connection", "must be a non-empty connection string")
    rates_raw = cfg.raw("telemetry_rates_hz")
    if not isinstance(rates_raw, dict):
        raise cfg.error("telemetry_rates_hz", "must be a table of MESSAGE_NAME = rate_hz")
    rates = {name: cfg.number(f"telemetry_rates_hz.{name}", lo=0.0, hi=100.0) for name in rates_raw}
    values: dict[str, object] = dict(
        connection=connection,
        backend=cfg.choice("driver.backend", BACKENDS),
        target_system=cfg.integer("driver.target_system", 1, 255),
        target_component=cfg.integer("driver.target_component", 0, 255),
        control_rate_hz=cfg.number("driver.control_rate_hz", lo=1.0, hi=100.0),
        heartbeat_rate_hz=cfg.number("driver.heartbeat_rate_hz", lo=0.2, hi=50.0),
        deadman_timeout_s=cfg.number("driver.deadman_timeout_s", lo=0.01, hi=5.0),
        link_timeout_s=cfg.number("driver.link_timeout_s", lo=0.1, hi=60.0),
        reconnect_interval_s=cfg.number("driver.reconnect_interval_s", lo=0.01, hi=60.0),
        command_ack_timeout_s=cfg.number("driver.command_ack_timeout_s", lo=0.05, hi=30.0),
        command_attempts=cfg.integer("driver.command_attempts", 1, 10),
        signing_key_file=_resolve_key_path(cfg.path, key_file),
        surface_pressure_pa=cfg.number("depth.surface_pressure_pa", lo=50_000.0, hi=150_000.0),
        fluid_density_kg_m3=cfg.number("depth.fluid_density_kg_m3", lo=900.0, hi=1100.0),
        telemetry_rates_hz=rates,
    )
    values.update(overrides)
    try:
        return DriverSettings(**values)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{cfg.path}: {err}") from err


def _resolve_key_path(config_path: Path, key_file: str) -> str | None:
    if not key_file:
        return None
    path = Path(key_file).expanduser()
    if not path.is_absolute():
        path = config_path.parent / path
    return str(path)


@runtime_checkable
class VehicleDriver(Protocol):
    """What every backend implements. Thread-safe: call from any thread.

    start()/stop() (or `with`) run the I/O loop in a background thread.
    submit_command(...) -> None if taken, else the rejection reason (the gate then holds
      neutral). stamp: monotonic creation time of the command [s], default now; apply_at:
      when it is to start acting [monotonic s] (held and sent then), None = at once.
    wait_heartbeat(timeout_s) -> the vehicle's heartbeat, or raises DriverError.
    arm()/disarm()/set_mode(name_or_number): COMMAND_LONG with COMMAND_ACK checked; raise
      CommandRefusedError / CommandTimeoutError.
    telemetry() -> a copy of the latest TelemetrySnapshot.
    stats() -> counters (dict of numbers/strings) for health messages and tests.
    """

    settings: DriverSettings

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def __enter__(self) -> VehicleDriver: ...

    def __exit__(self, *exc: object) -> None: ...

    def submit_command(
        self,
        surge: float,
        sway: float,
        heave: float,
        yaw: float,
        stamp: float | None = None,
        apply_at: float | None = None,
    ) -> str | None: ...

    def wait_heartbeat(self, timeout_s: float) -> VehicleHeartbeat: ...

    def arm(self) -> None: ...

    def disarm(self) -> None: ...

    def set_mode(self, mode: str | int) -> None: ...

    def telemetry(self) -> TelemetrySnapshot: ...

    @property
    def link_up(self) -> bool: ...

    def stats(self) -> dict[str, object]: ...


def make_driver(settings: DriverSettings) -> VehicleDriver:
    """The backend named in settings.backend (not started)."""
    if settings.backend == "mavsdk":
        from drivers.mavsdk_backend import MavsdkDriver

        return MavsdkDriver(settings)
    from drivers.pymavlink_backend import PymavlinkDriver

    return PymavlinkDriver(settings)
