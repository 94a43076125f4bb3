"""The autopilot's rate sensors as filter measurements: gyro yaw rate and DVL velocity.

A `RateMeasurement` is a linear measurement of some of the filter's cage-frame rates
(x', y', z', psi'; perception.filter) taken at `stamp`:
- gyro (ATTITUDE.yawspeed): z = r = psi' (roll and pitch are held at zero, so the body yaw
  rate is the cage-frame yaw rate); std = margin * gyro_std_rad_s.
- DVL through ArduSub (LOCAL_POSITION_NED vx, vy, vz, NED): the cage frame is NED turned by
  the cage's heading h about down, so
      (x', y') = R_z(-h) (v_N, v_E),   z' = v_D
  The DVL's body-frame noise (std sigma per axis, isotropic in the horizontal plane) keeps
  std sigma per axis after any rotation; std = margin * dvl_std_m_s.
Samples older than max_age_s at the frame time, later than the frame, or with a non-finite
value are refused with the reason (a string) instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.config import SensorSettings

__all__ = [
    "RateMeasurement",
    "dvl_measurement",
    "gyro_measurement",
    "telemetry_samples",
    "usable_sample_time",
]

# Filter-state indices of the cage-frame rates x', y', z', psi'.
YAW_RATE_INDEX = 7
VELOCITY_INDICES = (4, 5, 6)


@dataclass(frozen=True)
class RateMeasurement:
    """z = s[indices] + n at time stamp [s]: value (m,), sigma (m,) std, indices (m,)
    filter-state indices; source names the sensor (for logs)."""

    stamp: float
    indices: tuple[int, ...]
    value: np.ndarray
    sigma: np.ndarray
    source: str


def usable_sample_time(sample_stamp: object, frame_stamp: float, max_age_s: float) -> str | None:
    """None when a sample taken at sample_stamp [s] may be used with a frame at frame_stamp,
    else why not."""
    if not (isinstance(sample_stamp, int | float) and math.isfinite(sample_stamp)):
        return f"sample time {sample_stamp!r} is not a finite number"
    age = frame_stamp - sample_stamp
    if age > max_age_s:
        return f"sample is {age:.3f} s older than the frame (> {max_age_s} s): stale"
    if age < 0.0:
        return f"sample is {-age:.3f} s after the frame"
    return None


def gyro_measurement(
    yaw_rate_rad_s: object, sample_stamp: object, frame_stamp: float, settings: SensorSettings
) -> RateMeasurement | str:
    """The gyro's yaw rate [rad/s] taken at sample_stamp [s] as a measurement of psi'."""
    if not settings.gyro:
        return "gyro disabled in [sensors]"
    reason = usable_sample_time(sample_stamp, frame_stamp, settings.max_age_s)
    if reason is not None:
        return f"gyro: {reason}"
    if not (isinstance(yaw_rate_rad_s, int | float) and math.isfinite(yaw_rate_rad_s)):
        return f"gyro: yaw rate {yaw_rate_rad_s!r} is not a finite number"
    return RateMeasurement(
        stamp=float(sample_stamp),  # type: ignore[arg-type]
        indices=(YAW_RATE_INDEX,),
        value=np.array([float(yaw_rate_rad_s)]),
        sigma=np.array([settings.margin * settings.gyro_std_rad_s]),
        source="gyro",
    )


def dvl_measurement(
    velocity_ned: object, sample_stamp: object, frame_stamp: float, settings: SensorSettings
) -> RateMeasurement | str:
    """The DVL velocity (v_N, v_E, v_D) [m/s] taken at sample_stamp [s] as a measurement of
    the cage-frame rates (x', y', z')."""
    if not settings.dvl:
        return "DVL disabled in [sensors]"
    reason = usable_sample_time(sample_stamp, frame_stamp, settings.max_age_s)
    if reason is not None:
        return f"DVL: {reason}"
    try:
        ned = np.asarray(velocity_ned, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return f"DVL: velocity {velocity_ned!r} is not a list of numbers"
    if ned.shape != (3,):
        return f"DVL: velocity must have 3 components, got shape {ned.shape}"
    if not np.all(np.isfinite(ned)):
        return f"DVL: velocity {ned.tolist()} is not finite"
    c, s = math.cos(settings.cage_heading_rad), math.sin(settings.cage_heading_rad)
    # (x', y') = R_z(-h) (v_N, v_E)
    cage = np.array([c * ned[0] + s * ned[1], -s * ned[0] + c * ned[1], ned[2]])
    return RateMeasurement(
        stamp=float(sample_stamp),  # type: ignore[arg-type]
        indices=VELOCITY_INDICES,
        value=cage,
        sigma=np.full(3, settings.margin * settings.dvl_std_m_s),
        source="DVL",
    )


def telemetry_samples(
    telemetry: object, now: float, settings: SensorSettings
) -> tuple[list[RateMeasurement], list[str]]:
    """The enabled rate samples in a bus.messages.Telemetry received at `now` [s] (same
    monotonic clock), and the reasons for those refused. A sample's time is the message's
    stamp minus the age the driver reported for it; a sensor the message does not report
    (None) is skipped without a reason."""
    samples: list[RateMeasurement] = []
    refused: list[str] = []
    stamp = getattr(telemetry, "stamp", None)
    readings = (
        (settings.gyro, "yaw_rate_rad_s", "attitude_age_s", gyro_measurement),
        (settings.dvl, "velocity_ned", "velocity_age_s", dvl_measurement),
    )
    for enabled, value_name, age_name, measure in readings:
        value, age = getattr(telemetry, value_name, None), getattr(telemetry, age_name, None)
        if not enabled or value is None:
            continue
        if not (isinstance(age, int | float) and math.isfinite(age) and age >= 0.0):
            refused.append(f"{value_name}: age {age!r} is not a non-negative number")
            continue
        if not (isinstance(stamp, int | float) and math.isfinite(stamp)):
            refused.append(f"telemetry stamp {stamp!r} is not a finite number")
            continue
        got = measure(value, stamp - age, now, settings)
        if isinstance(got, str):
            refused.append(got)
        else:
            samples.append(got)
    return samples, refused
