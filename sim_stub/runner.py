"""Starting the SITL stub: settings + plant + MAVLink endpoint, until a signal or a duration.

Used by `rovshield sim` (shield/cli/commands/sim.py) and `python -m sim_stub`.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_stub.sim_settings import SimSettings

__all__ = ["run_sim"]


def run_sim(
    settings: SimSettings,
    status_file: str | Path | None = None,
    duration_wall_s: float | None = None,
    on_ready: Callable[[Any], None] | None = None,
) -> dict[str, Any]:
    """Run the stub until SIGINT/SIGTERM or duration_wall_s; return its final status."""
    from sim_stub.mavlink_endpoint import SimServer
    from sim_stub.vehicle_sim import VehicleSim, load_plant_model

    sim = VehicleSim(settings, load_plant_model())
    server = SimServer(settings, sim, status_file=status_file)
    if status_file is not None:
        server.write_status()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: server.stop())
    timer = None
    if duration_wall_s is not None:
        timer = threading.Timer(duration_wall_s, server.stop)
        timer.daemon = True
        timer.start()
    if on_ready is not None:
        on_ready(server)
    try:
        server.serve_forever()
    finally:
        if timer is not None:
            timer.cancel()
    return server.status()
