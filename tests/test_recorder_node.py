"""End to end: `rovshield up` runs the router and the recorder as processes; messages on every
key from other sessions are recorded; SIGTERM closes a complete MCAP with no gaps."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bus import keys
from bus.config import BUS_CONFIG_ENV, load_bus_config
from bus.messages import Command, Health, MissionEvent, ShieldDecision, StateEstimate
from bus.pubsub import Publisher
from bus.session import open_session
from bus.testing import free_tcp_port, write_bus_config
from shield.recorder.flightlog import read_flight_logs
from shield.recorder.scene import CAGE_TOPIC, REACH_TOPIC

pytestmark = pytest.mark.integration
N = 15


def _write_launch(folder: Path, bus: Path, nodes: list[tuple[str, str | None]]) -> Path:
    lines = [f'bus = "{bus}"', "stop_timeout_s = 5.0", ""]
    for name, config in nodes:
        lines.append("[[node]]")
        lines.append(f'name = "{name}"')
        if config:
            lines.append(f'config = "{config}"')
    path = folder / "launch.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _estimate(seq: int) -> StateEstimate:
    return StateEstimate(
        stamp=time.monotonic(),
        seq=seq,
        mean=[-2.0] + [0.0] * 7,
        covariance=[[0.0] * 8] * 8,
        lower=[-2.1] + [-0.1] * 7,
        upper=[-1.9] + [0.1] * 7,
        valid=True,
        age_s=0.0,
    )


def _decision(seq: int) -> ShieldDecision:
    sent = Command.neutral(stamp=time.monotonic(), seq=seq, source="shield")
    return ShieldDecision(
        stamp=time.monotonic(),
        seq=seq,
        verdict="approve",
        reason="verified",
        proposed=sent,
        sent=sent,
        verified=True,
        reach_lower=[[-2.0] * 8] * 3,
        reach_upper=[[-1.8] * 8] * 3,
        compute_ms=2.0,
    )


def test_up_runs_router_and_recorder_and_the_log_has_every_channel(tmp_path: Path) -> None:
    bus_path = write_bus_config(tmp_path, free_tcp_port(), connect_timeout_s=5)
    logs = tmp_path / "logs"
    recorder_config = tmp_path / "recorder.toml"
    recorder_config.write_text(f'[recorder]\ndirectory = "{logs}"\nflush_period_s = 0.5\n')
    launch = _write_launch(
        tmp_path, bus_path, [("router", None), ("recorder", recorder_config.name)]
    )
    env = dict(os.environ, **{BUS_CONFIG_ENV: str(bus_path)})
    up = subprocess.Popen(
        [sys.executable, "-m", "shield.cli", "up", "--launch", str(launch), "--json"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    bus = load_bus_config(bus_path)
    try:
        with open_session(bus, "shield") as shield, open_session(bus, "observer") as observer:
            plan = [
                (shield, keys.SHIELD_COMMAND, Command, None),
                (shield, keys.SHIELD_DECISION, ShieldDecision, _decision),
                (observer, keys.PERCEPTION_ESTIMATE, StateEstimate, _estimate),
                (observer, keys.POLICY_PROPOSAL, Command, None),
            ]
            publishers = {
                topic: (Publisher(session, keys.key("rov0", topic), kind), make)
                for session, topic, kind, make in plan
            }
            mission = Publisher(observer, keys.key("rov0", keys.MISSION), MissionEvent)
            deadline = time.monotonic() + 15
            # The recorder's subscription is up once its own heartbeat shows in the router;
            # wait until every publisher sees a matching subscriber.
            while not all(p.has_subscribers() for p, _ in publishers.values()):
                assert time.monotonic() < deadline, "recorder never subscribed"
                assert up.poll() is None, up.stderr.read().decode()
                time.sleep(0.1)
            time.sleep(0.2)
            mission.put(
                MissionEvent(
                    stamp=time.monotonic(),
                    seq=0,
                    event="start",
                    mission_id="m1",
                    initial_state=[-2.0] + [0.0] * 7,
                )
            )
            for seq in range(N):
                for publisher, make in publishers.values():
                    message = (
                        make(seq)
                        if make
                        else Command.neutral(stamp=time.monotonic(), seq=seq, source="t")
                    )
                    publisher.put(message)
                time.sleep(0.02)
            time.sleep(0.5)
    finally:
        up.send_signal(signal.SIGTERM)
        out, err = up.communicate(timeout=30)
    assert up.returncode == 0, err.decode()
    result = json.loads(out)
    assert result["clean"] and set(result["nodes"]) == {"router", "recorder"}

    readouts = read_flight_logs(logs)
    assert len(readouts) == 1
    (readout,) = readouts
    assert not readout.truncated, readout.problem  # SIGTERM closes the file completely
    for topic in publishers:
        key = keys.key("rov0", topic)
        messages = readout.on(key)
        assert [m.sequence for m in messages] == list(range(N)), key  # no gap, no duplicate
        assert messages[0].schema_name == f"rovshield.bus.{keys.message_type_for_key(key)}"
        assert all(m.message_encoding == "json" for m in messages)
    assert len(readout.on(keys.key("rov0", keys.MISSION))) == 1
    assert len(readout.on(REACH_TOPIC)) == N and len(readout.on(CAGE_TOPIC)) >= 1
    # The nodes' heartbeats are recorded too (the recorder's own and the router's).
    health = [json.loads(m.data) for m in readout.on(keys.health_key("rov0", "router"))]
    assert health and all(Health.__name__ == h["type"] for h in health)


def test_up_reports_a_failed_node_and_stops_the_rest(tmp_path: Path) -> None:
    bus_path = write_bus_config(tmp_path, free_tcp_port(), connect_timeout_s=5)
    bad = tmp_path / "policy.toml"
    bad.write_text("[node]\nmax_estimate_age_s = 99\n")
    launch = _write_launch(tmp_path, bus_path, [("router", None), ("policy", bad.name)])
    started = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "shield.cli", "up", "--launch", str(launch), "--json"],
        capture_output=True,
        timeout=60,
    )
    assert done.returncode == 1
    result = json.loads(done.stdout)
    assert result["failed"] == {"policy": 2}  # bad config: exit 2, reported, not restarted
    assert result["nodes"]["router"] == 0  # the router was stopped cleanly
    assert b"NOT restarted" in done.stderr and b"max_estimate_age_s" in done.stderr
    assert time.monotonic() - started < 30


def test_up_refuses_a_bad_launch_file(tmp_path: Path) -> None:
    launch = tmp_path / "launch.toml"
    launch.write_text('[[node]]\nname = "teleporter"\n')
    done = subprocess.run(
        [sys.executable, "-m", "shield.cli", "up", "--launch", str(launch)],
        capture_output=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert b"teleporter" in done.stderr and str(launch).encode() in done.stderr
