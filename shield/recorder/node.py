"""The recorder node: `rovshield node recorder --config configs/recorder.toml`.

Subscribes to every key of its vehicle (rov/<vehicle>/**), decodes each payload with the one
codec (corrupt ones are dropped, counted and logged by bus.pubsub; they never reach the
file), and records the rest with shield.recorder.recorder.Recorder. On SIGTERM it closes the
current file completely (summary + footer).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path

from bus.node import NodeConfig, run_node
from shield.recorder.flightlog import FlightLogWriter
from shield.recorder.recorder import Recorder
from shield.recorder.scene import load_cage_walls
from shield.recorder.settings import recorder_settings

__all__ = ["main"]

CAGE_REPEAT_S = 5.0
log = logging.getLogger("recorder")


def main(config: NodeConfig) -> int:
    """Record until SIGTERM/SIGINT; returns 0 after closing the log cleanly."""
    settings = recorder_settings(config.settings, config.config_path or "<recorder config>")
    walls = load_cage_walls()
    with contextlib.ExitStack() as stack:
        live = None
        if settings.live_enabled:
            from shield.recorder.live import LiveServer

            live = LiveServer(settings.live_host, settings.live_port)
            stack.callback(live.close)
            log.info("live Foxglove server on ws://%s:%d", settings.live_host, live.port)
        flight_log = stack.enter_context(
            FlightLogWriter(
                Path(settings.directory),
                prefix=settings.prefix,
                flush_period_s=settings.flush_period_s,
                rotate_after_s=settings.rotate_after_s,
                rotate_after_bytes=int(settings.rotate_after_mb * 2**20),
                compression=settings.compression,
                metadata={"vehicle": config.vehicle, "node": config.name},
            )
        )
        recorder = Recorder(
            flight_log, walls, frame_decimation=settings.frame_decimation, live=live
        )
        log.info("recording rov/%s/** to %s", config.vehicle, flight_log.current_file)
        with run_node(config) as node:
            node.subscriber("**", None, recorder.record)
            last_cage = time.monotonic()
            while node.sleep(0.25):
                node.tick()
                node.metrics.update(recorder.metrics())
                if flight_log.last_error:
                    node.set_status("error", f"flight log: {flight_log.last_error}")
                if live is not None and time.monotonic() - last_cage >= CAGE_REPEAT_S:
                    recorder.write_cage()
                    last_cage = time.monotonic()
    return 0
