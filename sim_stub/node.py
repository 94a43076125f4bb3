"""The sim node: the SITL stub on MAVLink plus its ground truth on the bus.

`rovshield node sim --config configs/sim.toml`. Runs the stub (sim_stub/mavlink_endpoint.py)
and publishes SimTruth on sim/truth at `node.truth_rate_hz` (default 10 Hz, wall clock) and
once on sim/collision whenever a collision with the cage starts (tests' ground truth).
"""

from __future__ import annotations

import threading
import time

from bus import keys
from bus.messages import MissionEvent, SimTruth
from bus.node import NodeConfig, run_node
from sim_stub.vehicle_sim import VehicleSim

__all__ = ["main", "truth_message"]


def truth_message(sim: VehicleSim, now: float, seq: int) -> SimTruth:
    """SimTruth of a VehicleSim now (pure)."""
    return SimTruth(
        stamp=now,
        seq=seq,
        state=tuple(float(v) for v in sim.state),
        collided=bool(sim.collided),
        docked=bool(sim.docked),
        sim_time_s=float(sim.time_s),
        mission_id=str(sim.mission_id),
    )


def main(config: NodeConfig) -> int:
    """Run the stub and publish its truth until SIGTERM/SIGINT."""
    from bus.config import ConfigError
    from sim_stub.mavlink_endpoint import SimServer
    from sim_stub.sim_settings import load_sim_settings
    from sim_stub.vehicle_sim import load_plant_model

    try:
        settings = load_sim_settings(config.config_path or None)
        table = config.settings.get("node", {}) if config.settings else {}
        rate = float(table.get("truth_rate_hz", 10.0))
        if not 0.5 <= rate <= 100.0:
            raise ValueError(f"key 'node.truth_rate_hz': {rate} is outside [0.5, 100]")
    except (ValueError, TypeError) as err:
        raise ConfigError(f"{config.config_path or 'configs/sim.toml'}: {err}") from err
    with run_node(config) as node:
        truth = node.publisher(keys.SIM_TRUTH, SimTruth)
        collisions = node.publisher(keys.SIM_COLLISION, SimTruth)

        def on_collision(sim: VehicleSim) -> None:
            collisions.put(truth_message(sim, time.monotonic(), collisions.next_seq()))

        sim = VehicleSim(settings, load_plant_model())

        def on_mission(received) -> None:
            # A mission start moves the vehicle to its initial state (the demo's missions).
            event: MissionEvent = received.message
            if event.event != "start":
                return
            try:
                sim.request_reset(event.initial_state, event.mission_id)
            except ValueError as err:
                node.set_status("warn", f"mission {event.mission_id} refused: {err}")

        node.subscriber(keys.MISSION, MissionEvent, callback=on_mission)
        server = SimServer(settings, sim, on_collision=on_collision)
        thread = threading.Thread(target=server.serve_forever, name="sim-mavlink", daemon=True)
        thread.start()
        try:
            while node.sleep(1.0 / rate) and thread.is_alive():
                node.tick()
                truth.put(truth_message(sim, time.monotonic(), truth.next_seq()))
                node.metrics.update({k: float(v) for k, v in server.counters().items()})
        finally:
            server.stop()
            thread.join(timeout=2.0)
    return 0
