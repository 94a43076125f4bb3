"""Perception settings loaded from TOML and validated: camera, marker, detection, noise, filter.

Files: configs/camera.toml (intrinsics, mount, stream, source, synthetic effects),
configs/cage.toml `[marker]` (read only here; the coordinator owns that file) and
configs/perception.toml. Every error names the file, the key and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CONFIG_DIR",
    "CameraModel",
    "ConfigError",
    "DetectionSettings",
    "FilterSettings",
    "IntervalSettings",
    "MarkerSpec",
    "NoiseModel",
    "PerceptionSettings",
    "SensorSettings",
    "SyntheticEffects",
    "load_camera",
    "load_effects",
    "load_marker",
    "load_perception",
    "load_source",
    "SourceSettings",
]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A configuration file is missing, unreadable or has a value out of range."""


def _read(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError as error:
        raise ConfigError(f"{path}: file not found") from error
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from error


class _Table:
    """Typed, range-checked access to one TOML table; errors say file and dotted key."""

    def __init__(self, path: Path, data: dict[str, Any], name: str) -> None:
        self.path = path
        self.name = name
        value: Any = data
        for part in name.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: missing table [{name}]")
        self.data = value

    def _where(self, key: str) -> str:
        return f"{self.path}: {self.name}.{key}"

    def _raw(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is None:
            raise ConfigError(f"{self._where(key)} is missing")
        return default

    def number(
        self, key: str, lo: float, hi: float, default: float | None = None, open_lo: bool = False
    ) -> float:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self._where(key)} must be a number, got {value!r}")
        value = float(value)
        low_ok = value > lo if open_lo else value >= lo
        if not (math.isfinite(value) and low_ok and value <= hi):
            bracket = "(" if open_lo else "["
            raise ConfigError(f"{self._where(key)} = {value} is outside {bracket}{lo}, {hi}]")
        return value

    def integer(self, key: str, lo: int, hi: int, default: int | None = None) -> int:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ConfigError(f"{self._where(key)} = {value!r} must be an integer in [{lo}, {hi}]")
        return value

    def vector(
        self, key: str, length: int, lo: float, hi: float, default: Any = None
    ) -> tuple[float, ...]:
        value = self._raw(key, default)
        if not isinstance(value, list | tuple) or len(value) != length:
            raise ConfigError(f"{self._where(key)} must be a list of {length} numbers")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise ConfigError(f"{self._where(key)} must hold numbers, got {item!r}")
            if not (math.isfinite(item) and lo <= item <= hi):
                raise ConfigError(f"{self._where(key)} element {item} is outside [{lo}, {hi}]")
            out.append(float(item))
        return tuple(out)

    def range_pair(self, key: str, lo: float, hi: float) -> tuple[float, float]:
        pair = self.vector(key, 2, lo, hi)
        if pair[0] > pair[1]:
            raise ConfigError(f"{self._where(key)} must be [low, high] with low <= high")
        return pair[0], pair[1]

    def choice(self, key: str, allowed: tuple[str, ...], default: str | None = None) -> str:
        value = self._raw(key, default)
        if value not in allowed:
            raise ConfigError(f"{self._where(key)} = {value!r} must be one of {allowed}")
        return value

    def text(self, key: str, default: str | None = None) -> str:
        value = self._raw(key, default)
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{self._where(key)} must be a non-empty string")
        return value


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV distortion, mounted looking along the body x axis.

    width/height [px]; fx, fy, cx, cy [px]; distortion (k1, k2, p1, p2, k3);
    mount_offset_m: optical centre in the body frame [m]; fps [Hz].
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]
    mount_offset_m: tuple[float, float, float]
    fps: float

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion coefficients, shape (5,)."""
        return np.asarray(self.distortion, dtype=np.float64)


@dataclass(frozen=True)
class SyntheticEffects:
    """Random image effects of the synthetic camera (each frame draws its own values)."""

    seed: int
    haze_attenuation_per_m: float
    haze_colour_bgr: tuple[float, float, float]
    blur_sigma_px: tuple[float, float]
    noise_sigma: tuple[float, float]
    gain: tuple[float, float]
    gradient: float
    occlusion_probability: float
    no_marker_probability: float


@dataclass(frozen=True)
class MarkerSpec:
    """The cage's marker: kind "apriltag" | "qr", AprilTag id, QR payload, edge [m], centre in C."""

    kind: str
    tag_id: int
    qr_payload: str
    size_m: float
    centre_m: tuple[float, float, float]


