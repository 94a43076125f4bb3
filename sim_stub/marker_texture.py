"""Marker textures for the synthetic camera: the cage's AprilTag or QR code on a white plate.

The plate is PLATE_SCALE times the marker's edge (the white quiet zone both detectors need);
`size_m` in configs/cage.toml is the edge of the AprilTag's black square / the QR code proper
(finder-pattern corners, without its quiet zone), which is what the detectors return corners of.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from perception.markers import PLATE_SCALE, MarkerSpec

__all__ = ["PLATE_SCALE", "marker_pattern", "plate_texture"]

QR_QUIET_ZONE_MODULES = 2  # cv2.QRCodeEncoder's border around the code


@lru_cache(maxsize=8)
def marker_pattern(kind: str, tag_id: int, qr_payload: str) -> np.ndarray:
    """The marker's cells as a uint8 image, one pixel per bit/module, 0 black / 255 white."""
    import cv2

    if kind == "apriltag":
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        # 6x6 data bits + a one-bit black border = 8 cells across.
        return cv2.aruco.generateImageMarker(dictionary, tag_id, 8, borderBits=1)
    if kind == "qr":
        code = cv2.QRCodeEncoder.create().encode(qr_payload)
        q = QR_QUIET_ZONE_MODULES
        return np.ascontiguousarray(code[q:-q, q:-q])
    raise ValueError(f"marker kind {kind!r}: expected 'apriltag' or 'qr'")


@lru_cache(maxsize=64)
def _plate(kind: str, tag_id: int, qr_payload: str, side_px: int) -> np.ndarray:
    import cv2

    pattern = marker_pattern(kind, tag_id, qr_payload)
    inner = _inner_side(side_px)
    # Nearest neighbour keeps the cells crisp; the area filter below does the anti-aliasing.
    cells = cv2.resize(pattern, (inner * 4, inner * 4), interpolation=cv2.INTER_NEAREST)
    cells = cv2.resize(cells, (inner, inner), interpolation=cv2.INTER_AREA)
    plate = np.full((side_px, side_px), 255, dtype=np.uint8)
    start = (side_px - inner) // 2
    plate[start : start + inner, start : start + inner] = cells
    albedo = plate.astype(np.float32) / 255.0
    # Two channels: albedo and coverage (alpha = 1 on the plate), warped together.
    out = np.ascontiguousarray(np.dstack([albedo, np.ones_like(albedo)]))
    out.setflags(write=False)
    return out


def plate_texture(marker: MarkerSpec, side_px: int) -> tuple[np.ndarray, float]:
    """Plate image (side, side, 2) float32: albedo in [0, 1] and coverage 1; and the true
    scale plate edge / marker edge.

    side_px is rounded up to a power of two (cached textures, mip-map style) in [32, 2048].
    """
    side = 32
    while side < side_px and side < 2048:
        side *= 2
    texture = _plate(marker.kind, marker.tag_id, marker.qr_payload, side)
    return texture, side / _inner_side(side)


def _inner_side(side_px: int) -> int:
    # An even margin on both sides keeps the marker exactly centred on the plate.
    margin = int(round((side_px - side_px / PLATE_SCALE) / 2.0))
    return side_px - 2 * margin
