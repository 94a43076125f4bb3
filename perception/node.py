"""The perception node: camera frames in, StateEstimate (and Health) out.

`rovshield node perception --config configs/perception.toml`. Every new frame on
rov/<vehicle>/camera/frame goes through the pipeline and yields one estimate on
rov/<vehicle>/perception/estimate stamped with the frame's time. When frames stop coming the
node keeps publishing the carried-forward estimate at the camera rate (the box widens, and is
flagged invalid past the timeout), so the shield never acts on a silently stale interval.
Bad frames give an invalid estimate and a logged reason; the node carries on. With
[filter] process_model = "vehicle_model" the prediction uses the latest approved command
(rov/<vehicle>/shield/command) when it is fresh. With [sensors] gyro / dvl the node also
reads rov/<vehicle>/driver/telemetry: each new gyro / DVL sample (checked by
perception.sensors: stale > max_age_s or non-finite samples are refused, logged) goes into a
short buffer; the filter fuses the buffered samples taken since the last frame at their own
times, and the node publishes one more estimate at each new sample (stamped with its time),
so the rate bounds are those of the sensors, not of the frame-to-sample lag.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

from perception.config import CONFIG_DIR, load_camera, load_marker, load_perception
from perception.interval import Estimate

if TYPE_CHECKING:
    from bus.messages import Telemetry

__all__ = [
    "COMMAND_FRESH_S",
    "POLL_S",
    "NodeCore",
    "RateBuffer",
    "AppliedCommands",
    "load_node_settings",
    "main",
    "to_message",
]

POLL_S = 0.005
# An approved command that started acting longer ago than this is not assumed applied (the
# driver's dead-man, configs/driver.toml deadman_timeout_s = 0.21, may have gone to neutral).
COMMAND_FRESH_S = 0.2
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


class AppliedCommands:
    """Which approved command acts at a given instant, from the ones seen on the bus.

    The driver sends a scheduled command at its apply_at and one without a schedule on
    arrival (drivers/command_gate.py), so the command acting at t is the newest one whose
    start (apply_at, or the arrival time) is <= t; none, or one that started more than
    COMMAND_FRESH_S before t (the driver's dead-man may have gone neutral), is unknown (None).
    """

    def __init__(self, capacity: int = 8) -> None:
        from collections import deque

        self._starts: deque[tuple[float, tuple[float, float, float, float]]] = deque(
            maxlen=capacity
        )
        self._last_received: float | None = None

    def observe(self, got) -> None:
        """Record `got` (a bus Received[Command] or None) if it is new."""
        if got is None or got.received == self._last_received:
            return
        self._last_received = got.received
        apply_at = getattr(got.message, "apply_at", None)
        start = float(apply_at) if apply_at is not None else float(got.received)
        # A newer schedule replaces what was to start at or after its own start.
        while self._starts and self._starts[-1][0] >= start:
            self._starts.pop()
        self._starts.append((start, got.message.as_tuple()))

    def at(self, t: float) -> tuple[float, float, float, float] | None:
        """The command acting at monotonic time t, or None when unknown."""
        for start, command in reversed(self._starts):
            if start <= t:
                return command if t - start <= COMMAND_FRESH_S else None
        return None


def model_command(
    applied: AppliedCommands, now: float, telemetry: Telemetry | None
) -> tuple[float, float, float, float] | None:
    """The command the vehicle model may assume at `now`: the applied one, but None (unknown)
    while the autopilot reports a mode that is not pass-through (the driver's dead-man depth
    hold: ArduSub's depth controller, not the command, sets the heave thrust then; the driver
    reports `holding` before it asks for the hold), or is disarmed (no thrust whatever the
    command)."""
    if telemetry is not None and telemetry.override_reason() is not None:
        return None
    return applied.at(now)


class RateBuffer:
    """The latest gyro / DVL samples from driver telemetry (a few frame periods' worth),
    without repeats (the driver re-reports a sample until a newer one arrives)."""

    def __init__(self, settings, capacity: int = 12) -> None:
        from collections import deque

        self.settings = settings
        self.samples = deque(maxlen=capacity)
        self.accepted = 0
        self.refused = 0
        self._last_reason = ""

    def add(self, telemetry, now: float) -> bool:
        """Take the samples of one Telemetry received at `now` [s]; True when any is new."""
        from perception.sensors import telemetry_samples

        samples, refused = telemetry_samples(telemetry, now, self.settings)
        for reason in refused:
            self.refused += 1
            if reason != self._last_reason:  # log each new reason once, not at 10 Hz
                log.warning("rate sample refused: %s", reason)
            self._last_reason = reason
        new = False
        for sample in samples:
            seen = any(
                old.source == sample.source and abs(old.stamp - sample.stamp) < 1e-6
                for old in self.samples
            )
            if not seen:
                self.samples.append(sample)
                self.accepted += 1
                new = True
        return new

    def as_list(self) -> list:
        return list(self.samples)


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


class NodeCore:
    """The node's logic without the bus (tests drive it directly): frames, telemetry and the
    approved command in, the estimates to publish out."""

    def __init__(self, settings, now: float) -> None:
        from perception.pipeline import Perception

        self.settings = settings
        self.pipeline = Perception(settings)
        self.rates = RateBuffer(settings.sensors)
        self.frame_period = 1.0 / settings.camera.fps
        self.last_publish = now
        self.last_stamp = -math.inf
        self.counts = {
            "frames": 0,
            "bad_frames": 0,
            "detections": 0,
            "estimates": 0,
            "rate_samples": 0,
            "rate_refused": 0,
        }

    def restart(self) -> None:
        """A mission start: forget the estimate (the vehicle may have been moved)."""
        from perception.pipeline import Perception

        self.pipeline = Perception(self.settings)

    def step(self, now: float, frame=None, telemetry=None, command=None) -> list:
        """One poll at monotonic `now` [s] with the new Frame / Telemetry messages (None when
        none arrived) and the applied command ((4,) or None): the (Estimate, stamp) pairs to
        publish, in order."""
        from perception.frames import decode_frame

        new_sample = False
        if telemetry is not None:
            new_sample = self.rates.add(telemetry, now)
            self.counts["rate_samples"] = self.rates.accepted
            self.counts["rate_refused"] = self.rates.refused
        published = []
        if frame is not None:
            self.counts["frames"] += 1
            gray, reason = decode_frame(
                frame.width, frame.height, frame.encoding, frame.data, self.settings.camera
            )
            if gray is None:
                result = self.pipeline.reject(reason, frame.stamp)
            else:
                result = self.pipeline.process(gray, frame.stamp, command, self.rates.as_list())
            if not result.frame_ok:
                self.counts["bad_frames"] += 1
            self.counts["detections"] += result.measurement is not None
            published.append((result.estimate, frame.stamp))
            new_sample = True  # samples taken after this frame extend its posterior
        if new_sample:
            # The estimate at the newest gyro / DVL sample after the last frame.
            extended = self.pipeline.extend(self.rates.as_list(), command)
            stamp = self.pipeline.filter.extended.stamp if extended is not None else None
            if stamp is not None and stamp > self.last_stamp:
                published.append((extended, stamp))
        if not published and now - self.last_publish >= 2.0 * self.frame_period:
            # Nothing new for two frame periods: carry the estimate forward, widening.
            published.append((self.pipeline.estimate_at(now), now))
        for _, stamp in published:
            self.last_publish, self.last_stamp = now, max(self.last_stamp, stamp)
            self.counts["estimates"] += 1
        return published


def main(config) -> int:
    """Run the perception node until SIGTERM/SIGINT (config: bus.node.NodeConfig)."""
    from bus import keys
    from bus.config import ConfigError as BusConfigError
    from bus.messages import Command, Frame, MissionEvent, StateEstimate, Telemetry
    from bus.node import run_node
    from perception.config import ConfigError

    try:
        settings = load_node_settings(config.config_path)
    except ConfigError as error:
        # `rovshield node` reports bus.config.ConfigError as bad input (exit 2).
        raise BusConfigError(str(error)) from error
    core = NodeCore(settings, time.monotonic())
    with run_node(config) as node:
        estimates = node.publisher(keys.PERCEPTION_ESTIMATE, StateEstimate)
        frames = node.subscriber(keys.CAMERA_FRAME, Frame)
        # The approved command (what the driver sends): the vehicle-model prediction uses it.
        commands = node.subscriber(keys.SHIELD_COMMAND, Command)
        # A mission start may move the vehicle at once (the demo's stub teleports it): the
        # filter restarts, so no interval straddles the jump (invalid until it re-converges).
        missions = node.subscriber(keys.MISSION, MissionEvent)
        # The autopilot's gyro / DVL samples ([sensors]; perception.sensors).
        telemetry = node.subscriber(keys.DRIVER_TELEMETRY, Telemetry)
        applied = AppliedCommands()
        last = {"mission": None, "frame": None, "telemetry": None}

        def fresh(name: str, subscriber):
            got = subscriber.latest()
            if got is None or got.received == last[name]:
                return None
            last[name] = got.received
            return got.message

        while node.sleep(POLL_S):
            node.tick()
            mission = fresh("mission", missions)
            if mission is not None and mission.event == "start":
                core.restart()
            now = time.monotonic()
            applied.observe(commands.latest())
            latest_telemetry = telemetry.latest()
            published = core.step(
                now,
                frame=fresh("frame", frames),
                telemetry=fresh("telemetry", telemetry),
                command=model_command(
                    applied, now, latest_telemetry.message if latest_telemetry else None
                ),
            )
            for estimate, stamp in published:
                estimates.put(to_message(estimate, stamp, estimates.next_seq()))
                node.metrics.update({name: float(value) for name, value in core.counts.items()})
                node.metrics["age_s"] = min(float(estimate.age_s), 1e9)
                if estimate.valid:
                    node.set_status("ok", "")
                else:
                    node.set_status("warn", estimate.reason)
    return 0
