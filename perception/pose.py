"""Vehicle pose in the cage frame from the marker's corners.

cv2.solvePnPGeneric with SOLVEPNP_IPPE_SQUARE gives the (up to two) planar-square solutions;
each is mapped to the vehicle through the camera's mounting transform and then refined in the
vehicle's own four degrees of freedom (x, y, z, psi; roll and pitch are held at zero, contract
section 1) by Gauss-Newton on the reprojection error. The solution with the smaller error wins;
it is rejected when the RMS reprojection error is above the limit, the marker is too small or
touches the image border. The rejection reason is returned, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.config import CameraModel, DetectionSettings, MarkerSpec
from perception.detection import Detection
from perception.geometry import (
    cage_to_camera,
    marker_corners_cage,
    marker_object_points,
    vehicle_pose_from_marker,
)

__all__ = ["PoseMeasurement", "estimate_pose", "reprojection_rms"]

GAUSS_NEWTON_ITERATIONS = 6
FINITE_STEP = 1e-6
# A refinement step longer than this (m or rad) means the start was wrong, not close.
MAX_STEP = 1.0


@dataclass(frozen=True)
class PoseMeasurement:
    """pose (4,): x, y, z [m], psi [rad] of the vehicle in C; range_m: camera to marker
    centre; view_angle_rad: off the marker's normal; reprojection_px: RMS corner error."""

    pose: np.ndarray
    range_m: float
    view_angle_rad: float
    reprojection_px: float


def _project(pose: np.ndarray, camera: CameraModel, marker_points: np.ndarray) -> np.ndarray:
    import cv2

    r_kc, t = cage_to_camera(pose, camera)
    rvec, _ = cv2.Rodrigues(r_kc)
    pixels, _ = cv2.projectPoints(marker_points, rvec, t, camera.matrix, camera.dist_coeffs)
    return pixels.reshape(-1)


def reprojection_rms(
    pose: np.ndarray, corners: np.ndarray, camera: CameraModel, marker: MarkerSpec
) -> float:
    """RMS distance [px] between the corners (4, 2) and those projected from pose (4,)."""
    residual = _project(pose, camera, marker_corners_cage(marker)) - corners.reshape(-1)
    return float(np.sqrt(np.mean(residual.reshape(4, 2) ** 2, axis=0).sum()))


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


def estimate_pose(
    detection: Detection,
    camera: CameraModel,
    marker: MarkerSpec,
    settings: DetectionSettings,
) -> PoseMeasurement | str:
    """The vehicle's pose from one detection, or a string saying why it was rejected."""
    import cv2

    corners = np.asarray(detection.corners_px, dtype=np.float64).reshape(4, 2)
    if not np.all(np.isfinite(corners)):
        return "non-finite marker corners"
    sides = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    if float(sides.min()) < settings.min_side_px:
        return f"marker too small: side {sides.min():.1f} px < {settings.min_side_px} px"
    margin = settings.border_margin_px
    if (
        corners[:, 0].min() < margin
        or corners[:, 1].min() < margin
        or corners[:, 0].max() > camera.width - 1 - margin
        or corners[:, 1].max() > camera.height - 1 - margin
    ):
        return "marker touches the image border"
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        marker_object_points(marker.size_m),
        corners,
        camera.matrix,
        camera.dist_coeffs,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok or len(rvecs) == 0:
        return "solvePnP found no pose"
    points = marker_corners_cage(marker)
    best: tuple[float, np.ndarray] | None = None
    for rvec, tvec in zip(rvecs, tvecs, strict=True):
        r_km, _ = cv2.Rodrigues(rvec)
        pose, roll, pitch = vehicle_pose_from_marker(r_km, tvec.reshape(3), camera, marker)
        if max(abs(roll), abs(pitch)) > settings.max_tilt_rad:
            continue
        if not np.all(np.isfinite(pose)):
            continue
        pose = _refine_four_dof(pose, corners, camera, points)
        if pose is None:
            continue
        error = reprojection_rms(pose, corners, camera, marker)
        if math.isfinite(error) and (best is None or error < best[0]):
            best = (error, pose)
    if best is None:
        return "no PnP solution is level (max_tilt_deg) and refines to a finite pose"
    error, pose = best
    if error > settings.max_reprojection_error_px:
        return f"reprojection error {error:.2f} px > {settings.max_reprojection_error_px} px"
    r_kc, t = cage_to_camera(pose, camera)
    camera_centre = -(r_kc.T @ t)
    to_camera = camera_centre - np.asarray(marker.centre_m)
    range_m = float(np.linalg.norm(to_camera))
    view_angle = math.acos(max(-1.0, min(1.0, -to_camera[0] / max(range_m, 1e-12))))
    return PoseMeasurement(pose, range_m, view_angle, error)
