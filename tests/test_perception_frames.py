"""Bad frames: rejected with a reason, never a crash, never a valid interval."""

from __future__ import annotations

import logging
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perception.config import load_effects, load_perception
from perception.frames import decode_frame, frame_to_gray
from perception.pipeline import Perception
from sim_stub.camera import render

SETTINGS = load_perception()
CAM = SETTINGS.camera


@lru_cache(maxsize=1)
def _rendered() -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    state = np.array([-1.2, 0.05, 0.0, 0.05, 0, 0, 0, 0])
    return tuple(render(state, CAM, SETTINGS.marker, rng, load_effects())[0] for _ in range(4))


def good_frames(n: int) -> list[np.ndarray]:
    return list(_rendered()[:n])


BAD_FRAMES = {
    "none": None,
    "list": [[1, 2], [3, 4]],
    "empty": np.zeros((0, 0, 3), np.uint8),
    "wrong size": np.full((240, 320, 3), 128, np.uint8),
    "wrong dtype": np.full((480, 640, 3), 128, np.uint16),
    "float nan": np.full((480, 640, 3), np.nan, np.float32),
    "two channels": np.full((480, 640, 2), 128, np.uint8),
    "blank": np.zeros((480, 640, 3), np.uint8),
    "4d": np.zeros((1, 480, 640, 3), np.uint8),
}


@pytest.mark.parametrize("name", sorted(BAD_FRAMES))
def test_bad_frame_is_rejected_with_a_reason(name: str, caplog) -> None:
    perception = Perception(SETTINGS)
    for k, frame in enumerate(good_frames(3)):
        assert perception.process(frame, 0.1 * k).estimate.valid
    with caplog.at_level(logging.WARNING, logger="perception.pipeline"):
        result = perception.process(BAD_FRAMES[name], 0.35)
    assert not result.frame_ok and result.note
    assert not result.estimate.valid and result.estimate.reason.startswith("bad frame")
    assert np.all(np.isfinite(result.estimate.lower)) and np.all(np.isfinite(result.estimate.upper))
    assert any("bad frame rejected" in record.message for record in caplog.records)
    # The filter survives: the next good frame is valid again.
    assert perception.process(good_frames(1)[0], 0.4).estimate.valid


@pytest.mark.parametrize("stamp", [float("nan"), float("inf"), "soon", 0.05])
def test_bad_time_stamp_is_rejected(stamp) -> None:
    perception = Perception(SETTINGS)
    frames = good_frames(2)
    perception.process(frames[0], 0.1)
    result = perception.process(frames[1], stamp)
    assert not result.frame_ok and not result.estimate.valid


def test_decode_rejects_corrupted_payloads() -> None:
    import cv2

    image = good_frames(1)[0]
    ok, jpeg = cv2.imencode(".jpg", image)
    assert ok
    cases = [
        (640, 480, "bgr8", image.tobytes()[:-10], "bytes"),
        (640, 480, "jpeg", b"\xff\xd8garbage" * 10, "JPEG"),
        (640, 480, "jpeg", b"", "JPEG"),
        (320, 240, "bgr8", image.tobytes(), "header"),
        (640, 480, "yuv422", image.tobytes(), "encoding"),
    ]
    for width, height, encoding, data, word in cases:
        gray, reason = decode_frame(width, height, encoding, data, CAM)
        assert gray is None and word in reason, reason
    for encoding, data in (("bgr8", image.tobytes()), ("jpeg", jpeg.tobytes())):
        gray, reason = decode_frame(640, 480, encoding, data, CAM)
        assert gray is not None and gray.shape == (480, 640) and reason == ""


def test_no_estimate_before_the_first_detection() -> None:
    perception = Perception(SETTINGS)
    rng = np.random.default_rng(0)
    # Facing away from the cage: no marker in view.
    state = np.array([-1.5, 0.0, 0.0, 3.0, 0, 0, 0, 0])
    image, truth = render(state, CAM, SETTINGS.marker, rng, load_effects())
    result = perception.process(image, 0.0)
    assert not truth.marker_visible and not result.detected
    assert not result.estimate.valid


@settings(max_examples=40, deadline=None)
@given(
    height=st.sampled_from([0, 1, 479, 480]),
    width=st.sampled_from([0, 3, 640, 641]),
    channels=st.sampled_from([None, 1, 2, 3, 4, 5]),
    dtype=st.sampled_from([np.uint8, np.int8, np.uint16, np.float32, np.float64, np.bool_]),
    fill=st.sampled_from([0.0, 7.0, 255.0, float("nan"), float("inf")]),
)
def test_any_array_is_validated_without_raising(height, width, channels, dtype, fill) -> None:
    shape = (height, width) if channels is None else (height, width, channels)
    with np.errstate(invalid="ignore"):
        image = np.full(shape, fill).astype(dtype)
    image.flat[:10] = 0 if image.size else image.flat[:0]
    gray, reason = frame_to_gray(image, CAM)
    good = dtype is np.uint8 and (height, width) == (480, 640) and channels in (None, 1, 3, 4)
    if gray is None:
        assert reason
    else:
        assert good and gray.shape == (480, 640) and gray.dtype == np.uint8 and reason == ""


def test_a_failure_inside_processing_drops_the_frame_not_the_node(monkeypatch) -> None:
    perception = Perception(SETTINGS)
    frames = good_frames(3)
    assert perception.process(frames[0], 0.0).estimate.valid

    def broken(_gray):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(perception.detector, "detect", broken)
    result = perception.process(frames[1], 0.1)
    assert not result.frame_ok and not result.estimate.valid
    assert "LinAlgError" in result.note
    monkeypatch.undo()
    assert perception.process(frames[2], 0.2).estimate.valid
