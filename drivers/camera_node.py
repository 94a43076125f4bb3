"""The camera node: frames from the configured source onto rov/<vehicle>/camera/frame.

`rovshield node camera --config configs/camera.toml`. With [source] kind = "opencv" it reads
the device. With kind = "synthetic" it renders the marker from a vehicle pose chosen by
[synthetic] pose_source:
- "sim_truth" (default): the simulator's truth (rov/<vehicle>/sim/truth): one frame per new
  sample (at most [stream] fps), stamped with the sample's time; after a mission start only
  the truth of that mission.
- "telemetry" (hardware in the loop, shield/demo/hil.py): the pose the vehicle REPORTS
  (rov/<vehicle>/driver/telemetry: LOCAL_POSITION_NED + ATTITUDE) seen from a virtual cage
  ([synthetic] hil_config, default hil.toml beside this file). Each MissionEvent "start" places
  the cage so that the current reported pose is the mission's initial pose. One frame per new
  pose sample (at most [stream] fps), stamped with the sample's time, and the state in the
  virtual cage on sim/truth (on sim/collision when a contact starts): no sim node runs then,
  and this node is the virtual world.
A source that yields no frame is reported in Health ("warn" with the reason), never a crash; a
source that cannot be opened at all is a configuration error (exit 2 through `rovshield node`).
"""

from __future__ import annotations

import collections
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from perception.config import CONFIG_DIR, load_camera, load_effects, load_marker, load_source

__all__ = ["POSE_SOURCES", "encode_image", "load_pose_source", "main"]

POSE_SOURCES = ("sim_truth", "telemetry")
_POLL_S = 0.01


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


def load_pose_source(path: Path) -> tuple[str, Path]:
    """[synthetic] pose_source (one of POSE_SOURCES) and the HIL config path of camera.toml
    `path`; ValueError naming file, key and the allowed values."""
    with path.open("rb") as handle:
        table = tomllib.load(handle).get("synthetic", {})
    source = table.get("pose_source", "sim_truth")
    if source not in POSE_SOURCES:
        raise ValueError(f"{path}: synthetic.pose_source = {source!r}: allowed {POSE_SOURCES}")
    hil = table.get("hil_config", "hil.toml")
    if not isinstance(hil, str) or not hil:
        raise ValueError(f"{path}: synthetic.hil_config must be a file name, got {hil!r}")
    return source, (path.parent / hil)


def _put_frame(frames, image: np.ndarray, stamp: float, settings) -> None:
    from bus.messages import Frame

    frames.put(
        Frame(
            stamp=stamp,
            seq=frames.next_seq(),
            width=int(image.shape[1]),
            height=int(image.shape[0]),
            encoding=settings.encoding,
            data=encode_image(image, settings.encoding, settings.jpeg_quality),
        )
    )


def _run_from_truth(node, source, frames, settings, period: float) -> None:
    """kind "synthetic", pose_source "sim_truth": render each new truth sample (at most at
    the frame rate), stamped with the truth's time: the frame shows the vehicle where it was
    then, so perception's interval is about that instant, not the later render time.

    After a MissionEvent "start" (the sim moves the vehicle; perception restarts its filter)
    only truth tagged with that mission is rendered, and a frame is dropped when a start
    arrived while it was rendered: a pre-start frame would reach the restarted filter."""
    from bus import keys
    from bus.messages import MissionEvent, SimTruth

    truth = node.subscriber(keys.SIM_TRUTH, SimTruth)
    missions = node.subscriber(keys.MISSION, MissionEvent)
    sent, last_received, last_frame = 0, None, -math.inf

    def started_mission() -> str | None:
        got = missions.latest()
        return got.message.mission_id if got is not None and got.message.event == "start" else None

    while node.sleep(_POLL_S):
        node.tick()
        got = truth.latest()
        if got is None:
            node.set_status("warn", "waiting for sim/truth")
            continue
        now = time.monotonic()
        if got.received == last_received or now - last_frame < 0.9 * period:
            continue
        mission = started_mission()
        if mission is not None and got.message.mission_id != mission:
            node.set_status("warn", f"waiting for sim/truth of mission {mission}")
            continue
        last_received, last_frame = got.received, now
        source.set_state(np.asarray(got.message.state))
        image, reason = source.read()
        if image is None:
            node.set_status("warn", reason)
            continue
        if started_mission() != mission:
            continue  # a start came in while rendering: this frame is from before it
        _put_frame(frames, image, got.message.stamp, settings)
        sent += 1
        node.metrics["frames_sent"] = float(sent)
        node.set_status("ok", "")


