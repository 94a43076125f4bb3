"""Marker detection: the cage's AprilTags 36h11 (cv2.aruco) or its QR code (cv2.QRCodeDetector).

`MarkerDetector(markers).detect(gray)` returns every configured marker found (its index in
the MarkerSet and its four image corners TL, TR, BR, BL as seen by the camera, distorted
pixels) or None when none is. Only the configured ids / payload count: any other tag or code
in view is ignored.

Nested tags (an extra tag on a white cell block of a bigger one, perception.markers):
cv2.aruco keeps the inner square of two nested candidates and rejects the outer one. So when
a found tag is nested in a configured tag that was not found, its plate is painted over with
the surrounding white and the image is searched once more, which then finds the outer tag
(and so on, one pass per nesting level).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.markers import PLATE_SCALE, MarkerSet, MarkerSpec, as_marker_set, nested_in

__all__ = ["Detection", "MarkerDetector", "TagDetection"]

# Paint a little less than the plate (PLATE_SCALE x the edge) over a found nested tag, so the
# outer tag's black cells around it are left alone under a slightly wrong perspective.
PAINT_SCALE = PLATE_SCALE - 0.1


@dataclass(frozen=True)
class TagDetection:
    """One marker found: index into the MarkerSet; corners_px (4, 2) float64 TL, TR, BR, BL
    in distorted pixel coordinates."""

    index: int
    corners_px: np.ndarray


@dataclass(frozen=True)
class Detection:
    """The configured markers found in one image (at least one), largest first in the image.

    corners_px (4, 2): the first (largest) one's corners, for code that uses one marker.
    """

    tags: tuple[TagDetection, ...]
    kind: str

    @property
    def corners_px(self) -> np.ndarray:
        return self.tags[0].corners_px

    @classmethod
    def single(cls, corners_px: np.ndarray, kind: str, index: int = 0) -> Detection:
        """A detection of one marker (index `index` of the set) at corners_px (4, 2)."""
        return cls((TagDetection(index, np.asarray(corners_px, dtype=np.float64)),), kind)


class MarkerDetector:
    """Finds the configured markers in a grayscale uint8 image (H, W)."""

    def __init__(self, marker: MarkerSpec | MarkerSet) -> None:
        import cv2

        self.markers = as_marker_set(marker)
        self.marker = self.markers.main
        if self.marker.kind == "apriltag":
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
            self._index_of = {spec.tag_id: i for i, spec in enumerate(self.markers)}
            self._nested_in = nested_in(self.markers)
        elif self.marker.kind == "qr":
            self._aruco = None
            self._qr = cv2.QRCodeDetector()
        else:
            raise ValueError(f"marker kind {self.marker.kind!r}: expected 'apriltag' or 'qr'")

    def _find_tags(self, gray: np.ndarray, found: dict[int, np.ndarray]) -> None:
        """Add the configured tags found in `gray` to `found` (index -> corners (4, 2)); of
        two quads with the same id the larger one wins."""
        corners, ids, _ = self._aruco.detectMarkers(gray)
        if ids is None:
            return
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            index = self._index_of.get(int(marker_id))
            if index is None:
                continue
            quad = np.asarray(quad, dtype=np.float64).reshape(4, 2)
            if index not in found or _perimeter(quad) > _perimeter(found[index]):
                found[index] = quad

    def detect(self, gray: np.ndarray) -> Detection | None:
        """The configured markers in `gray` (H, W) uint8, or None when none is found."""
        if self._aruco is None:
            payload, points, _ = self._qr.detectAndDecode(gray)
            if points is None or payload != self.marker.qr_payload:
                return None
            return Detection.single(np.asarray(points, dtype=np.float64).reshape(4, 2), "qr")
        found: dict[int, np.ndarray] = {}
        self._find_tags(gray, found)
        # Tags nested in tags nested in ...: one more pass per level at most.
        for _ in range(len(self.markers) - 1):
            hiding = [i for i in found if self._nested_in.get(i) is not None]
            if all(self._nested_in[i] in found for i in hiding):
                break
            gray = _paint_over(gray, [found[i] for i in hiding])
            before = len(found)
            self._find_tags(gray, found)
            if len(found) == before:
                break
        if not found:
            return None
        tags = sorted(
            (TagDetection(i, quad) for i, quad in found.items()),
            key=lambda tag: -_perimeter(tag.corners_px),
        )
        return Detection(tuple(tags), "apriltag")


def _paint_over(gray: np.ndarray, quads: list[np.ndarray]) -> np.ndarray:
    """A copy of `gray` with each quad's plate (PAINT_SCALE x the quad about its centre)
    filled with the brightest tenth of its own pixels (the plate's white)."""
    import cv2

    painted = gray.copy()
    for quad in quads:
        centre = quad.mean(axis=0)
        plate = np.round(centre + (quad - centre) * PAINT_SCALE).astype(np.int32)
        mask = np.zeros_like(gray)
        cv2.fillConvexPoly(mask, plate, 255)
        pixels = gray[mask > 0]
        white = int(np.percentile(pixels, 90)) if pixels.size else 255
        cv2.fillConvexPoly(painted, plate, white)
    return painted


def _perimeter(quad: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(quad - np.roll(quad, 1, axis=0), axis=1)))
