"""Calibrating the measurement noise model from measured pose errors (honestly, with margin).

`measure_errors` renders random static poses over the approach region with the configured
effects and records (range, viewing angle, pose error (4,)) for every accepted detection.
`fit_noise_model` fits sigma_i(d) = c0 + c1 d + c2 d^2 (non-negative least squares on the
per-range-bin RMS errors), with the angle factor fixed, then picks the margin so that the
normalised errors |e_i| / sigma_i reach the two-sided per-state Bonferroni quantile no more
often than the coverage allows, times a safety factor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.config import NoiseModel, PerceptionSettings, SyntheticEffects
from perception.markers import as_marker_set

__all__ = ["ErrorSamples", "fit_noise_model", "measure_errors"]


@dataclass(frozen=True)
class ErrorSamples:
    """range_m (N,), view_angle_rad (N,), errors (N, 4) measured - true (x, y, z, psi)."""

    range_m: np.ndarray
    view_angle_rad: np.ndarray
    errors: np.ndarray
    attempts: int

    def binned_rms(self, bins: int = 6) -> list[dict]:
        """RMS error (x, y, z, psi) per range bin of equal counts."""
        if len(self.range_m) < bins:
            return []
        edges = np.quantile(self.range_m, np.linspace(0.0, 1.0, bins + 1))
        rows = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            inside = (self.range_m >= lo) & (self.range_m <= hi)
            rows.append(
                {
                    "range_m": float(np.mean(self.range_m[inside])),
                    "count": int(inside.sum()),
                    "rms": np.sqrt(np.mean(self.errors[inside] ** 2, axis=0)).tolist(),
                }
            )
        return rows


def measure_errors(
    settings: PerceptionSettings, effects: SyntheticEffects, samples: int, seed: int
) -> ErrorSamples:
    """Pose errors of single frames at random poses (x_body in [-3.1, 0.2] m)."""
    from perception.detection import MarkerDetector
    from perception.frames import frame_to_gray
    from perception.pose import estimate_pose
    from sim_stub.camera import render

    rng = np.random.default_rng(seed)
    # The table is the main (reference) tag's: calibrate on it alone; other tags use it scaled
    # (NoiseModel.reference_size_m).
    marker = as_marker_set(settings.marker).main
    detector = MarkerDetector(marker)
    ranges, angles, errors = [], [], []
    for _ in range(samples):
        state = np.zeros(8)
        state[0] = rng.uniform(-3.1, 0.2)
        state[1] = rng.uniform(-0.35, 0.35)
        state[2] = rng.uniform(-0.25, 0.25)
        state[3] = rng.uniform(-0.4, 0.4)
        image, _ = render(state, settings.camera, marker, rng, effects)
        gray, _ = frame_to_gray(image, settings.camera)
        detection = None if gray is None else detector.detect(gray)
        if detection is None:
            continue
        pose = estimate_pose(detection, settings.camera, marker, settings.detection)
        if isinstance(pose, str):
            continue
        error = pose.pose - state[:4]
        error[3] = math.remainder(error[3], 2.0 * math.pi)
        ranges.append(pose.range_m)
        angles.append(pose.view_angle_rad)
        errors.append(error)
    return ErrorSamples(np.array(ranges), np.array(angles), np.array(errors), samples)


def fit_noise_model(
    samples: ErrorSamples,
    coverage: float,
    angle_gain: float = 1.0,
    safety: float = 1.25,
    bins: int = 8,
) -> NoiseModel:
    """A NoiseModel whose sigma bounds the measured errors at `coverage` (see module doc)."""
    from scipy.optimize import nnls
    from scipy.stats import norm

    d = samples.range_m
    factor = 1.0 + angle_gain * (1.0 / np.cos(np.minimum(samples.view_angle_rad, 1.39)) - 1.0)
    scaled = samples.errors / factor[:, None]
    edges = np.quantile(d, np.linspace(0.0, 1.0, bins + 1))
    centres, rms = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (d >= lo) & (d <= hi)
        if inside.sum() < 5:
            continue
        centres.append(float(np.mean(d[inside])))
        rms.append(np.sqrt(np.mean(scaled[inside] ** 2, axis=0)))
    centres_arr, rms_arr = np.array(centres), np.array(rms)
    design = np.stack([np.ones_like(centres_arr), centres_arr, centres_arr**2], axis=1)
    coefficients = []
    for i in range(4):
        c, _ = nnls(design, rms_arr[:, i])
        # A floor: no measurement is better than a tenth of the smallest binned RMS.
        c[0] = max(c[0], 0.1 * float(rms_arr[:, i].min()))
        coefficients.append(tuple(float(v) for v in c))
    model = NoiseModel(1.0, angle_gain, tuple(coefficients))  # type: ignore[arg-type]
    sigma = np.array([model.sigma(r, a) for r, a in zip(d, samples.view_angle_rad, strict=True)])
    normalised = np.abs(samples.errors) / sigma
    k = float(norm.ppf(1.0 - (1.0 - coverage) / (2.0 * 8)))
    # The margin that puts the coverage quantile of the normalised errors at k, per state.
    quantile = np.quantile(normalised, 1.0 - (1.0 - coverage) / 8.0, axis=0)
    margin = safety * max(1.0, float(np.max(quantile)) / k)
    return NoiseModel(margin, angle_gain, tuple(coefficients))  # type: ignore[arg-type]
