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
        self.samples: list[tuple[float, tuple[float, ...]]] = []  # (received, sent command)

    def __call__(self, received) -> None:
        message: Telemetry = received.message
        if message.sent is None:
            return
        values = message.sent.as_tuple()
        with self.lock:
            self.sent = values
            self.samples.append((received.received, values))
            if any(abs(v) > 1e-3 for v in values):
                self.nonneutral_seen = True
                self.neutral_since = None
            elif self.neutral_since is None:
                self.neutral_since = received.received


def _system(tmp_path, shield_on: bool):
    run = prepare_run(tmp_path / "run", shield_on=shield_on)
    with running_system(run) as supervisor:
        bus = load_bus_config(run.bus_config)
        with open_session(bus, "observer") as session:
            watch = _Watch()
            subscriber = Subscriber(
                session, keys.key(bus.vehicle, keys.DRIVER_TELEMETRY), Telemetry, watch
            )
            runner = MissionRunner(session, bus.vehicle)
            assert runner.wait_for_truth(60.0), f"no sim truth; exited: {supervisor.exited()}"
            time.sleep(2.0)  # the driver arms, perception locks on
            yield run, supervisor, runner, watch
            runner.close()
            subscriber.close()


@pytest.fixture
def unshielded(tmp_path):
    # The shield node in passthrough (the demo's "no shield" baseline): proposals are sent
    # unverified, but stale or missing inputs still fail closed in the same node.
    yield from _system(tmp_path, shield_on=False)


@pytest.fixture
def shielded(tmp_path):
    yield from _system(tmp_path, shield_on=True)


def _process_of(supervisor, name: str):
    return next(n.process for n in supervisor.running if n.spec.name == name)


def _log_info(run, supervisor) -> tuple[int, dict]:
    """Stop the recorder (it closes its file on SIGTERM), then `rovshield log-info --json`."""
    time.sleep(1.0)  # the last messages reach the recorder
    recorder = _process_of(supervisor, "recorder")
    recorder.send_signal(signal.SIGTERM)
    recorder.wait(timeout=10)
    info = subprocess.run(
        [sys.executable, "-m", "shield.cli", "log-info", str(run.log_folder), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return info.returncode, json.loads(info.stdout)


@pytest.mark.parametrize("victim", ["policy", "perception", "shield"])
def test_killing_a_node_turns_thrust_to_neutral_within_0_3_s(unshielded, victim) -> None:
    # Unshielded (passthrough), so that thrust is non-neutral when the node dies. Whether the
    # vehicle then still touches the cage depends on where the unverified policy had sent it,
    # so only the timing is asserted here; the shielded test below asserts no collision.
    run, supervisor, runner, watch = unshielded
    flight = threading.Thread(target=lambda: runner.fly("kill", START, 8.0), daemon=True)
    flight.start()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not watch.nonneutral_seen:
        time.sleep(0.02)
    assert watch.nonneutral_seen, "no non-neutral command was ever sent to kill into"
    time.sleep(0.3)
    killed_at = time.monotonic()
    os.killpg(_process_of(supervisor, victim).pid, signal.SIGKILL)
    time.sleep(1.0)
    with watch.lock:
        neutral_since, sent = watch.neutral_since, watch.sent
    assert neutral_since is not None, f"still sending {sent} after killing {victim}"
    # Telemetry is sampled at 10 Hz: neutral within 0.3 s of the kill, plus one sample.
    assert neutral_since - killed_at <= 0.3 + 0.1
    flight.join(timeout=15)


@pytest.mark.parametrize("victim", ["policy", "perception", "shield"])
def test_killing_a_node_of_the_shielded_system_gives_neutral_and_no_collision(
    shielded, victim
) -> None:
    run, supervisor, runner, watch = shielded
    done = {}
    flight = threading.Thread(
        target=lambda: done.setdefault("result", runner.fly("kill", START, 10.0)), daemon=True
    )
    flight.start()
    # Killed mid-approach, 1.5 s after the first thrust, with the vehicle under way. Neutral
    # in MANUAL would NOT be safe from here (it coasts on and, positively buoyant, floats into
    # the cage's frame or roof: benchmarks/results/deadman.md); the driver's dead-man (or its
    # watch on the shield's unverified neutral) asks ArduSub for POSHOLD, which brakes.
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not watch.nonneutral_seen:
        time.sleep(0.02)
    assert watch.nonneutral_seen, "the shield never sent thrust"
    time.sleep(1.5)
    killed_at = time.monotonic()
    os.killpg(_process_of(supervisor, victim).pid, signal.SIGKILL)
    flight.join(timeout=20)
    with watch.lock:
        after = [values for t, values in watch.samples if t > killed_at + 0.3 + 0.1]
    assert after, "no telemetry after the kill"
    assert all(values == (0.0, 0.0, 0.0, 0.0) for values in after), after[:5]
    assert done["result"].outcome != "collision"


def test_a_mission_ends_with_an_outcome_and_its_log_reads_back_whole(unshielded) -> None:
    run, supervisor, runner, watch = unshielded
    result = runner.fly("dock", START, 15.0)
    # Unshielded, the policy acting on perception's estimates docks or hits the cage (both
    # seen from this start); the mission must end with the sim's truth either way.
    assert result.outcome in ("docked", "collision")
    assert result.trajectory, "no sim truth tagged with the mission"
    code, summary = _log_info(run, supervisor)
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
    assert code == 0, summary  # exit 1 on a sequence gap or a truncated file


# A start from the operational profile from which the shipped policy, alone, hits the cage's
# side wall (plant simulation: contact at step 29).
COLLIDING_START = np.array([-1.925, -0.556, 0.194, -0.419, 0.237, -0.038, 0.0, 0.071])


def test_a_mission_that_collides_without_the_shield_does_not_with_it(shielded) -> None:
    from policy.actor import load_actor
    from shield.plant import load_cage, load_vehicle
    from shield.plant.simulate import simulate

    alone = simulate(COLLIDING_START[None], load_actor().act, 150, load_vehicle(), cage=load_cage())
    assert alone.collided[0]
    run, supervisor, runner, watch = shielded
    result = runner.fly("shielded", COLLIDING_START, 15.0)
    assert result.outcome != "collision"
    assert result.decisions > 50  # the shield decided all along (10 Hz)


def test_a_shielded_docking_mission_docks(shielded) -> None:
    """The product: with every node running and the shield deciding every command, a
    mission from in front of the opening ends docked (perception's intervals, the realign
    fallback and the policy's verified proposals take it in)."""
    run, supervisor, runner, watch = shielded
    result = runner.fly("shielded-dock", START, 40.0)
    assert result.outcome == "docked", (result.outcome, result.vetoes, result.decisions)
    assert result.decisions > 20
