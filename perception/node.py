"""The perception node: camera frames in, StateEstimate (and Health) out.

`rovshield node perception --config configs/perception.toml`. Every new frame on
rov/<vehicle>/camera/frame goes through the pipeline and yields one estimate on
rov/<vehicle>/perception/estimate stamped with the frame's time. When frames stop coming the
node keeps publishing the carried-forward estimate at the camera rate (the box widens, and is
flagged invalid past the timeout), so the shield never acts on a silently stale interval.
Bad frames give an invalid estimate and a logged reason; the node carries on. With
[filter] process_model = "vehicle_model" the prediction uses the latest approved command
(rov/<vehicle>/shield/command) when it is fresh.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from perception.config import CONFIG_DIR, load_camera, load_marker, load_perception
from perception.interval import Estimate

__all__ = [
    "COMMAND_FRESH_S",
    "POLL_S",
    "applied_command",
    "load_node_settings",
    "main",
    "to_message",
]

POLL_S = 0.005
# An approved command older than this is not assumed applied (the driver's dead-man may have
# gone to neutral).
COMMAND_FRESH_S = 0.3
log = logging.getLogger(__name__)


def load_node_settings(config_path: str):
    """PerceptionSettings from the node's --config (perception.toml with a [node] table)."""
    from perception.config import ConfigError

    path = Path(config_path) if config_path else CONFIG_DIR / "perception.toml"
    import tomllib

    try:
        node_table = tomllib.loads(path.read_text()).get("node", {})
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise ConfigError(f"{path}: cannot be read: {error}") from error
    camera_path = path.parent / str(node_table.get("camera_config", "camera.toml"))
    cage_path = path.parent / str(node_table.get("cage_config", "cage.toml"))
    return load_perception(path, camera=load_camera(camera_path), marker=load_marker(cage_path))


def applied_command(commands, now: float):
    """The latest approved command as (4,) if it arrived within COMMAND_FRESH_S, else None
    (unknown: the filter falls back to constant velocity)."""
    got = commands.latest()
    if got is None or now - got.received > COMMAND_FRESH_S:
        return None
    return got.message.as_tuple()


def to_message(estimate: Estimate, stamp: float, seq: int):
    """bus.messages.StateEstimate from an Estimate."""
    from bus.messages import StateEstimate

    return StateEstimate(
        stamp=stamp,
        seq=seq,
        mean=estimate.mean.tolist(),
        covariance=estimate.covariance.tolist(),
        lower=estimate.lower.tolist(),
        upper=estimate.upper.tolist(),
        valid=bool(estimate.valid),
        age_s=max(0.0, float(estimate.age_s)),
    )


def main(config) -> int:
    """Run the perception node until SIGTERM/SIGINT (config: bus.node.NodeConfig)."""
    from bus import keys
    from bus.config import ConfigError as BusConfigError
    from bus.messages import Command, Frame, StateEstimate
    from bus.node import run_node
    from perception.config import ConfigError
    from perception.frames import decode_frame
    from perception.pipeline import Perception

    try:
        settings = load_node_settings(config.config_path)
    except ConfigError as error:
        # `rovshield node` reports bus.config.ConfigError as bad input (exit 2).
        raise BusConfigError(str(error)) from error
    pipeline = Perception(settings)
    frame_period = 1.0 / settings.camera.fps
    counts = {"frames": 0, "bad_frames": 0, "detections": 0, "estimates": 0}
    with run_node(config) as node:
        estimates = node.publisher(keys.PERCEPTION_ESTIMATE, StateEstimate)
        frames = node.subscriber(keys.CAMERA_FRAME, Frame)
        # The approved command (what the driver sends): the vehicle-model prediction uses it.
        commands = node.subscriber(keys.SHIELD_COMMAND, Command)
        last_received = None
        last_publish = time.monotonic()
        while node.sleep(POLL_S):
            node.tick()
            got = frames.latest()
            now = time.monotonic()
            if got is not None and got.received != last_received:
                last_received = got.received
                frame = got.message
                counts["frames"] += 1
                gray, reason = decode_frame(
                    frame.width, frame.height, frame.encoding, frame.data, settings.camera
                )
                if gray is None:
                    result = pipeline.reject(reason, frame.stamp)
                else:
                    result = pipeline.process(gray, frame.stamp, applied_command(commands, now))
                if not result.frame_ok:
                    counts["bad_frames"] += 1
                counts["detections"] += result.measurement is not None
                estimate, stamp = result.estimate, frame.stamp
            elif now - last_publish >= 2.0 * frame_period:
                # No frame for two periods: carry the estimate forward, widening.
                estimate, stamp = pipeline.estimate_at(now), now
            else:
                continue
            estimates.put(to_message(estimate, stamp, estimates.next_seq()))
            last_publish = now
            counts["estimates"] += 1
            node.metrics.update({name: float(value) for name, value in counts.items()})
            node.metrics["age_s"] = min(float(estimate.age_s), 1e9)
            if estimate.valid:
                node.set_status("ok", "")
            else:
                node.set_status("warn", estimate.reason)
    return 0