def _run_from_telemetry(node, source, frames, settings, world, period: float) -> None:
    """pose_source "telemetry": render each new reported pose in the virtual cage (HIL;
    the logic is shield.demo.hil.TelemetryFeed)."""
    from bus import keys
    from bus.messages import MissionEvent, SimTruth, Telemetry
    from shield.demo.hil import TelemetryFeed

    truth = node.publisher(keys.SIM_TRUTH, SimTruth)
    collisions = node.publisher(keys.SIM_COLLISION, SimTruth)
    telemetry = node.subscriber(keys.DRIVER_TELEMETRY, Telemetry)
    starts: collections.deque = collections.deque(maxlen=16)  # appended on zenoh's thread

    def on_mission(received) -> None:
        if received.message.event == "start":
            starts.append(received.message)

    node.subscriber(keys.MISSION, MissionEvent, callback=on_mission)
    feed = TelemetryFeed(world, period)
    counts = {"frames_sent": 0, "truth_sent": 0}
    in_contact = False
    while node.sleep(_POLL_S):
        node.tick()
        while starts:
            event = starts.popleft()
            feed.start(event.mission_id, event.initial_state)
        got = telemetry.latest()
        step = feed.step(time.monotonic(), got.message if got is not None else None)
        if step.status != "ok":
            node.set_status(step.status, step.detail)
        sample = step.sample
        if sample is None:
            continue
        message = SimTruth(
            stamp=sample.stamp,
            seq=truth.next_seq(),
            state=tuple(float(v) for v in sample.state),
            collided=sample.collided,
            docked=sample.docked,
            sim_time_s=sample.mission_time_s,
            mission_id=sample.mission_id,
        )
        truth.put(message)
        counts["truth_sent"] += 1
        if sample.collided and not in_contact:
            collisions.put(message)
        in_contact = sample.collided
        node.metrics.update({"cages_placed": float(feed.cages_placed)})
        if not step.render:
            continue
        source.set_state(sample.state)
        image, reason = source.read()
        if image is None:
            node.set_status("warn", reason)
            continue
        if starts:
            continue  # a start came in while rendering: perception restarts, drop this frame
        _put_frame(frames, image, sample.stamp, settings)  # stamped with the pose's time
        counts["frames_sent"] += 1
        node.metrics.update({name: float(value) for name, value in counts.items()})
        node.set_status("ok", "")


def main(config) -> int:
    """Run the camera node until SIGTERM/SIGINT (config: bus.node.NodeConfig)."""
    from bus import keys
    from bus.config import ConfigError as BusConfigError
    from bus.messages import Frame
    from bus.node import run_node
    from drivers.camera import CameraSourceError, SyntheticCamera, open_source
    from perception.config import ConfigError

    path = Path(config.config_path) if config.config_path else CONFIG_DIR / "camera.toml"
    # `rovshield node` reports bus.config.ConfigError as bad input (exit 2).
    try:
        camera, effects = load_camera(path), load_effects(path)
        source_settings, marker = load_source(path), load_marker()
        pose_source, hil_path = load_pose_source(path)
        world = None
        if pose_source == "telemetry":
            from shield.demo.hil import HilWorld, load_hil_settings
            from shield.plant import load_cage

            if source_settings.kind != "synthetic":
                raise ValueError(
                    f"{path}: synthetic.pose_source = 'telemetry' needs kind synthetic"
                )
            world = HilWorld(load_hil_settings(hil_path), load_cage())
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
    except (ValueError, OSError) as error:  # shield.plant's ConfigError is a ValueError
        raise BusConfigError(str(error)) from error
    period = 1.0 / camera.fps
    with run_node(config) as node:
        frames = node.publisher(keys.CAMERA_FRAME, Frame)
        if world is not None:
            _run_from_telemetry(node, source, frames, source_settings, world, period)
        elif isinstance(source, SyntheticCamera):
            _run_from_truth(node, source, frames, source_settings, period)
        else:
            _run_device(node, source, frames, source_settings, period)
        source.close()
    return 0


def _run_device(node, source, frames, settings, period: float) -> None:
    """kind "opencv": read the device at the frame rate."""
    sent = 0
    next_time = time.monotonic()
    while node.sleep(max(0.0, next_time - time.monotonic())):
        next_time += period
        node.tick()
        image, reason = source.read()
        if image is None:
            node.set_status("warn", reason)
            continue
        _put_frame(frames, image, time.monotonic(), settings)
        sent += 1
        node.metrics["frames_sent"] = float(sent)
        node.set_status("ok", "")
