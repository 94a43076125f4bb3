"""Frame -> estimate, pure of I/O: validation, detection, pose, Kalman filter, interval.

`Perception(settings).process(image, stamp)` returns a `FrameResult` with the published
`Estimate` and what happened to the frame (rejection reason, measurement). A bad frame or a
backwards time stamp gives an invalid estimate with the reason; the filter itself is left as
it was, so the next good frame carries on. Gyro / DVL samples (perception.sensors) are passed
with the frame (`rates`) and fused at their own times; `extend(rates)` gives the estimate at
the newest sample after the last frame.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from perception.config import NoiseModel, PerceptionSettings
from perception.detection import MarkerDetector
from perception.filter import DockingKalman
from perception.frames import frame_to_gray
from perception.interval import (
    Estimate,
    bonferroni_k,
    invalid_estimate,
    observation_interval,
)
from perception.pose import PoseMeasurement, estimate_pose
from perception.sensors import RateMeasurement

__all__ = ["FrameResult", "Perception", "measurement_sigma"]

log = logging.getLogger(__name__)


def sanitized_command(command: Any) -> np.ndarray | None:
    """The applied command as 4 numbers clipped to [-1, 1], or None when unknown or bad (wrong
    shape, non-finite): the filter then predicts without it."""
    if command is None:
        return None
    command = np.asarray(command, dtype=np.float64).reshape(-1)
    if command.shape != (4,) or not np.all(np.isfinite(command)):
        return None
    return np.clip(command, -1.0, 1.0)


@dataclass(frozen=True)
class FrameResult:
    """estimate: what to publish; frame_ok: the frame passed validation; detected: the
    marker was found; measurement: the accepted pose (None when none); note: why a frame,
    detection or measurement was dropped ("" when all went through)."""

    estimate: Estimate
    frame_ok: bool
    detected: bool
    measurement: PoseMeasurement | None
    note: str


def measurement_sigma(noise: NoiseModel, measurement: PoseMeasurement) -> np.ndarray:
    """Std (4,) of a pose solved from one or more markers: per state the smallest of the
    markers' own sigmas (least squares over all their corners is at least as good as over the
    best one's alone), times the noise model's multi_tag_factor when the main marker (index 0)
    was solved with another."""
    if not measurement.views:
        return noise.sigma(measurement.range_m, measurement.view_angle_rad)
    sigmas = [noise.sigma(v.range_m, v.view_angle_rad, v.size_m) for v in measurement.views]
    best = np.min(np.stack(sigmas), axis=0)
    # Calibrated on the main tag solved with a small one: their corners spread over the main
    # tag, which fixes its yaw-lateral ambiguity. Small tags alone have no such spread.
    if len(sigmas) > 1 and any(view.index == 0 for view in measurement.views):
        best = best * np.asarray(noise.multi_tag_factor)
    return best


class Perception:
    """Stateful pipeline (the filter carries over frames); not thread-safe."""

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings
        self.detector = MarkerDetector(settings.marker)
        vehicle = None
        if settings.filter.process_model == "vehicle_model":
            from shield.plant import load_vehicle

            vehicle = load_vehicle()
        # A pause of more than 2.5 frame periods is a lost-marker gap (see DockingKalman).
        self.filter = DockingKalman(
            settings.filter,
            timeout_s=settings.interval.timeout_s,
            gap_s=2.5 / settings.camera.fps,
            k=bonferroni_k(settings.interval.coverage),
            step_s=1.0 / settings.camera.fps,
            vehicle=vehicle,
            rate_model_accel_std=settings.sensors.model_accel_std,
        )
        self._last_stamp = -math.inf

    def estimate_at(self, stamp: float) -> Estimate:
        """The current estimate carried to `stamp` [s] without a new frame (from the newest
        posterior: the last frame's, or its extension by rate samples)."""
        s = self.settings
        latest = self.filter.latest()
        if latest is None or self.filter.snapshot is None or stamp < latest.stamp:
            return observation_interval(self.filter.snapshot, stamp, s.filter, s.interval)
        detection = self.filter.snapshot.stamp
        return observation_interval(latest, stamp, s.filter, s.interval, detection)

    def extend(self, rates: Sequence[RateMeasurement], command: Any = None) -> Estimate | None:
        """The estimate at the newest rate sample taken after the last frame (gyro, DVL),
        fused onto that frame's posterior (DockingKalman.extend); None when there is none.
        command: the command applied since that frame, when known."""
        command = sanitized_command(command)
        try:
            extended = self.filter.extend(rates, command)
        except Exception:  # noqa: BLE001 - a sensor sample must never take the node down
            log.exception("rate-sensor update failed")
            return None
        if extended is None:
            return None
        return self.estimate_at(extended.stamp)

    def process(
        self,
        image: Any,
        stamp: float,
        command: Any = None,
        rates: Sequence[RateMeasurement] = (),
    ) -> FrameResult:
        """Run one frame taken at monotonic time `stamp` [s].

        command: the (surge, sway, heave, yaw) command applied since the previous frame, when
        known (used by the "vehicle_model" process model; ignored when non-finite).
        rates: gyro / DVL samples (perception.sensors, already checked); the filter fuses
        those taken since its last update, at their own times.
        """
        if not (isinstance(stamp, int | float) and math.isfinite(stamp)):
            return self.reject(f"frame time stamp {stamp!r} is not a finite number", None)
        if stamp < self._last_stamp:
            return self.reject(
                f"frame time {stamp} is before the previous {self._last_stamp}", None
            )
        gray, reason = frame_to_gray(image, self.settings.camera)
        if gray is None:
            return self.reject(reason, float(stamp))
        self._last_stamp = float(stamp)
        command = sanitized_command(command)
        try:
            return self.process_gray(gray, float(stamp), command, rates)
        except Exception as error:  # noqa: BLE001 - a frame must never take the node down
            # OpenCV or linear-algebra breakdowns on a strange frame: drop the frame, loudly.
            log.exception("frame processing failed")
            return self.reject(f"processing failed: {type(error).__name__}: {error}", stamp)

    def process_gray(
        self,
        gray: np.ndarray,
        stamp: float,
        command: np.ndarray | None = None,
        rates: Sequence[RateMeasurement] = (),
    ) -> FrameResult:
        """Run a validated grayscale frame (see perception.frames)."""
        s = self.settings
        detection = self.detector.detect(gray)
        if detection is None:
            return FrameResult(self.estimate_at(stamp), True, False, None, "marker not found")
        measurement = estimate_pose(detection, s.camera, s.marker, s.detection)
        if isinstance(measurement, str):
            return FrameResult(self.estimate_at(stamp), True, True, None, measurement)
        sigma = measurement_sigma(s.noise, measurement)
        covariance = s.noise.covariance(sigma)
        gated = self.filter.update(measurement.pose, sigma, stamp, command, rates, covariance)
        if gated is not None:
            return FrameResult(self.estimate_at(stamp), True, True, None, gated)
        return FrameResult(self.estimate_at(stamp), True, True, measurement, "")

    def reject(self, reason: str, stamp: float | None) -> FrameResult:
        """Invalid estimate for a bad frame: the carried-forward box, but flagged unusable."""
        log.warning("bad frame rejected: %s", reason)
        if stamp is None or self.filter.snapshot is None or stamp < self.filter.snapshot.stamp:
            estimate = invalid_estimate(f"bad frame: {reason}")
        else:
            estimate = replace(self.estimate_at(stamp), valid=False, reason=f"bad frame: {reason}")
        return FrameResult(estimate, False, False, None, reason)
