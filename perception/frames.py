"""Frame validation: bad frames get a reason, never an exception and never an estimate.

`frame_to_gray(image, camera)` checks an in-memory image; `decode_frame(width, height,
encoding, data, camera)` checks a Frame message's payload first (encodings "mono8", "bgr8",
"rgb8", "jpeg"). Both return (gray uint8 (H, W), "") or (None, reason).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from perception.config import CameraModel

__all__ = ["ENCODINGS", "decode_frame", "frame_to_gray"]

ENCODINGS = {"mono8": 1, "bgr8": 3, "rgb8": 3, "jpeg": 0}
# A frame with (almost) no contrast is a dead sensor or a corrupted buffer, not a scene.
MIN_CONTRAST = 2


def frame_to_gray(image: Any, camera: CameraModel) -> tuple[np.ndarray | None, str]:
    """Grayscale view of a BGR (H, W, 3), BGRA (H, W, 4) or mono (H, W) uint8 image."""
    import cv2

    if not isinstance(image, np.ndarray):
        return None, f"frame is a {type(image).__name__}, not a numpy array"
    if image.size == 0:
        return None, f"empty frame, shape {image.shape}"
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(image)):
            return None, f"frame of dtype {image.dtype} holds non-finite values"
        return None, f"frame dtype {image.dtype}, expected uint8"
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        return None, f"frame shape {image.shape}, expected (H, W), (H, W, 3) or (H, W, 4)"
    if image.shape[:2] != (camera.height, camera.width):
        return None, (
            f"frame size {image.shape[1]}x{image.shape[0]}, "
            f"expected {camera.width}x{camera.height} (configs/camera.toml)"
        )
    if image.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        gray = cv2.cvtColor(np.ascontiguousarray(image), code)
    else:
        gray = np.ascontiguousarray(image)
    low, high = cv2.minMaxLoc(gray)[:2]
    if high - low < MIN_CONTRAST:
        return None, f"blank frame (all pixels within {int(low)}..{int(high)})"
    return gray, ""


def decode_frame(
    width: int, height: int, encoding: str, data: bytes, camera: CameraModel
) -> tuple[np.ndarray | None, str]:
    """Grayscale image from a Frame message's fields, or (None, reason)."""
    import cv2

    if encoding not in ENCODINGS:
        return None, f"frame encoding {encoding!r}, expected one of {sorted(ENCODINGS)}"
    if not isinstance(data, bytes | bytearray | memoryview):
        return None, f"frame data is a {type(data).__name__}, not bytes"
    if (width, height) != (camera.width, camera.height):
        return None, f"frame header {width}x{height}, expected {camera.width}x{camera.height}"
    buffer = np.frombuffer(data, dtype=np.uint8)
    if encoding == "jpeg":
        image = cv2.imdecode(buffer, cv2.IMREAD_GRAYSCALE) if buffer.size else None
        if image is None:
            return None, f"corrupted JPEG frame ({buffer.size} bytes)"
        return frame_to_gray(image, camera)
    channels = ENCODINGS[encoding]
    expected = width * height * channels
    if buffer.size != expected:
        return None, f"frame data {buffer.size} bytes, expected {expected} for {encoding}"
    image = (
        buffer.reshape(height, width, channels) if channels > 1 else buffer.reshape(height, width)
    )
    if encoding == "rgb8":
        image = image[..., ::-1]
    return frame_to_gray(image, camera)
