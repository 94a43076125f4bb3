"""Camera sources behind one interface: the synthetic camera and OpenCV VideoCapture.

`CameraSource` (Protocol): `read() -> (image BGR uint8 (H, W, 3) | None, reason)` and `close()`.
- `SyntheticCamera`: renders the marker from a vehicle state (sim_stub.camera.render); the
  camera node feeds it the simulator's truth from the bus (`set_state`).
- `OpenCVCamera`: cv2.VideoCapture on a device index, a file or URL, or "bluerov2-udp": the
  BlueROV2's H.264 RTP stream on UDP port 5600, through a GStreamer pipeline. That needs an
  OpenCV built with GStreamer; the pip wheel (opencv-python-headless) is not, and then opening
  fails with a CameraSourceError that says so (and what to install instead).
The intrinsics in configs/camera.toml must be those of the stream's resolution: frames of
another size are rejected by perception, never rescaled silently.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from perception.config import CameraModel, MarkerSpec, SyntheticEffects

__all__ = [
    "CameraSource",
    "CameraSourceError",
    "OpenCVCamera",
    "SyntheticCamera",
    "bluerov2_udp_pipeline",
    "gstreamer_available",
    "open_source",
]


class CameraSourceError(RuntimeError):
    """A camera source cannot be opened; the message says which and why."""


class CameraSource(Protocol):
    """A source of frames. read() never raises for a bad frame: it returns (None, reason)."""

    def read(self) -> tuple[np.ndarray | None, str]: ...

    def close(self) -> None: ...


def gstreamer_available() -> bool:
    """Whether this OpenCV build has the GStreamer video I/O backend."""
    import cv2

    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return "YES" in line.split(":", 1)[1]
    return False


def bluerov2_udp_pipeline(port: int = 5600) -> str:
    """GStreamer pipeline for the BlueROV2 companion's H.264 RTP/UDP stream -> BGR appsink."""
    return (
        f"udpsrc port={port} ! application/x-rtp,media=video,encoding-name=H264,payload=96 "
        "! rtph264depay ! h264parse ! avdec_h264 ! videoconvert ! video/x-raw,format=BGR "
        "! appsink drop=true max-buffers=1 sync=false"
    )


class SyntheticCamera:
    """Renders the cage's marker from the latest vehicle state (deterministic per seed)."""

    def __init__(
        self, camera: CameraModel, marker: MarkerSpec, effects: SyntheticEffects, seed: int = 0
    ) -> None:
        self.camera, self.marker, self.effects = camera, marker, effects
        self._rng = np.random.default_rng(seed)
        self._state: np.ndarray | None = None

    def set_state(self, state: np.ndarray) -> None:
        """The true docking state (8,) to render the next frame from."""
        state = np.asarray(state, dtype=np.float64).reshape(8)
        if not np.all(np.isfinite(state)):
            raise ValueError("synthetic camera: the vehicle state has non-finite values")
        self._state = state

    def read(self) -> tuple[np.ndarray | None, str]:
        from sim_stub.camera import render

        if self._state is None:
            return None, "no vehicle state received yet"
        image, _ = render(self._state, self.camera, self.marker, self._rng, self.effects)
        return image, ""

    def close(self) -> None:
        self._state = None


class OpenCVCamera:
    """cv2.VideoCapture source: device index ("0"), file / URL, or "bluerov2-udp"."""

    def __init__(self, device: str, udp_port: int = 5600) -> None:
        import cv2

        if device == "bluerov2-udp":
            if not gstreamer_available():
                raise CameraSourceError(
                    "camera source 'bluerov2-udp' (H.264 RTP on UDP port "
                    f"{udp_port}) needs OpenCV built with GStreamer; this OpenCV "
                    f"{cv2.__version__} has no GStreamer backend (the pip wheel never has). "
                    "Build OpenCV with -DWITH_GSTREAMER=ON or use the system python3-opencv, "
                    "or set [source] device to a device index, file or URL in configs/camera.toml"
                )
            self._capture = cv2.VideoCapture(bluerov2_udp_pipeline(udp_port), cv2.CAP_GSTREAMER)
        elif device.isdigit():
            self._capture = cv2.VideoCapture(int(device))
        else:
            self._capture = cv2.VideoCapture(device)
        if not self._capture.isOpened():
            raise CameraSourceError(f"camera source {device!r} could not be opened by OpenCV")
        self.device = device

    def read(self) -> tuple[np.ndarray | None, str]:
        ok, image = self._capture.read()
        if not ok or image is None:
            return None, f"camera {self.device!r} returned no frame"
        return image, ""

    def close(self) -> None:
        self._capture.release()


def open_source(
    kind: str,
    camera: CameraModel,
    marker: MarkerSpec,
    effects: SyntheticEffects,
    device: str = "0",
    udp_port: int = 5600,
) -> SyntheticCamera | OpenCVCamera:
    """The source configured in configs/camera.toml [source]."""
    if kind == "synthetic":
        return SyntheticCamera(camera, marker, effects, effects.seed)
    if kind == "opencv":
        return OpenCVCamera(device, udp_port)
    raise CameraSourceError(f"camera source kind {kind!r}: expected 'synthetic' or 'opencv'")