@dataclass(frozen=True)
class DetectionSettings:
    max_reprojection_error_px: float
    min_side_px: float
    max_tilt_rad: float
    border_margin_px: float


@dataclass(frozen=True)
class NoiseModel:
    """Measurement std of (x, y, z [m], psi [rad]) as a function of range d and viewing angle a.

    sigma_i = margin * (c0_i + c1_i d + c2_i d^2) * (1 + angle_gain (1 / cos a - 1)).
    coefficients: shape (4, 3), rows x, y, z, psi.
    """

    margin: float
    angle_gain: float
    coefficients: tuple[tuple[float, float, float], ...]

    def sigma(self, range_m: float, view_angle_rad: float) -> np.ndarray:
        """Per-measurement standard deviations, shape (4,)."""
        c = np.asarray(self.coefficients)
        base = c[:, 0] + c[:, 1] * range_m + c[:, 2] * range_m**2
        angle = min(abs(view_angle_rad), math.radians(80.0))
        return self.margin * base * (1.0 + self.angle_gain * (1.0 / math.cos(angle) - 1.0))


@dataclass(frozen=True)
class FilterSettings:
    """max_accel_m_s2 (x, y, z) and max_yaw_accel_rad_s2 bound the cage-frame accelerations
    (lost-marker widening); process_accel_std / model_accel_std (x, y, z [m/s^2], yaw
    [rad/s^2]) are the white-acceleration noise of the constant-velocity and vehicle-model
    predictions."""

    max_accel_m_s2: tuple[float, float, float]
    max_yaw_accel_rad_s2: float
    process_accel_std: tuple[float, float, float, float]
    model_accel_std: tuple[float, float, float, float]
    process_model: str
    max_speed_m_s: float
    max_yaw_rate_rad_s: float
    gate_probability: float
    reinit_after_rejections: int


@dataclass(frozen=True)
class IntervalSettings:
    coverage: float
    timeout_s: float


@dataclass(frozen=True)
class SensorSettings:
    """The autopilot's rate sensors fused with the camera ([sensors] in perception.toml).

    gyro: fuse ATTITUDE.yawspeed as a measurement of r; dvl: fuse the DVL velocity
    (LOCAL_POSITION_NED vx, vy, vz) as a measurement of the cage-frame rates; gyro_std_rad_s,
    dvl_std_m_s: the sensors' noise std (spec sheet); margin: the factor on them the filter
    uses; max_age_s: older samples (at the frame time) are not used; cage_heading_rad: the
    heading of the cage's x axis in NED (0: the cage faces north, as in the stub);
    model_accel_std (x, y, z [m/s^2], yaw [rad/s^2]): the vehicle-model noise of the axes a
    fused sensor measures (DVL: x, y, z; gyro: yaw), in place of [filter] model_accel_std.
    """

    gyro: bool = False
    dvl: bool = False
    gyro_std_rad_s: float = 0.01
    dvl_std_m_s: float = 0.01
    margin: float = 1.5
    max_age_s: float = 0.3
    cage_heading_rad: float = 0.0
    model_accel_std: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class PerceptionSettings:
    """Everything the pipeline needs, loaded together by `load_perception`."""

    camera: CameraModel
    marker: MarkerSpec
    detection: DetectionSettings
    noise: NoiseModel
    filter: FilterSettings
    interval: IntervalSettings
    sensors: SensorSettings = SensorSettings()


