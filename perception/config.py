"""Perception settings loaded from TOML and validated: camera, marker, detection, noise, filter.

Files: configs/camera.toml (intrinsics, mount, stream, source, synthetic effects),
configs/cage.toml `[marker]` and `[[marker.extra]]` (the markers; perception.markers) and
configs/perception.toml. Every error names the file, the key and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perception.config_io import ConfigError, Table, read_toml
from perception.markers import MarkerSet, MarkerSpec, as_marker_set, layout_problems

__all__ = [
    "CONFIG_DIR",
    "CameraModel",
    "ConfigError",
    "DetectionSettings",
    "FilterSettings",
    "IntervalSettings",
    "MarkerSet",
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
class DetectionSettings:
    max_reprojection_error_px: float
    min_side_px: float
    max_tilt_rad: float
    border_margin_px: float
    # A tag joins the largest usable one when its side is at least this [px].
    min_extra_side_px: float = 30.0


@dataclass(frozen=True)
class NoiseModel:
    """Measurement std of (x, y, z [m], psi [rad]) as a function of range d and viewing angle a.

    sigma_i = margin * (c0_i + c1_i d + c2_i d^2) * (1 + angle_gain (1 / cos a - 1)).
    coefficients: shape (4, 3), rows x, y, z, psi. reference_size_m: the marker edge [m] the
    table was fitted at; a marker of edge s looks like that one scaled by q = s / s_ref (the
    same image from q times closer), so with it
        sigma_i(d, a, s) = q sigma_i(d / q, a) (positions), sigma_psi(d / q, a) (yaw)
    (None: the table is used as is for any size).
    """

    margin: float
    angle_gain: float
    coefficients: tuple[tuple[float, float, float], ...]
    reference_size_m: float | None = None
    correlation_y_psi: float = 0.0
    multi_tag_factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    def covariance(self, sigma: np.ndarray) -> np.ndarray:
        """Measurement covariance (4, 4) from the stds sigma (4,): diagonal, plus the y-psi
        term rho sigma_y sigma_psi."""
        r = np.diag(np.asarray(sigma, dtype=np.float64) ** 2)
        r[1, 3] = r[3, 1] = self.correlation_y_psi * sigma[1] * sigma[3]
        return r

    def sigma(
        self, range_m: float, view_angle_rad: float, size_m: float | None = None
    ) -> np.ndarray:
        """Per-measurement standard deviations, shape (4,), for a marker of edge size_m."""
        scale = 1.0
        if size_m is not None and self.reference_size_m is not None:
            scale = size_m / self.reference_size_m
        d = range_m / scale
        c = np.asarray(self.coefficients)
        ranged = c[:, 1] * d + c[:, 2] * d**2
        ranged[:3] *= scale
        base = c[:, 0] + ranged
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
    marker: MarkerSet
    detection: DetectionSettings
    noise: NoiseModel
    filter: FilterSettings
    interval: IntervalSettings
    sensors: SensorSettings = SensorSettings()


def load_camera(path: Path | str | None = None) -> CameraModel:
    """Load the camera model from configs/camera.toml (or `path`)."""
    path = Path(path) if path else CONFIG_DIR / "camera.toml"
    data = read_toml(path)
    intr = Table(path, data, "intrinsics")
    mount = Table(path, data, "mount")
    stream = Table(path, data, "stream")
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
    table = Table(path, read_toml(path), "synthetic")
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
    data = read_toml(path)
    table = Table(path, data, "source")
    stream = Table(path, data, "stream")
    return SourceSettings(
        kind=table.choice("kind", ("synthetic", "opencv")),
        device=table.text("device", "0"),
        udp_port=table.integer("udp_port", 1, 65535, 5600),
        encoding=stream.choice("encoding", ("jpeg", "bgr8", "mono8"), "jpeg"),
        jpeg_quality=stream.integer("jpeg_quality", 10, 100, 92),
    )


MAX_EXTRA_MARKERS = 8


def load_marker(path: Path | str | None = None) -> MarkerSet:
    """Load the markers from configs/cage.toml: `[marker]` (the main one) and the optional
    `[[marker.extra]]` AprilTags (id, size_m, centre_m each), validated as a layout
    (perception.markers.layout_problems; the wall size from `[cage]` when present)."""
    path = Path(path) if path else CONFIG_DIR / "cage.toml"
    data = read_toml(path)
    table = Table(path, data, "marker")
    kind = table.choice("kind", ("apriltag", "qr"))
    payload = table.text("qr_payload", "rovshield-cage-0")
    markers = [
        MarkerSpec(
            kind=kind,
            tag_id=table.integer("id", 0, 586),
            qr_payload=payload,
            size_m=table.number("size_m", 0.01, 5.0),
            centre_m=table.vector("centre_m", 3, -10.0, 10.0),  # type: ignore[arg-type]
        )
    ]
    extra = table.data.get("extra", [])
    if not isinstance(extra, list) or not all(isinstance(item, dict) for item in extra):
        raise ConfigError(f"{path}: marker.extra must be an array of tables ([[marker.extra]])")
    if len(extra) > MAX_EXTRA_MARKERS:
        raise ConfigError(
            f"{path}: marker.extra has {len(extra)} entries; at most {MAX_EXTRA_MARKERS}"
        )
    for index, item in enumerate(extra):
        entry = Table(path, {"entry": item}, "entry")
        entry.name = f"marker.extra[{index}]"
        unknown = sorted(set(item) - {"id", "size_m", "centre_m"})
        if unknown:
            raise ConfigError(
                f"{path}: marker.extra[{index}] has unknown keys {unknown}; "
                "allowed: id, size_m, centre_m"
            )
        markers.append(
            MarkerSpec(
                kind="apriltag",
                tag_id=entry.integer("id", 0, 586),
                qr_payload=payload,
                size_m=entry.number("size_m", 0.01, 5.0),
                centre_m=entry.vector("centre_m", 3, -10.0, 10.0),  # type: ignore[arg-type]
            )
        )
    cage = data.get("cage") if isinstance(data.get("cage"), dict) else {}
    half_width, half_height = (
        0.5 * cage[key] if isinstance(cage.get(key), int | float) else None
        for key in ("inner_width_m", "inner_height_m")
    )
    marker_set = MarkerSet(tuple(markers))
    problems = layout_problems(marker_set, half_width, half_height)
    if problems:
        raise ConfigError(f"{path}: " + "; ".join(problems))
    return marker_set


def load_perception(
    path: Path | str | None = None,
    camera: CameraModel | None = None,
    marker: MarkerSpec | MarkerSet | None = None,
) -> PerceptionSettings:
    """Load configs/perception.toml (or `path`) with the camera and marker settings."""
    path = Path(path) if path else CONFIG_DIR / "perception.toml"
    data = read_toml(path)
    det = Table(path, data, "detection")
    marker = as_marker_set(marker) if marker is not None else load_marker()
    noise = Table(path, data, f"noise.{marker.kind}")
    filt = Table(path, data, "filter")
    interval = Table(path, data, "interval")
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
            min_extra_side_px=det.number("min_extra_side_px", 2.0, 2000.0, 30.0),
        ),
        noise=NoiseModel(
            margin=noise.number("margin", 0.0, 100.0, None, True),
            angle_gain=noise.number("angle_gain", 0.0, 100.0),
            coefficients=coefficients,  # type: ignore[arg-type]
            reference_size_m=(
                noise.number("reference_size_m", 0.01, 5.0)
                if "reference_size_m" in noise.data
                else None
            ),
            correlation_y_psi=noise.number("correlation_y_psi", -0.99, 0.99, 0.0),
            multi_tag_factor=noise.vector(  # type: ignore[arg-type]
                "multi_tag_factor", 4, 0.05, 10.0, [1.0, 1.0, 1.0, 1.0]
            ),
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


def _flag(table: Table, key: str, default: bool) -> bool:
    value = table.data.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{table._where(key)} must be true or false, got {value!r}")
    return value


def _load_sensors(path: Path, data: dict[str, Any]) -> SensorSettings:
    """[sensors] (optional: without it no rate sensor is fused)."""
    if "sensors" not in data:
        return SensorSettings()
    table = Table(path, data, "sensors")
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
