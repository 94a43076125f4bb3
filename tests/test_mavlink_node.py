"""The driver node and the sim node on a real zenoh bus (router, sim, driver as processes)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bus import keys
from bus.messages import Command, SimTruth, Telemetry
from drivers.node import telemetry_message
from drivers.telemetry import Attitude, LocalPosition, TelemetrySnapshot, VehicleHeartbeat
from sim_stub.process import free_port

REPO = Path(__file__).resolve().parents[1]


def test_telemetry_message_from_driver_view():
    snapshot = TelemetrySnapshot(
        heartbeat=VehicleHeartbeat(9.5, 1, 12, 3, True, 19, "MANUAL", 4),
        attitude=Attitude(9.9, 100, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0),
        local_position=LocalPosition(9.9, 100, -1.0, 0.1, 0.2, 0.3, 0.0, 0.0),
    )
    stats = {
        "link_up": True,
        "last_sent_command": (0.5, 0.0, -0.25, 0.0),
        "last_command_age_s": 0.05,
        "deadman_neutral": False,
    }
    message = telemetry_message(snapshot, stats, now=10.0, seq=3)
    assert message.connected and message.armed and message.mode == "MANUAL"
    assert message.pose == (-1.0, 0.1, 0.2, 0.25) and message.sent.as_tuple()[0] == 0.5
    assert message.heartbeat_age_s == pytest.approx(0.5) and not message.deadman
    empty = telemetry_message(TelemetrySnapshot(), {}, now=1.0, seq=0)
    assert not empty.connected and empty.pose is None and empty.deadman
    # a mode acknowledged after the last heartbeat is the one reported, until a newer one
    held = telemetry_message(snapshot, stats, 10.0, 4, True, {"mode": "POSHOLD", "at": 9.7})
    assert held.mode == "POSHOLD" and held.holding
    assert held.override_reason() == "the driver holds the vehicle (dead-man)"
    older = telemetry_message(snapshot, stats, 10.0, 5, False, {"mode": "POSHOLD", "at": 9.4})
    assert older.mode == "MANUAL" and older.override_reason() is None


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.integration
def test_driver_node_forwards_shield_commands_and_sim_node_reports_truth(tmp_path):
    from bus.config import load_bus_config
    from bus.pubsub import Publisher, Subscriber
    from bus.session import open_session

    bus_port, mav_port = free_port(), free_port()
    bus_text = (REPO / "configs" / "bus.toml").read_text()
    bus_text = bus_text.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{bus_port}")
    bus_file = _write(tmp_path / "bus.toml", bus_text)
    sim_text = (REPO / "configs" / "sim.toml").read_text()
    sim_text = sim_text.replace("tcpin:127.0.0.1:5760", f"tcpin:127.0.0.1:{mav_port}")
    # Starboard of the opening: surging +x runs into the side wall's front edge.
    sim_text = sim_text.replace(
        "state = [-1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        "state = [-0.9, 0.35, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
    )
    sim_file = _write(tmp_path / "sim.toml", sim_text + "\n[node]\ntruth_rate_hz = 20.0\n")
    driver_text = (REPO / "configs" / "driver.toml").read_text()
    driver_text = driver_text.replace("tcp:127.0.0.1:5777", f"tcp:127.0.0.1:{mav_port}")
    driver_text += '\n[node]\ntelemetry_rate_hz = 20.0\nmode = "ALT_HOLD"\narm_on_start = true\n'
    driver_file = _write(tmp_path / "driver.toml", driver_text)
    env = dict(os.environ, PYTHONPATH=str(REPO), ROVSHIELD_BUS_CONFIG=str(bus_file))

    def start(name: str, config: Path | None) -> subprocess.Popen:
        args = [sys.executable, "-m", "shield.cli", "node", name]
        if config is not None:
            args += ["--config", str(config)]
        log = (tmp_path / f"{name}.log").open("w")
        return subprocess.Popen(args, cwd=REPO, env=env, stdout=log, stderr=log)

    processes = [start("router", None), start("sim", sim_file), start("driver", driver_file)]
    bus = load_bus_config(bus_file)
    truths: list[SimTruth] = []
    collisions: list[SimTruth] = []
    telemetry: list[Telemetry] = []
    lock = threading.Lock()

    def keep(store):
        def callback(received):
            with lock:
                store.append(received.message)

        return callback

    try:
        with open_session(bus, "shield") as session:
            vehicle = bus.vehicle
            subs = [
                Subscriber(session, keys.key(vehicle, keys.SIM_TRUTH), SimTruth, keep(truths)),
                Subscriber(
                    session, keys.key(vehicle, keys.SIM_COLLISION), SimTruth, keep(collisions)
                ),
                Subscriber(
                    session, keys.key(vehicle, keys.DRIVER_TELEMETRY), Telemetry, keep(telemetry)
                ),
            ]
            commands = Publisher(session, keys.key(vehicle, keys.SHIELD_COMMAND), Command)
            deadline = time.monotonic() + 25.0
            while time.monotonic() < deadline:
                with lock:
                    ready = telemetry and telemetry[-1].armed and truths
                if ready:
                    break
                time.sleep(0.1)
            else:
                logs = {p.name: p.read_text()[-800:] for p in tmp_path.glob("*.log")}
                pytest.fail(f"nodes not ready: {logs}")
            with lock:
                x0 = truths[-1].state[0]
            end = time.monotonic() + 2.5
            while time.monotonic() < end:
                commands.put(
                    Command(
                        stamp=time.monotonic(),
                        seq=commands.next_seq(),
                        surge=0.6,
                        sway=0.0,
                        heave=0.0,
                        yaw=0.0,
                        source="shield",
                    )
                )
                time.sleep(0.05)
            time.sleep(0.6)  # no more commands: the dead-man takes over
            with lock:
                last_truth, last_telemetry = truths[-1], telemetry[-1]
                surged = [t for t in telemetry if t.sent is not None and t.sent.surge == 0.6]
                got_collisions = list(collisions)
            for sub in subs:
                sub.close()
            commands.close()
        assert last_truth.state[0] > x0 + 0.1  # moved towards the cage
        assert surged and surged[-1].mode == "ALT_HOLD" and surged[-1].connected
        assert last_telemetry.deadman and last_telemetry.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)
        assert got_collisions and got_collisions[0].collided
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
