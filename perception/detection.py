"""Marker detection: the cage's AprilTag 36h11 (cv2.aruco) or QR code (cv2.QRCodeDetector).

`MarkerDetector(marker).detect(gray)` returns the marker's four image corners (TL, TR, BR,
BL as seen by the camera, distorted pixels) or None. Only the configured id / payload counts:
any other tag or code in view is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.config import MarkerSpec

__all__ = ["Detection", "MarkerDetector"]


@dataclass(frozen=True)
class Detection:
    """corners_px (4, 2) float64: TL, TR, BR, BL in distorted pixel coordinates."""

    corners_px: np.ndarray
    kind: str


class MarkerDetector:
    """Finds the configured marker in a grayscale uint8 image (H, W)."""

    def __init__(self, marker: MarkerSpec) -> None:
        import cv2

        self.marker = marker
        if marker.kind == "apriltag":
            params = cv2.aruco.DetectorParameters()
            # Sub-pixel corners: the pose error at range is set by corner accuracy.
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            params.cornerRefinementWinSize = 3
            params.cornerRefinementMaxIterations = 40
            params.cornerRefinementMinAccuracy = 0.01
            # Small markers (far away) must still count: 4 * 12 px perimeter on 640 px.
            params.minMarkerPerimeterRate = 0.05
            dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
            self._aruco = cv2.aruco.ArucoDetector(dictionary, params)
            self._qr = None
        elif marker.kind == "qr":
            self._aruco = None
            self._qr = cv2.QRCodeDetector()
        else:
            raise ValueError(f"marker kind {marker.kind!r}: expected 'apriltag' or 'qr'")

    def detect(self, gray: np.ndarray) -> Detection | None:
        """The marker's corners in `gray` (H, W) uint8, or None when it is not found."""
        if self._aruco is not None:
            corners, ids, _ = self._aruco.detectMarkers(gray)
            if ids is None:
                return None
            best = None
            for quad, marker_id in zip(corners, ids.ravel(), strict=True):
                if int(marker_id) != self.marker.tag_id:
                    continue
                quad = np.asarray(quad, dtype=np.float64).reshape(4, 2)
                if best is None or _perimeter(quad) > _perimeter(best):
                    best = quad
            return None if best is None else Detection(best, "apriltag")
        payload, points, _ = self._qr.detectAndDecode(gray)
        if points is None or payload != self.marker.qr_payload:
            return None
        return Detection(np.asarray(points, dtype=np.float64).reshape(4, 2), "qr")


def _perimeter(quad: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1)))
