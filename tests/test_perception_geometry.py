"""Geometry, pose from exact corners, and interval arithmetic of the observation box."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.config import load_perception
from perception.detection import Detection
from perception.filter import FilterSnapshot
from perception.geometry import R_CAGE_FROM_MARKER, cage_to_camera, vehicle_pose_from_marker
from perception.interval import (
    body_velocity_bounds,
    cos_interval,
    observation_interval,
    sin_interval,
)
from perception.pose import estimate_pose
from sim_stub.camera import true_marker_corners

SETTINGS = load_perception()


def random_pose(rng: np.random.Generator) -> np.ndarray:
    state = np.zeros(8)
    state[:4] = [rng.uniform(-3.0, -0.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 0.0]
    state[3] = rng.uniform(-0.4, 0.4)
    return state


def test_marker_pose_round_trip_recovers_vehicle_pose() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        state = random_pose(rng)
        r_kc, t = cage_to_camera(state, SETTINGS.camera)
        # X_K = R_KC (R_CM X_M + c) + t  =>  R_KM = R_KC R_CM, t_KM = R_KC c + t
        r_km = r_kc @ R_CAGE_FROM_MARKER
        t_km = r_kc @ np.asarray(SETTINGS.marker.centre_m) + t
        pose, roll, pitch = vehicle_pose_from_marker(r_km, t_km, SETTINGS.camera, SETTINGS.marker)
        np.testing.assert_allclose(pose, state[:4], atol=1e-9)
        assert abs(roll) < 1e-9 and abs(pitch) < 1e-9


def test_pose_from_exact_corners_is_exact() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        state = random_pose(rng)
        corners = true_marker_corners(state, SETTINGS.camera, SETTINGS.marker)
        result = estimate_pose(
            Detection.single(corners, "apriltag"),
            SETTINGS.camera,
            SETTINGS.marker,
            SETTINGS.detection,
        )
        assert not isinstance(result, str), result
        np.testing.assert_allclose(result.pose, state[:4], atol=1e-5)
        assert result.reprojection_px < 1e-3


def test_pose_rejects_corners_that_fit_no_square() -> None:
    corners = np.array([[300.0, 200.0], [360.0, 205.0], [380.0, 290.0], [290.0, 260.0]])
    result = estimate_pose(
        Detection.single(corners, "apriltag"), SETTINGS.camera, SETTINGS.marker, SETTINGS.detection
    )
    assert isinstance(result, str) and ("reprojection" in result or "level" in result)


@settings(max_examples=300, deadline=None)
@given(
    lo=st.floats(-12.0, 12.0, allow_nan=False),
    width=st.floats(0.0, 7.0, allow_nan=False),
)
def test_sin_cos_intervals_enclose_samples(lo: float, width: float) -> None:
    hi = lo + width
    xs = np.linspace(lo, hi, 401)
    c_lo, c_hi = cos_interval(lo, hi)
    s_lo, s_hi = sin_interval(lo, hi)
    assert c_lo <= np.cos(xs).min() and np.cos(xs).max() <= c_hi
    assert s_lo <= np.sin(xs).min() and np.sin(xs).max() <= s_hi
    assert c_lo >= -1.0 and c_hi <= 1.0


@settings(max_examples=200, deadline=None)
@given(
    psi=st.floats(-3.5, 3.5),
    psi_width=st.floats(0.0, 1.0),
    xd=st.floats(-1.5, 1.5),
    xd_width=st.floats(0.0, 1.0),
    yd=st.floats(-1.5, 1.5),
    yd_width=st.floats(0.0, 1.0),
)
def test_body_velocity_bounds_hold_every_state_of_the_box(
    psi: float, psi_width: float, xd: float, xd_width: float, yd: float, yd_width: float
) -> None:
    box_psi, box_x, box_y = (psi, psi + psi_width), (xd, xd + xd_width), (yd, yd + yd_width)
    (u_lo, u_hi), (v_lo, v_hi) = body_velocity_bounds(box_psi, box_x, box_y)
    rng = np.random.default_rng(0)
    # Corners of the box and random interior points.
    p = np.concatenate([rng.uniform(*box_psi, 300), np.array(box_psi).repeat(4)])
    x = np.concatenate([rng.uniform(*box_x, 300), np.tile(np.array(box_x).repeat(2), 2)])
    y = np.concatenate([rng.uniform(*box_y, 300), np.tile(np.array(box_y), 4)])
    u = np.cos(p) * x + np.sin(p) * y
    v = -np.sin(p) * x + np.cos(p) * y
    slack = 1e-12
    assert np.all(u >= u_lo - slack) and np.all(u <= u_hi + slack)
    assert np.all(v >= v_lo - slack) and np.all(v <= v_hi + slack)


def test_observation_box_is_finite_ordered_and_holds_its_mean() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        mean = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 1), rng.uniform(-1, 1, 4)])
        a = rng.normal(size=(8, 8)) * 0.05
        snapshot = FilterSnapshot(mean, a @ a.T + 1e-6 * np.eye(8), 0.0, 5)
        estimate = observation_interval(
            snapshot, rng.uniform(0, 1), SETTINGS.filter, SETTINGS.interval
        )
        assert np.all(np.isfinite(estimate.lower)) and np.all(np.isfinite(estimate.upper))
        assert np.all(estimate.lower <= estimate.upper)
        assert estimate.contains(estimate.mean)[:4].all()


def test_psi_containment_uses_the_circle() -> None:
    snapshot = FilterSnapshot(
        np.array([0, 0, 0, math.pi - 0.01, 0, 0, 0, 0.0]), np.eye(8) * 1e-4, 0.0, 3
    )
    estimate = observation_interval(snapshot, 0.0, SETTINGS.filter, SETTINGS.interval)
    truth = np.array([0, 0, 0, -math.pi + 0.005, 0, 0, 0, 0.0])
    assert estimate.contains(truth)[3]


@pytest.mark.parametrize("coverage", [0.9, 0.999])
def test_bonferroni_width_matches_coverage(coverage: float) -> None:
    from scipy.stats import norm

    from perception.interval import bonferroni_k

    k = bonferroni_k(coverage)
    per_state = 2.0 * norm.cdf(k) - 1.0
    assert per_state**8 >= coverage  # independent case: the joint is at least the target
    assert 1.0 - 8.0 * (1.0 - per_state) == pytest.approx(coverage)
