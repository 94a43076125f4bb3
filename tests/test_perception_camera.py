"""Camera sources: synthetic, OpenCV VideoCapture (file), and the BlueROV2 UDP stream."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.camera import (
    CameraSourceError,
    OpenCVCamera,
    SyntheticCamera,
    bluerov2_udp_pipeline,
    gstreamer_available,
    open_source,
)
from drivers.camera_node import encode_image
from perception.config import ConfigError, load_camera, load_effects, load_marker, load_source
from perception.frames import decode_frame

CAMERA, MARKER, EFFECTS = load_camera(), load_marker(), load_effects()


def test_synthetic_camera_needs_a_state_and_rejects_non_finite_ones() -> None:
    source = SyntheticCamera(CAMERA, MARKER, EFFECTS, seed=1)
    image, reason = source.read()
    assert image is None and "no vehicle state" in reason
    with pytest.raises(ValueError, match="non-finite"):
        source.set_state(np.array([np.nan, 0, 0, 0, 0, 0, 0, 0]))
    source.set_state(np.array([-1.0, 0, 0, 0, 0, 0, 0, 0]))
    image, reason = source.read()
    assert reason == "" and image.shape == (CAMERA.height, CAMERA.width, 3)


def test_udp_stream_without_gstreamer_fails_clearly() -> None:
    assert "udpsrc port=5600" in bluerov2_udp_pipeline(5600)
    if gstreamer_available():
        pytest.skip("this OpenCV has GStreamer; the error path cannot be exercised")
    with pytest.raises(CameraSourceError, match="GStreamer"):
        OpenCVCamera("bluerov2-udp", 5600)


def test_opencv_source_reads_a_video_file(tmp_path: Path) -> None:
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480))
    source = SyntheticCamera(CAMERA, MARKER, EFFECTS, seed=2)
    source.set_state(np.array([-1.2, 0.0, 0.0, 0.0, 0, 0, 0, 0]))
    for _ in range(3):
        writer.write(source.read()[0])
    writer.release()
    camera = OpenCVCamera(str(path))
    frames = [camera.read() for _ in range(4)]
    camera.close()
    assert all(image is not None and image.shape == (480, 640, 3) for image, _ in frames[:3])
    assert frames[3][0] is None and "no frame" in frames[3][1]
    with pytest.raises(CameraSourceError, match="could not be opened"):
        OpenCVCamera(str(tmp_path / "missing.avi"))


@pytest.mark.parametrize("encoding", ["jpeg", "bgr8", "mono8"])
def test_frame_encodings_round_trip_through_decode(encoding: str) -> None:
    source = SyntheticCamera(CAMERA, MARKER, EFFECTS, seed=3)
    source.set_state(np.array([-1.0, 0.0, 0.0, 0.0, 0, 0, 0, 0]))
    image = source.read()[0]
    data = encode_image(image, encoding, 92)
    gray, reason = decode_frame(640, 480, encoding, data, CAMERA)
    assert reason == "" and gray.shape == (480, 640)
    import cv2

    reference = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(int)
    assert np.abs(gray.astype(int) - reference).mean() < 3.0


def test_source_config_and_kind_errors(tmp_path: Path) -> None:
    assert load_source().kind in ("synthetic", "opencv")
    with pytest.raises(CameraSourceError, match="kind"):
        open_source("webcam", CAMERA, MARKER, EFFECTS)
    bad = tmp_path / "camera.toml"
    text = (Path(__file__).resolve().parent.parent / "configs" / "camera.toml").read_text()
    bad.write_text(text.replace("fx_px = 420.0", "fx_px = -3.0"))
    with pytest.raises(ConfigError, match=r"intrinsics\.fx_px"):
        load_camera(bad)
    bad.write_text(text.replace('kind = "synthetic"', 'kind = "usb"'))
    with pytest.raises(ConfigError, match=r"source\.kind"):
        load_source(bad)


def test_perception_config_errors_name_file_and_key(tmp_path: Path) -> None:
    from perception.config import load_perception

    text = (Path(__file__).resolve().parent.parent / "configs" / "perception.toml").read_text()
    cases = {
        "coverage = 0.999": ("coverage = 1.5", "interval.coverage"),
        "max_accel_m_s2 = [3.8, 3.8, 4.0]": ("max_accel_m_s2 = [3.8, 3.8]", "max_accel_m_s2"),
        "[noise.apriltag]": ("[noise.other]", "noise.apriltag"),
    }
    for old, (new, key) in cases.items():
        path = tmp_path / "perception.toml"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ConfigError) as caught:
            load_perception(path)
        assert str(path) in str(caught.value) and key in str(caught.value), caught.value