def load_camera(path: Path | str | None = None) -> CameraModel:
    """Load the camera model from configs/camera.toml (or `path`)."""
    path = Path(path) if path else CONFIG_DIR / "camera.toml"
    data = _read(path)
    intr = _Table(path, data, "intrinsics")
    mount = _Table(path, data, "mount")
    stream = _Table(path, data, "stream")
    width = intr.integer("width_px", 16, 8192)
    height = intr.integer("height_px", 16, 8192)
    return CameraModel(
        width=width,
        height=height,
        fx=intr.number("fx_px", 1.0, 1e5),
        fy=intr.number("fy_px", 1.0, 1e5),
        cx=intr.number("cx_px", 0.0, float(width)),
        cy=intr.number("cy_px", 0.0, float(height)),
        distortion=intr.vector("distortion", 5, -2.0, 2.0),  # type: ignore[arg-type]
        mount_offset_m=mount.vector("offset_m", 3, -1.0, 1.0),  # type: ignore[arg-type]
        fps=stream.number("fps", 0.0, 240.0, open_lo=True),
    )


def load_effects(path: Path | str | None = None) -> SyntheticEffects:
    """Load the synthetic camera's effects from configs/camera.toml `[synthetic]`."""
    path = Path(path) if path else CONFIG_DIR / "camera.toml"
    table = _Table(path, _read(path), "synthetic")
    return SyntheticEffects(
        seed=table.integer("seed", 0, 2**31 - 1),
        haze_attenuation_per_m=table.number("haze_attenuation_per_m", 0.0, 5.0),
        haze_colour_bgr=table.vector("haze_colour_bgr", 3, 0.0, 255.0),  # type: ignore[arg-type]
        blur_sigma_px=table.range_pair("blur_sigma_px", 0.0, 10.0),
        noise_sigma=table.range_pair("noise_sigma", 0.0, 50.0),
        gain=table.range_pair("gain", 0.05, 3.0),
        gradient=table.number("gradient", 0.0, 1.0),
        occlusion_probability=table.number("occlusion_probability", 0.0, 1.0),
        no_marker_probability=table.number("no_marker_probability", 0.0, 1.0),
    )


@dataclass(frozen=True)
class SourceSettings:
    """Where frames come from (kind "synthetic" | "opencv", OpenCV device, UDP port) and how
    they travel on the bus (encoding "jpeg" | "bgr8" | "mono8", JPEG quality)."""

    kind: str
    device: str
    udp_port: int
    encoding: str
    jpeg_quality: int


def load_source(path: Path | str | None = None) -> SourceSettings:
    """Load configs/camera.toml `[source]`."""
    path = Path(path) if path else CONFIG_DIR / "camera.toml"
    data = _read(path)
    table = _Table(path, data, "source")
    stream = _Table(path, data, "stream")
    return SourceSettings(
        kind=table.choice("kind", ("synthetic", "opencv")),
        device=table.text("device", "0"),
        udp_port=table.integer("udp_port", 1, 65535, 5600),
        encoding=stream.choice("encoding", ("jpeg", "bgr8", "mono8"), "jpeg"),
        jpeg_quality=stream.integer("jpeg_quality", 10, 100, 92),
    )


def load_marker(path: Path | str | None = None) -> MarkerSpec:
    """Load the marker from configs/cage.toml `[marker]`."""
    path = Path(path) if path else CONFIG_DIR / "cage.toml"
    table = _Table(path, _read(path), "marker")
    return MarkerSpec(
        kind=table.choice("kind", ("apriltag", "qr")),
        tag_id=table.integer("id", 0, 586),
        qr_payload=table.text("qr_payload", "rovshield-cage-0"),
        size_m=table.number("size_m", 0.01, 5.0),
        centre_m=table.vector("centre_m", 3, -10.0, 10.0),  # type: ignore[arg-type]
    )


