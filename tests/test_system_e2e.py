"""End to end, real processes: stub, camera, perception, policy, shield, driver, recorder.

Every node runs as its own process on a private zenoh bus on loopback, the driver talks
MAVLink to the stub over TCP (shield.demo.launch prepares the configs, as `rovshield demo`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from bus import keys
from bus.config import load_bus_config
from bus.messages import Telemetry
from bus.pubsub import Subscriber
from bus.session import open_session
from shield.demo.launch import prepare_run, running_system
from shield.demo.missions import MissionRunner

pytestmark = pytest.mark.integration

START = np.array([-1.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # in front of the opening, centred


class _Watch:
    """Latest driver telemetry, and when the last MANUAL_CONTROL it reports became neutral."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sent: tuple[float, ...] | None = None
        self.nonneutral_seen = False
        self.neutral_since: float | None = None

    def __call__(self, received) -> None:
        message: Telemetry = received.message
        if message.sent is None:
            return
        values = message.sent.as_tuple()
        with self.lock:
            self.sent = values
            if any(abs(v) > 1e-3 for v in values):
                self.nonneutral_seen = True
                self.neutral_since = None
            elif self.neutral_since is None:
                self.neutral_since = received.received


@pytest.fixture
def system(tmp_path):
    run = prepare_run(tmp_path / "run", shield_on=True)
    with running_system(run) as supervisor:
        bus = load_bus_config(run.bus_config)
        with open_session(bus, "observer") as session:
            watch = _Watch()
            subscriber = Subscriber(
                session, keys.key(bus.vehicle, keys.DRIVER_TELEMETRY), Telemetry, watch
            )
            runner = MissionRunner(session, bus.vehicle)
            assert runner.wait_for_truth(60.0), f"no sim truth; exited: {supervisor.exited()}"
            yield run, supervisor, runner, watch
            runner.close()
            subscriber.close()


def _process_of(supervisor, name: str):
    return next(n.process for n in supervisor.running if n.spec.name == name)


@pytest.mark.parametrize("victim", ["policy", "perception", "shield"])
def test_killing_a_node_mid_mission_gives_neutral_within_0_3_s(system, victim) -> None:
    run, supervisor, runner, watch = system
    done = {}
    flight = threading.Thread(
        target=lambda: done.setdefault("result", runner.fly("kill", START, 12.0)), daemon=True
    )
    flight.start()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not watch.nonneutral_seen:
        time.sleep(0.02)
    assert watch.nonneutral_seen, "the shield never sent a non-neutral command to kill into"
    killed_at = time.monotonic()
    os.killpg(_process_of(supervisor, victim).pid, signal.SIGKILL)
    time.sleep(1.0)
    with watch.lock:
        neutral_since = watch.neutral_since
    assert neutral_since is not None, f"still sending {watch.sent} after killing {victim}"
    # Telemetry is sampled at 10 Hz: neutral within 0.3 s of the kill, plus one sample.
    assert neutral_since - killed_at <= 0.3 + 0.1
    flight.join(timeout=15)
    assert done["result"].outcome != "collision"


def test_a_run_reads_back_with_every_channel_and_no_gap(system) -> None:
    run, supervisor, runner, watch = system
    result = runner.fly("log", START, 6.0)
    assert result.outcome in ("docked", "timeout", "collision")
    time.sleep(1.5)  # the recorder closes a chunk at least every second
    info = subprocess.run(
        [sys.executable, "-m", "shield.cli", "log-info", str(run.log_folder), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    summary = json.loads(info.stdout)
    text = json.dumps(summary)
    for topic in (
        "sim/truth",
        "camera/frame",
        "perception/estimate",
        "policy/proposal",
        "shield/command",
        "shield/decision",
        "driver/telemetry",
        "mission",
    ):
        assert f"rov/rov0/{topic}" in text, topic
    assert info.returncode == 0, info.stdout + info.stderr
