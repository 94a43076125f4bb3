"""Settings of the SITL stub (configs/sim.toml), validated on load.

Errors name the file, the key and the allowed range (shield.plant.config_io.ConfigReader).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

__all__ = ["FAILSAFE_ACTIONS", "SimSettings", "load_sim_settings"]

FAILSAFE_ACTIONS = ("disabled", "warn", "disarm")


@dataclass(frozen=True)
class SimSettings:
    """configs/sim.toml as a frozen dataclass; times in simulated seconds."""

    mavlink: str = "tcpin:127.0.0.1:5760"
    speedup: float = 1.0
    seed: int = 0
    physics_dt_s: float = 0.01
    system_id: int = 1
    signing_key_file: str | None = None
    pilot_gain: float = 1.0
    throttle_gain: float = 1.0
    gcs_system_id: int = 255
    pilot_input_failsafe: str = "disarm"
    pilot_input_timeout_s: float = 3.0
    gcs_failsafe: str = "disarm"
    gcs_timeout_s: float = 5.0
    initial_mode: str = "MANUAL"
    depth_hold_kp: float = 2.0
    depth_hold_kd: float = 1.0
    depth_hold_deadband: float = 0.05
    poshold_kp: float = 1.5
    poshold_kd: float = 2.0
    poshold_yaw_kp: float = 1.0
    poshold_yaw_kd: float = 0.5
    poshold_max_command: float = 0.5
    cage_origin_depth_m: float = 3.0
    surface_pressure_pa: float = 101325.0
    fluid_density_kg_m3: float = 1000.0
    water_temperature_c: float = 15.0
    initial_state: tuple[float, ...] = (-1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    initial_spread: tuple[float, ...] = (0.0,) * 8
    noise_position_m: float = 0.0
    noise_depth_m: float = 0.0
    noise_yaw_rad: float = 0.0
    noise_yaw_rate_rad_s: float = 0.0
    noise_velocity_m_s: float = 0.0
    telemetry_default_hz: dict[str, float] = field(default_factory=dict)

    @property
    def hold_gains(self):  # noqa: ANN201 - sim_stub.holds.HoldGains
        """The hold controllers' gains (sim_stub/holds.py)."""
        from sim_stub.holds import HoldGains

        return HoldGains(
            depth_kp=self.depth_hold_kp,
            depth_kd=self.depth_hold_kd,
            position_kp=self.poshold_kp,
            position_kd=self.poshold_kd,
            yaw_kp=self.poshold_yaw_kp,
            yaw_kd=self.poshold_yaw_kd,
            max_command=self.poshold_max_command,
        )

    def with_overrides(self, **changes: object) -> SimSettings:
        """A copy with some settings replaced (None values are ignored)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


def load_sim_settings(path: str | Path | None = None) -> SimSettings:
    """Read and validate configs/sim.toml (or `path`)."""
    from shield.plant.config_io import ConfigReader, repo_config_path
    from shield.plant.state import N_STATES

    cfg = ConfigReader.open(path if path is not None else repo_config_path("sim.toml"))

    def text(key: str) -> str:
        value = cfg.raw(key)
        if not isinstance(value, str):
            raise cfg.error(key, f"must be a string, got {value!r}")
        return value

    key_file = text("sim.signing_key_file")
    key_path: str | None = None
    if key_file:
        resolved = Path(key_file).expanduser()
        key_path = str(resolved if resolved.is_absolute() else cfg.path.parent / resolved)

    def optional_number(key: str, lo: float, hi: float, default: float) -> float:
        # Keys added later (the rate sensors' noise) may be absent from older files.
        section, name = key.split(".")
        table = cfg.raw(section)
        if not isinstance(table, dict) or name not in table:
            return default
        return cfg.number(key, lo=lo, hi=hi)

    rates_raw = cfg.raw("telemetry_default_hz")
    if not isinstance(rates_raw, dict):
        raise cfg.error("telemetry_default_hz", "must be a table of MESSAGE_NAME = rate_hz")
    mode = text("ardusub.initial_mode")
    from drivers.telemetry import MODE_NUMBERS

    if mode.upper() not in MODE_NUMBERS:
        raise cfg.error("ardusub.initial_mode", f"{mode!r} is not one of {sorted(MODE_NUMBERS)}")
    return SimSettings(
        mavlink=text("sim.mavlink"),
        speedup=cfg.number("sim.speedup", lo=0.1, hi=50.0),
        seed=cfg.integer("sim.seed", 0, 2**32 - 1),
        physics_dt_s=cfg.number("sim.physics_dt_s", lo=0.001, hi=0.05),
        system_id=cfg.integer("sim.system_id", 1, 254),
        signing_key_file=key_path,
        pilot_gain=cfg.number("ardusub.pilot_gain", lo=0.1, hi=1.0),
        throttle_gain=cfg.number("ardusub.throttle_gain", lo=0.1, hi=1.0),
        gcs_system_id=cfg.integer("ardusub.gcs_system_id", 1, 255),
        pilot_input_failsafe=cfg.choice("ardusub.pilot_input_failsafe", FAILSAFE_ACTIONS),
        pilot_input_timeout_s=cfg.number("ardusub.pilot_input_timeout_s", lo=0.1, hi=3.0),
        gcs_failsafe=cfg.choice("ardusub.gcs_failsafe", FAILSAFE_ACTIONS),
        gcs_timeout_s=cfg.number("ardusub.gcs_timeout_s", lo=2.0, hi=120.0),
        initial_mode=mode.upper(),
        depth_hold_kp=cfg.number("ardusub.depth_hold_kp", lo=0.0, hi=100.0),
        depth_hold_kd=cfg.number("ardusub.depth_hold_kd", lo=0.0, hi=100.0),
        depth_hold_deadband=cfg.number("ardusub.depth_hold_deadband", lo=0.0, hi=0.5),
        poshold_kp=optional_number("ardusub.poshold_kp", 0.0, 100.0, 1.5),
        poshold_kd=optional_number("ardusub.poshold_kd", 0.0, 100.0, 2.0),
        poshold_yaw_kp=optional_number("ardusub.poshold_yaw_kp", 0.0, 100.0, 1.0),
        poshold_yaw_kd=optional_number("ardusub.poshold_yaw_kd", 0.0, 100.0, 0.5),
        poshold_max_command=optional_number("ardusub.poshold_max_command", 0.01, 1.0, 0.5),
        cage_origin_depth_m=cfg.number("world.cage_origin_depth_m", lo=0.0, hi=300.0),
        surface_pressure_pa=cfg.number("world.surface_pressure_pa", lo=50_000.0, hi=150_000.0),
        fluid_density_kg_m3=cfg.number("world.fluid_density_kg_m3", lo=900.0, hi=1100.0),
        water_temperature_c=cfg.number("world.water_temperature_c", lo=-5.0, hi=45.0),
        initial_state=cfg.numbers("initial.state", N_STATES, lo=-100.0, hi=100.0),
        initial_spread=cfg.numbers("initial.spread", N_STATES, lo=0.0, hi=10.0),
        noise_position_m=cfg.number("noise.position_m", lo=0.0, hi=1.0),
        noise_depth_m=cfg.number("noise.depth_m", lo=0.0, hi=1.0),
        noise_yaw_rad=cfg.number("noise.yaw_rad", lo=0.0, hi=1.0),
        noise_yaw_rate_rad_s=optional_number("noise.yaw_rate_rad_s", 0.0, 1.0, 0.0),
        noise_velocity_m_s=optional_number("noise.velocity_m_s", 0.0, 1.0, 0.0),
        telemetry_default_hz={
            name: cfg.number(f"telemetry_default_hz.{name}", lo=0.0, hi=100.0) for name in rates_raw
        },
    )
