"""Pose accuracy against the renderer's ground truth, and the detection range of each marker."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perception.config import load_effects, load_perception
from perception.detection import MarkerDetector
from perception.frames import frame_to_gray
from perception.pose import estimate_pose
from sim_stub.camera import NO_EFFECTS, render

SETTINGS = load_perception()
EFFECTS = load_effects()


def measure(state: np.ndarray, marker, effects, rng, detector):
    image, truth = render(state, SETTINGS.camera, marker, rng, effects)
    gray, reason = frame_to_gray(image, SETTINGS.camera)
    assert gray is not None, reason
    detection = detector.detect(gray)
    if detection is None:
        return None, truth
    return estimate_pose(detection, SETTINGS.camera, marker, SETTINGS.detection), truth


@pytest.mark.parametrize("nose_distance_m", [0.6, 1.2, 2.2])
def test_pose_accuracy_over_ranges_and_angles(nose_distance_m: float) -> None:
    rng = np.random.default_rng(int(nose_distance_m * 10))
    detector = MarkerDetector(SETTINGS.marker)
    errors = []
    for psi in (-0.3, 0.0, 0.3):
        for y in (-0.2, 0.2):
            state = np.array([-nose_distance_m - 0.23, y, 0.05, psi, 0, 0, 0, 0.0])
            pose, truth = measure(state, SETTINGS.marker, EFFECTS, rng, detector)
            if pose is None or isinstance(pose, str):
                continue
            error = pose.pose - state[:4]
            error[3] = math.remainder(error[3], 2 * math.pi)
            # Each error lies within 4 sigma of the calibrated noise model.
            sigma = SETTINGS.noise.sigma(truth.range_m, truth.view_angle_rad)
            assert np.all(np.abs(error) <= 4.0 * sigma), (error, sigma)
            errors.append(error)
    assert len(errors) >= 4  # most of the six views are measured
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    # The 0.40 m AprilTag: centimetre-level x and z out to 2 m, y limited by yaw at range.
    range_m = nose_distance_m + 0.45
    assert rms[0] < 0.005 * range_m**2 + 0.002
    assert rms[2] < 0.002 * range_m + 0.001
    assert rms[3] < math.radians(1.0) * range_m**2 + 0.002


def detection_range(kind: str, size_m: float) -> float:
    """Largest camera-to-marker range [m] (on a coarse grid) at which the marker is decoded,
    head-on, in clear water with sensor noise."""
    # The main marker alone (no nested tag), of that kind and size.
    marker = dataclasses.replace(SETTINGS.marker.main, kind=kind, size_m=size_m)
    detector = MarkerDetector(marker)
    effects = dataclasses.replace(NO_EFFECTS, noise_sigma=(2.0, 2.0), blur_sigma_px=(0.5, 0.5))
    rng = np.random.default_rng(0)
    best = 0.0
    offset = SETTINGS.camera.mount_offset_m[0]
    for range_m in (0.8, 1.1, 1.4, 1.7, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0):
        state = np.array([marker.centre_m[0] - offset - range_m, 0.0, 0.03, 0.05, 0, 0, 0, 0])
        image, _ = render(state, SETTINGS.camera, marker, rng, effects)
        gray, _ = frame_to_gray(image, SETTINGS.camera)
        if detector.detect(gray) is not None:
            best = range_m
    return best


def test_detection_range_of_each_marker_kind_at_020_m() -> None:
    # Facts: at 640x480 a 0.20 m QR decodes to about 1.3 m, an AprilTag 36h11 to about 2.5 m.
    qr = detection_range("qr", 0.20)
    tag = detection_range("apriltag", 0.20)
    assert 0.8 <= qr <= 2.5
    assert 2.0 <= tag <= 5.0
    assert tag > qr


def test_configured_marker_is_seen_from_the_start_region() -> None:
    # The vehicle starts 1.2-2.5 m before the opening: marker 2-3.4 m away (plus the mount).
    assert detection_range(SETTINGS.marker.kind, SETTINGS.marker.size_m) >= 3.5


def test_no_marker_frame_gives_no_detection() -> None:
    detector = MarkerDetector(SETTINGS.marker)
    effects = dataclasses.replace(EFFECTS, no_marker_probability=1.0)
    state = np.array([-1.0, 0.0, 0.0, 0.0, 0, 0, 0, 0])
    pose, truth = measure(state, SETTINGS.marker, effects, np.random.default_rng(1), detector)
    assert truth.dropped and not truth.marker_visible and pose is None


def test_renderer_is_deterministic_with_a_seed() -> None:
    state = np.array([-1.5, 0.1, 0.0, 0.1, 0, 0, 0, 0])
    a, _ = render(state, SETTINGS.camera, SETTINGS.marker, np.random.default_rng(7), EFFECTS)
    b, _ = render(state, SETTINGS.camera, SETTINGS.marker, np.random.default_rng(7), EFFECTS)
    c, _ = render(state, SETTINGS.camera, SETTINGS.marker, np.random.default_rng(8), EFFECTS)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
