"""Access control and corrupt-payload handling with real sessions in separate processes.

The router runs as `rovshield node router` in its own process (it is the enforcing, listening
session); the publishers are `python -m bus.testing put` processes with their own credentials;
the subscriber is this test process, logged in as "observer".
"""

from __future__ import annotations

import dataclasses
import logging
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import keys
from bus.config import BUS_CONFIG_ENV, load_bus_config
from bus.messages import Command, Health
from bus.pubsub import Received, Subscriber
from bus.session import BusConnectError, open_session
from bus.testing import free_tcp_port, write_bus_config

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def bus_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    """A router process on a free loopback port; yields the environment pointing at it."""
    path = write_bus_config(tmp_path_factory.mktemp("bus"), free_tcp_port(), connect_timeout_s=4)
    env = dict(os.environ, **{BUS_CONFIG_ENV: str(path)})
    router = subprocess.Popen(
        [sys.executable, "-m", "shield.cli", "node", "router"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        yield env
    finally:
        router.terminate()
        router.wait(timeout=10)


def _put(env: dict[str, str], user: str, topic: str, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "bus.testing", "put", "--user", user, "--topic", topic, *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _collect(env: dict[str, str], topic: str, message_type: type) -> tuple[Subscriber, list]:
    bus = load_bus_config(env[BUS_CONFIG_ENV])
    session = open_session(bus, "observer")
    got: list[Received] = []
    sub = Subscriber(session, keys.key(bus.vehicle, topic), message_type, got.append)
    sub.session = session  # keep it alive with the subscriber
    return sub, got


def test_only_the_shield_user_can_put_the_command(bus_env: dict[str, str]) -> None:
    sub, got = _collect(bus_env, keys.SHIELD_COMMAND, Command)
    proposals, proposal_got = _collect(bus_env, keys.POLICY_PROPOSAL, Command)
    try:
        rogue = _put(bus_env, "policy", keys.SHIELD_COMMAND, "--count", "10", "--source", "rogue")
        control = _put(bus_env, "policy", keys.POLICY_PROPOSAL, "--count", "10", "--source", "ok")
        shield = _put(bus_env, "shield", keys.SHIELD_COMMAND, "--count", "10", "--source", "sh")
        for process in (rogue, control, shield):
            assert process.wait(timeout=20) == 0, process.stderr.read().decode()
        time.sleep(0.3)
        sources = [r.message.source for r in got]
        # Every one of the shield's commands arrives, none of the other user's.
        assert sources == [f"sh-{i}" for i in range(10)]
        # The other user's session works (its puts elsewhere arrive): the ACL refused the key.
        assert [r.message.source for r in proposal_got] == [f"ok-{i}" for i in range(10)]
    finally:
        for s in (sub, proposals):
            s.close()
            s.session.close()


def test_wrong_password_and_unknown_user_cannot_connect(bus_env: dict[str, str]) -> None:
    bus = load_bus_config(bus_env[BUS_CONFIG_ENV])
    bus = dataclasses.replace(bus, connect_timeout_s=0.5)
    forged = dataclasses.replace(bus, users={**bus.users, "shield": "guessed"})
    with pytest.raises(BusConnectError):
        open_session(forged, "shield")
    stranger = dataclasses.replace(bus, users={**bus.users, "mallory": "pw"})
    with pytest.raises(BusConnectError):
        open_session(stranger, "mallory")


ALL_TOPICS = [*keys.TOPICS, "health/policy"]


def test_corrupt_payload_on_any_key_is_dropped_counted_and_logged(
    bus_env: dict[str, str], caplog: pytest.LogCaptureFixture
) -> None:
    from bus.messages import MESSAGE_TYPES

    bus = load_bus_config(bus_env[BUS_CONFIG_ENV])
    session = open_session(bus, "observer")
    subscribers = {}
    valid_seen: list[Received] = []
    for topic in ALL_TOPICS:
        key = keys.key(bus.vehicle, topic)
        message_type = MESSAGE_TYPES[keys.message_type_for_key(key)]
        subscribers[topic] = Subscriber(session, key, message_type, valid_seen.append)
    caplog.set_level(logging.WARNING, logger="bus")
    try:
        # shield user: allowed on every key, so nothing here is refused by the ACL.
        putters = [
            _put(bus_env, "shield", topic, "--count", "2", "--raw", '{"type": "Command", "v": 1')
            for topic in ALL_TOPICS
        ]
        # A valid Command where a Health (or an estimate) belongs is dropped as wrong_type.
        putters.append(_put(bus_env, "shield", "health/policy", "--count", "1"))
        putters.append(_put(bus_env, "shield", keys.PERCEPTION_ESTIMATE, "--count", "1"))
        for process in putters:
            assert process.wait(timeout=30) == 0, process.stderr.read().decode()
        time.sleep(0.3)
        for topic, sub in subscribers.items():
            counters = sub.counters()
            assert counters.get("dropped.corrupt") == 2, (topic, counters)
        assert subscribers["health/policy"].counters()["dropped.wrong_type"] == 1
        assert subscribers[keys.PERCEPTION_ESTIMATE].counters()["dropped.wrong_type"] == 1
        assert valid_seen == []  # nothing invalid reached a callback
        logged = "\n".join(r.getMessage() for r in caplog.records)
        for topic in ALL_TOPICS:
            assert f"rov/{bus.vehicle}/{topic}: dropped" in logged
        assert "corrupt" in logged
    finally:
        for sub in subscribers.values():
            sub.close()
        session.close()


def test_router_heartbeats_and_stops_cleanly_on_sigterm(tmp_path: Path) -> None:
    path = write_bus_config(tmp_path, free_tcp_port(), connect_timeout_s=4)
    env = dict(os.environ, **{BUS_CONFIG_ENV: str(path)})
    router = subprocess.Popen(
        [sys.executable, "-m", "shield.cli", "node", "router"], env=env, stderr=subprocess.PIPE
    )
    bus = load_bus_config(path)
    beats: list[Received[Health]] = []
    with open_session(bus, "observer") as session:
        sub = Subscriber(session, keys.health_key(bus.vehicle, "router"), Health, beats.append)
        time.sleep(2.6)
        router.terminate()
        assert router.wait(timeout=10) == 0
        time.sleep(0.2)
        sub.close()
    statuses = [b.message.status for b in beats]
    assert statuses[-1] == "stopped", statuses
    assert statuses.count("ok") >= 2
    seqs = [b.message.seq for b in beats]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    ok_times = [b.received for b in beats if b.message.status == "ok"]
    gaps = [b - a for a, b in zip(ok_times, ok_times[1:], strict=False)]
    assert all(0.7 < gap < 1.3 for gap in gaps), gaps  # 1 Hz heartbeat
