"""The camera node: frames from the configured source onto rov/<vehicle>/camera/frame.

`rovshield node camera --config configs/camera.toml`. With [source] kind = "synthetic" it
renders the marker from the simulator's truth (rov/<vehicle>/sim/truth, latest sample) at
[stream] fps; with kind = "opencv" it reads the device. A source that yields no frame is
reported in Health ("warn" with the reason), never a crash; a source that cannot be opened
at all is a configuration error (exit 2 through `rovshield node`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from perception.config import CONFIG_DIR, load_camera, load_effects, load_marker, load_source

__all__ = ["encode_image", "main"]


def encode_image(image: np.ndarray, encoding: str, jpeg_quality: int) -> bytes:
    """Frame.data for a BGR uint8 image (H, W, 3) in `encoding` ("jpeg", "bgr8", "mono8")."""
    import cv2

    if encoding == "jpeg":
        ok, buffer = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return buffer.tobytes()
    if encoding == "mono8":
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).tobytes()
    return np.ascontiguousarray(image).tobytes()


def main(config) -> int:
    """Run the camera node until SIGTERM/SIGINT (config: bus.node.NodeConfig)."""
    from bus import keys
    from bus.config import ConfigError as BusConfigError
    from bus.messages import Frame, SimTruth
    from bus.node import run_node
    from drivers.camera import CameraSourceError, SyntheticCamera, open_source
    from perception.config import ConfigError

    path = Path(config.config_path) if config.config_path else CONFIG_DIR / "camera.toml"
    # `rovshield node` reports bus.config.ConfigError as bad input (exit 2).
    try:
        camera, effects = load_camera(path), load_effects(path)
        source_settings, marker = load_source(path), load_marker()
        source = open_source(
            source_settings.kind,
            camera,
            marker,
            effects,
            source_settings.device,
            source_settings.udp_port,
        )
    except ConfigError as error:
        raise BusConfigError(str(error)) from error
    except CameraSourceError as error:
        raise BusConfigError(f"{path}: [source]: {error}") from error
    period = 1.0 / camera.fps
    with run_node(config) as node:
        frames = node.publisher(keys.CAMERA_FRAME, Frame)
        truth = (
            node.subscriber(keys.SIM_TRUTH, SimTruth)
            if isinstance(source, SyntheticCamera)
            else None
        )
        sent = 0
        next_time = time.monotonic()
        while node.sleep(max(0.0, next_time - time.monotonic())):
            next_time += period
            node.tick()
            if truth is not None:
                got = truth.latest()
                if got is None:
                    node.set_status("warn", "waiting for sim/truth")
                    continue
                source.set_state(np.asarray(got.message.state))
            image, reason = source.read()
            if image is None:
                node.set_status("warn", reason)
                continue
            stamp = time.monotonic()
            data = encode_image(image, source_settings.encoding, source_settings.jpeg_quality)
            frames.put(
                Frame(
                    stamp=stamp,
                    seq=frames.next_seq(),
                    width=int(image.shape[1]),
                    height=int(image.shape[0]),
                    encoding=source_settings.encoding,
                    data=data,
                )
            )
            sent += 1
            node.metrics["frames_sent"] = float(sent)
            node.set_status("ok", "")
        source.close()
    return 0
