"""Rigid transforms between the cage frame C, the body frame B, the camera and the marker.

Frames (all right-handed):
- C, cage: origin at the opening's centre, x into the cage, y starboard, z down.
- B, body: FRD (x forward, y starboard, z down); pose in C is (x, y, z, psi), roll = pitch = 0.
- K, camera: OpenCV (x right, y down, z along the optical axis); the optical axis is body x,
  the optical centre sits at `mount_offset_m` in B.
- M, marker: OpenCV's square-marker frame (x right, y up, z out of the marker towards the
  viewer); the marker faces -x of C, so x_M = y_C, y_M = -z_C, z_M = -x_C.
Corner order everywhere: top-left, top-right, bottom-right, bottom-left as seen by the camera
(cv2.aruco's order, and SOLVEPNP_IPPE_SQUARE's object points).
"""

from __future__ import annotations

import math

import numpy as np

from perception.config import CameraModel, MarkerSpec

__all__ = [
    "R_BODY_FROM_CAMERA",
    "R_CAGE_FROM_MARKER",
    "camera_pose_in_cage",
    "cage_to_camera",
    "marker_corners_cage",
    "marker_object_points",
    "vehicle_pose_from_camera",
    "vehicle_pose_from_marker",
    "yaw_matrix",
]

# Columns: the camera's x, y, z axes in body coordinates (x_K = y_B, y_K = z_B, z_K = x_B).
R_BODY_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
# Columns: the marker's x, y, z axes in cage coordinates.
R_CAGE_FROM_MARKER = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def yaw_matrix(psi: float) -> np.ndarray:
    """Rotation about z (down) by psi [rad]: body-to-cage for a level vehicle, shape (3, 3)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def marker_object_points(size_m: float, scale: float = 1.0) -> np.ndarray:
    """Corners of a square of edge scale*size_m in the marker frame M, shape (4, 3)."""
    h = 0.5 * size_m * scale
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def marker_corners_cage(marker: MarkerSpec, scale: float = 1.0) -> np.ndarray:
    """Corners of the marker (or of a square `scale` times its size) in C, shape (4, 3)."""
    # X_C = R_CM X_M + c
    return marker_object_points(marker.size_m, scale) @ R_CAGE_FROM_MARKER.T + np.asarray(
        marker.centre_m
    )


def camera_pose_in_cage(pose: np.ndarray, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Camera orientation R_CK (3, 3) and optical centre p_K (3,) in C from (x, y, z, psi)."""
    x, y, z, psi = (float(v) for v in pose[:4])
    r_cb = yaw_matrix(psi)
    # p_K = p_B + R_CB o
    centre = np.array([x, y, z]) + r_cb @ np.asarray(camera.mount_offset_m)
    return r_cb @ R_BODY_FROM_CAMERA, centre


def cage_to_camera(pose: np.ndarray, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R_KC (3, 3) and translation t (3,) with X_K = R_KC X_C + t."""
    r_ck, centre = camera_pose_in_cage(pose, camera)
    r_kc = r_ck.T
    return r_kc, -r_kc @ centre


def vehicle_pose_from_camera(
    r_ck: np.ndarray, p_k: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, float, float]:
    """The vehicle's (x, y, z, psi) in C, and its roll and pitch [rad], from the camera's
    orientation R_CK (3, 3) and optical centre p_K (3,) in C.

    Roll and pitch come back so the caller can reject poses that contradict the
    level-vehicle assumption.
    """
    r_cb = r_ck @ R_BODY_FROM_CAMERA.T
    psi = math.atan2(r_cb[1, 0], r_cb[0, 0])
    # ZYX Euler angles of R_CB: pitch = -asin(R[2, 0]), roll = atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, r_cb[2, 0])))
    roll = math.atan2(r_cb[2, 1], r_cb[2, 2])
    # The body centre from the level-vehicle mount: p_B = p_K - R_z(psi) o
    p_b = np.asarray(p_k) - yaw_matrix(psi) @ np.asarray(camera.mount_offset_m)
    return np.array([p_b[0], p_b[1], p_b[2], psi]), roll, pitch


def vehicle_pose_from_marker(
    r_km: np.ndarray, t_km: np.ndarray, camera: CameraModel, marker: MarkerSpec
) -> tuple[np.ndarray, float, float]:
    """The vehicle's (x, y, z, psi) in C, and its roll and pitch [rad], from the marker pose.

    r_km (3, 3), t_km (3,): X_K = r_km X_M + t_km (solvePnP's result on the marker's own
    square, marker_object_points).
    """
    # R_CK = R_CM R_KM^T ;  p_K = c - R_CK t_KM
    r_ck = R_CAGE_FROM_MARKER @ r_km.T
    p_k = np.asarray(marker.centre_m) - r_ck @ t_km
    return vehicle_pose_from_camera(r_ck, p_k, camera)
