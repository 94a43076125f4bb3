"""The recorder's core: bus messages in, MCAP channels (and optional live channels) out.

`Recorder.record(received)` takes a decoded bus message (bus.pubsub.Received, with its raw
payload) and writes the payload as it came - the codec's JSON, so the log holds exactly what
travelled - on the channel named by its key, message encoding "json", schema
"rovshield.bus.<Type>" (JSON schema from the dataclass, bus.schema). A message whose type is
not the one its key carries (bus.keys) is not recorded and is counted. A ShieldDecision also
becomes a SceneUpdate on /scene/reach_boxes; the cage goes on /scene/cage at the start of
every file (and again every `cage_every_s` for live viewers).
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from typing import Any

from bus import keys
from bus.messages import Frame, ShieldDecision
from bus.pubsub import Received
from bus.schema import json_schema_bytes
from shield.recorder.flightlog import FlightLogWriter
from shield.recorder.scene import (
    CAGE_TOPIC,
    REACH_TOPIC,
    CageWalls,
    cage_scene,
    reach_scene,
    scene_schema,
)

__all__ = ["Recorder"]


def wall_time_of(stamp: float, now_mono: float, now_wall_ns: int) -> int:
    """Wall-clock ns of a monotonic stamp (both clocks read at one instant as reference)."""
    return now_wall_ns - round((now_mono - stamp) * 1e9)


class Recorder:
    """Writes bus messages to a FlightLogWriter (and a LiveServer when given)."""

    def __init__(
        self,
        log: FlightLogWriter,
        walls: CageWalls,
        *,
        frame_decimation: int = 1,
        live: Any = None,
    ) -> None:
        self.log = log
        self.walls = walls
        self.frame_decimation = frame_decimation
        self.live = live
        self.counts: Counter[str] = Counter()
        self._frames_seen = 0
        self._lock = threading.Lock()
        name, encoding, data = scene_schema()
        for topic in (CAGE_TOPIC, REACH_TOPIC):
            log.add_channel(
                topic,
                message_encoding="protobuf",
                schema_name=name,
                schema_encoding=encoding,
                schema_data=data,
            )
        log.on_new_file(self.write_cage)
        self.write_cage()

    def write_cage(self) -> None:
        """The cage entity, into the current file (and to live viewers)."""
        now = time.time_ns()
        scene = cage_scene(self.walls, now)
        self.log.write(CAGE_TOPIC, scene.encode(), log_time_ns=now)
        if self.live is not None:
            self.live.log_scene(CAGE_TOPIC, scene, now)

    def record(self, received: Received[Any]) -> None:
        """Record one received bus message (see module docstring); a failed write (disk full,
        file closed) is counted and kept in `log.last_error`, never raised into the bus."""
        try:
            self._record(received)
        except (OSError, RuntimeError) as error:
            self.counts["write_error"] += 1
            self.log.last_error = f"write failed: {error}"

    def _record(self, received: Received[Any]) -> None:
        message = received.message
        type_name = type(message).__name__
        try:
            expected = keys.message_type_for_key(received.key)
        except keys.BadKeyError:
            expected = None
        if expected != type_name:
            self.counts["skipped.wrong_type_for_key"] += 1
            return
        if isinstance(message, Frame):
            with self._lock:
                self._frames_seen += 1
                keep = (self._frames_seen - 1) % self.frame_decimation == 0
            if not keep:
                self.counts["skipped.frame_decimation"] += 1
                return
        now_wall = time.time_ns()
        publish_ns = wall_time_of(message.stamp, received.received, now_wall)
        schema_name = f"rovshield.bus.{type_name}"
        self.log.add_channel(
            received.key,
            message_encoding="json",
            schema_name=schema_name,
            schema_encoding="jsonschema",
            schema_data=json_schema_bytes(type(message)),
        )
        self.log.write(
            received.key,
            received.payload,
            log_time_ns=now_wall,
            publish_time_ns=max(0, publish_ns),
            sequence=message.seq,
        )
        self.counts["recorded"] += 1
        if self.live is not None:
            self.live.log_json(received.key, schema_name, type(message), received.payload, now_wall)
        if isinstance(message, ShieldDecision):
            scene = reach_scene(message.reach_lower, message.reach_upper, message.verdict, now_wall)
            self.log.write(REACH_TOPIC, scene.encode(), log_time_ns=now_wall)
            if self.live is not None:
                self.live.log_scene(REACH_TOPIC, scene, now_wall)

    def metrics(self) -> dict[str, float]:
        """Counters for the node's Health report."""
        out = {f"recorder.{k}": float(v) for k, v in self.counts.items()}
        out["recorder.messages_written"] = float(self.log.messages_written)
        out["recorder.files"] = float(len(self.log.files))
        return out
