"""Vehicle pose in the cage frame from the markers' corners.

One marker seen: cv2.solvePnPGeneric with SOLVEPNP_IPPE_SQUARE gives the (up to two)
planar-square solutions. Several: cv2.solvePnP (SOLVEPNP_SQPNP) over all their corners at
once (cage-frame object points), plus the largest tag's IPPE solutions as further starts.
Each start is mapped to the vehicle through the camera's mounting transform and refined in the
vehicle's own four degrees of freedom (x, y, z, psi; roll and pitch are held at zero, contract
section 1) by Gauss-Newton on the reprojection error of all corners. The solution with the
smaller error wins; it is rejected when the RMS reprojection error is above the limit. A tag
that is too small in the image or touches its border is left out (the pose is rejected when
no tag is left). The largest usable tag needs a side of `min_side_px`: a tag of edge s with
side p px looks like the 0.40 m reference tag at range fx s_ref / p, and below 40 px that is
past the calibrated ranges of the noise table (a 33 px tiny tag alone in an image corner had
a 3-sigma z bias); a smaller tag joins it from `min_extra_side_px`. The rejection reason is
returned, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.config import CameraModel, DetectionSettings
from perception.detection import Detection
from perception.geometry import (
    cage_to_camera,
    marker_corners_cage,
    marker_object_points,
    vehicle_pose_from_camera,
    vehicle_pose_from_marker,
)
from perception.markers import MarkerSet, MarkerSpec, as_marker_set

__all__ = ["MarkerView", "PoseMeasurement", "estimate_pose", "reprojection_rms"]

GAUSS_NEWTON_ITERATIONS = 6
FINITE_STEP = 1e-6
# A refinement step longer than this (m or rad) means the start was wrong, not close.
MAX_STEP = 1.0


@dataclass(frozen=True)
class MarkerView:
    """How one marker used in a pose was seen: its index in the set, edge size_m [m],
    range_m (camera to its centre) and view_angle_rad (off its normal)."""

    index: int
    size_m: float
    range_m: float
    view_angle_rad: float


@dataclass(frozen=True)
class PoseMeasurement:
    """pose (4,): x, y, z [m], psi [rad] of the vehicle in C; range_m / view_angle_rad: of the
    largest marker used; reprojection_px: RMS corner error over all markers used; views: every
    marker used (the noise model takes the best of them)."""

    pose: np.ndarray
    range_m: float
    view_angle_rad: float
    reprojection_px: float
    views: tuple[MarkerView, ...] = ()


def _project(pose: np.ndarray, camera: CameraModel, marker_points: np.ndarray) -> np.ndarray:
    import cv2

    r_kc, t = cage_to_camera(pose, camera)
    rvec, _ = cv2.Rodrigues(r_kc)
    pixels, _ = cv2.projectPoints(marker_points, rvec, t, camera.matrix, camera.dist_coeffs)
    return pixels.reshape(-1)


def reprojection_rms(
    pose: np.ndarray, corners: np.ndarray, camera: CameraModel, marker: MarkerSpec | np.ndarray
) -> float:
    """RMS distance [px] between the corners (N, 2) and those projected from pose (4,); marker:
    one marker (N = 4) or the cage-frame object points (N, 3) themselves."""
    points = marker if isinstance(marker, np.ndarray) else marker_corners_cage(marker)
    residual = _project(pose, camera, points) - corners.reshape(-1)
    return float(np.sqrt(np.mean(residual.reshape(-1, 2) ** 2, axis=0).sum()))


def _refine_four_dof(
    pose: np.ndarray, corners: np.ndarray, camera: CameraModel, points: np.ndarray
) -> np.ndarray | None:
    """Gauss-Newton over (x, y, z, psi) minimising |project(pose) - corners|^2.

    None when it breaks down (non-finite numbers, a step of more than MAX_STEP); the caller
    then has no pose for this solution.
    """
    target = corners.reshape(-1)
    pose = pose.copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        base = _project(pose, camera, points)
        residual = base - target
        jacobian = np.empty((target.size, 4))
        for j in range(4):
            step = np.zeros(4)
            step[j] = FINITE_STEP
            jacobian[:, j] = (_project(pose + step, camera, points) - base) / FINITE_STEP
        if not (np.all(np.isfinite(residual)) and np.all(np.isfinite(jacobian))):
            return None
        # delta = -(J^T J)^-1 J^T r
        try:
            delta, *_ = np.linalg.lstsq(jacobian, -residual, rcond=None)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(delta)) or np.max(np.abs(delta)) > MAX_STEP:
            return None
        pose += delta
        if np.max(np.abs(delta)) < 1e-9:
            break
    pose[3] = math.atan2(math.sin(pose[3]), math.cos(pose[3]))
    return pose


def _tag_problem(
    corners: np.ndarray, camera: CameraModel, settings: DetectionSettings, min_side_px: float
) -> str:
    """Why one tag's corners (4, 2) cannot be used ("" when they can)."""
    if not np.all(np.isfinite(corners)):
        return "non-finite marker corners"
    sides = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    if float(sides.min()) < min_side_px:
        return f"marker too small: side {sides.min():.1f} px < {min_side_px} px"
    margin = settings.border_margin_px
    if (
        corners[:, 0].min() < margin
        or corners[:, 1].min() < margin
        or corners[:, 0].max() > camera.width - 1 - margin
        or corners[:, 1].max() > camera.height - 1 - margin
    ):
        return "marker touches the image border"
    return ""


