"""The recorder: every bus key to MCAP flight logs, with Foxglove scene entities.

    shield.recorder.flightlog   FlightLogWriter (rotating, flushed every second), read_flight_log
    shield.recorder.recorder    Recorder: bus messages -> MCAP channels (+ live)
    shield.recorder.scene       cage walls and reach boxes as foxglove SceneUpdate
    shield.recorder.live        optional Foxglove WebSocket server on 127.0.0.1
    shield.recorder.node        the node (`rovshield node recorder`); `main` below is its entry

Log layout: one channel per bus key (topic = the key, e.g. rov/rov0/mission), message
encoding "json" (the bus codec's payload, unchanged), schema "rovshield.bus.<Type>" in
"jsonschema"; log time = wall-clock ns at receipt, publish time = the message's monotonic
stamp mapped to wall clock, sequence = the message's seq mod 2^32. Plus /scene/cage and
/scene/reach_boxes: foxglove.SceneUpdate (protobuf) in frame "cage".
"""

from __future__ import annotations

from typing import Any

__all__ = ["main"]


def main(config: Any) -> int:
    """Entry point of the recorder node (see shield.recorder.node)."""
    from shield.recorder.node import main as node_main

    return node_main(config)