def load_perception(
    path: Path | str | None = None,
    camera: CameraModel | None = None,
    marker: MarkerSpec | None = None,
) -> PerceptionSettings:
    """Load configs/perception.toml (or `path`) with the camera and marker settings."""
    path = Path(path) if path else CONFIG_DIR / "perception.toml"
    data = _read(path)
    det = _Table(path, data, "detection")
    marker = marker or load_marker()
    noise = _Table(path, data, f"noise.{marker.kind}")
    filt = _Table(path, data, "filter")
    interval = _Table(path, data, "interval")
    sensors = _load_sensors(path, data)
    coefficients = tuple(
        noise.vector(name, 3, 0.0, 10.0) for name in ("x_m", "y_m", "z_m", "psi_rad")
    )
    for name, row in zip(("x_m", "y_m", "z_m", "psi_rad"), coefficients, strict=True):
        if sum(row) <= 0.0:
            raise ConfigError(
                f"{path}: noise.{marker.kind}.{name} must have a positive coefficient"
            )
    return PerceptionSettings(
        camera=camera or load_camera(),
        marker=marker,
        detection=DetectionSettings(
            max_reprojection_error_px=det.number(
                "max_reprojection_error_px", 0.0, 50.0, None, True
            ),
            min_side_px=det.number("min_side_px", 2.0, 2000.0),
            max_tilt_rad=math.radians(det.number("max_tilt_deg", 0.0, 90.0, None, True)),
            border_margin_px=det.number("border_margin_px", 0.0, 100.0),
        ),
        noise=NoiseModel(
            margin=noise.number("margin", 0.0, 100.0, None, True),
            angle_gain=noise.number("angle_gain", 0.0, 100.0),
            coefficients=coefficients,  # type: ignore[arg-type]
        ),
        filter=FilterSettings(
            max_accel_m_s2=filt.vector("max_accel_m_s2", 3, 1e-3, 100.0),  # type: ignore[arg-type]
            max_yaw_accel_rad_s2=filt.number("max_yaw_accel_rad_s2", 0.0, 100.0, None, True),
            process_accel_std=filt.vector("process_accel_std", 4, 1e-4, 100.0),  # type: ignore[arg-type]
            model_accel_std=filt.vector("model_accel_std", 4, 1e-4, 100.0),  # type: ignore[arg-type]
            process_model=filt.choice(
                "process_model", ("constant_velocity", "vehicle_model"), "constant_velocity"
            ),
            max_speed_m_s=filt.number("max_speed_m_s", 0.0, 20.0, None, True),
            max_yaw_rate_rad_s=filt.number("max_yaw_rate_rad_s", 0.0, 20.0, None, True),
            gate_probability=filt.number("gate_probability", 0.5, 1.0 - 1e-12),
            reinit_after_rejections=filt.integer("reinit_after_rejections", 1, 1000),
        ),
        interval=IntervalSettings(
            coverage=interval.number("coverage", 0.5, 1.0 - 1e-12),
            timeout_s=interval.number("timeout_s", 0.0, 60.0, None, True),
        ),
        sensors=sensors,
    )


def _flag(table: _Table, key: str, default: bool) -> bool:
    value = table.data.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{table._where(key)} must be true or false, got {value!r}")
    return value


def _load_sensors(path: Path, data: dict[str, Any]) -> SensorSettings:
    """[sensors] (optional: without it no rate sensor is fused)."""
    if "sensors" not in data:
        return SensorSettings()
    table = _Table(path, data, "sensors")
    default = SensorSettings()
    return SensorSettings(
        gyro=_flag(table, "gyro", default.gyro),
        dvl=_flag(table, "dvl", default.dvl),
        gyro_std_rad_s=table.number("gyro_std_rad_s", 0.0, 1.0, default.gyro_std_rad_s, True),
        dvl_std_m_s=table.number("dvl_std_m_s", 0.0, 1.0, default.dvl_std_m_s, True),
        margin=table.number("margin", 1.0, 10.0, default.margin),
        max_age_s=table.number("max_age_s", 0.0, 5.0, default.max_age_s, True),
        cage_heading_rad=math.radians(table.number("cage_heading_deg", -360.0, 360.0, 0.0)),
        model_accel_std=(
            table.vector("model_accel_std", 4, 1e-4, 100.0)  # type: ignore[arg-type]
            if "model_accel_std" in table.data
            else None
        ),
    )