def _starts(
    used: list[tuple[MarkerSpec, np.ndarray]],
    points: np.ndarray,
    pixels: np.ndarray,
    camera: CameraModel,
) -> list[tuple[np.ndarray, float, float]]:
    """Start poses (pose (4,), roll, pitch): IPPE on the largest tag, SQPnP on all corners."""
    import cv2

    starts = []
    spec, corners = used[0]
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        marker_object_points(spec.size_m),
        corners,
        camera.matrix,
        camera.dist_coeffs,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if ok:
        for rvec, tvec in zip(rvecs, tvecs, strict=True):
            r_km, _ = cv2.Rodrigues(rvec)
            starts.append(vehicle_pose_from_marker(r_km, tvec.reshape(3), camera, spec))
    if len(used) > 1:
        ok, rvec, tvec = cv2.solvePnP(
            points, pixels, camera.matrix, camera.dist_coeffs, flags=cv2.SOLVEPNP_SQPNP
        )
        if ok:
            # X_K = R_KC X_C + t  ->  R_CK = R_KC^T, p_K = -R_CK t
            r_kc, _ = cv2.Rodrigues(rvec)
            r_ck = r_kc.T
            starts.append(vehicle_pose_from_camera(r_ck, -r_ck @ tvec.reshape(3), camera))
    return starts


def _view(index: int, spec: MarkerSpec, pose: np.ndarray, camera: CameraModel) -> MarkerView:
    r_kc, t = cage_to_camera(pose, camera)
    to_camera = -(r_kc.T @ t) - np.asarray(spec.centre_m)
    range_m = float(np.linalg.norm(to_camera))
    view_angle = math.acos(max(-1.0, min(1.0, -to_camera[0] / max(range_m, 1e-12))))
    return MarkerView(index, spec.size_m, range_m, view_angle)


def estimate_pose(
    detection: Detection,
    camera: CameraModel,
    marker: MarkerSpec | MarkerSet,
    settings: DetectionSettings,
) -> PoseMeasurement | str:
    """The vehicle's pose from one detection (all its tags), or why it was rejected."""
    markers = as_marker_set(marker)
    used: list[tuple[int, MarkerSpec, np.ndarray]] = []
    first_problem = ""
    for tag in detection.tags:
        if not 0 <= tag.index < len(markers):
            return f"detected marker index {tag.index} is not in the marker set"
        corners = np.asarray(tag.corners_px, dtype=np.float64).reshape(4, 2)
        # The largest usable tag anchors the pose; a smaller one only joins it.
        min_side = settings.min_side_px if not used else settings.min_extra_side_px
        problem = _tag_problem(corners, camera, settings, min_side)
        if problem:
            first_problem = first_problem or problem
            continue
        used.append((tag.index, markers.markers[tag.index], corners))
    if not used:
        return first_problem
    points = np.concatenate([marker_corners_cage(spec) for _, spec, _ in used])
    pixels = np.concatenate([corners for _, _, corners in used])
    starts = _starts([(spec, corners) for _, spec, corners in used], points, pixels, camera)
    if not starts:
        return "solvePnP found no pose"
    best: tuple[float, np.ndarray] | None = None
    for pose, roll, pitch in starts:
        if max(abs(roll), abs(pitch)) > settings.max_tilt_rad:
            continue
        if not np.all(np.isfinite(pose)):
            continue
        pose = _refine_four_dof(pose, pixels, camera, points)
        if pose is None:
            continue
        error = reprojection_rms(pose, pixels, camera, points)
        if math.isfinite(error) and (best is None or error < best[0]):
            best = (error, pose)
    if best is None:
        return "no PnP solution is level (max_tilt_deg) and refines to a finite pose"
    error, pose = best
    if error > settings.max_reprojection_error_px:
        return f"reprojection error {error:.2f} px > {settings.max_reprojection_error_px} px"
    views = tuple(_view(index, spec, pose, camera) for index, spec, _ in used)
    return PoseMeasurement(pose, views[0].range_m, views[0].view_angle_rad, error, views)
