"""Driver against the stub, as separate processes on loopback (TCP and UDP)."""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.mavlink_driver import (
    CommandRefusedError,
    CommandTimeoutError,
    DriverSettings,
    make_driver,
)
from sim_stub.process import StubProcess
from tests.test_mavlink_helpers import RawGcs

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
FAR_FROM_CAGE = ("--initial-state=-6,0,0,0,0,0,0,0",)


def fast_settings(url: str, **changes) -> DriverSettings:
    values = dict(connection=url, reconnect_interval_s=0.2, command_ack_timeout_s=0.5)
    values.update(changes)
    return DriverSettings(**values)


def hold(driver, surge: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.submit_command(surge, 0.0, 0.0, 0.0)
        time.sleep(0.05)


def wait_until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def tcp_stub():
    with StubProcess.start("tcp", speedup=1.0, extra_args=FAR_FROM_CAGE) as stub:
        yield stub


@pytest.fixture(scope="module")
def tcp_driver(tcp_stub):
    with make_driver(fast_settings(tcp_stub.client_url)) as driver:
        driver.wait_heartbeat(5.0)
        yield driver


def test_heartbeat_modes_arm_and_surge_over_tcp(tcp_stub, tcp_driver):
    driver = tcp_driver
    heartbeat = driver.wait_heartbeat(5.0)
    assert (heartbeat.vehicle_type, heartbeat.autopilot, heartbeat.system_id) == (12, 3, 1)
    driver.set_mode("ALT_HOLD")
    wait_until(lambda: driver.telemetry().heartbeat.mode == "ALT_HOLD", 3.0, "ALT_HOLD")
    with pytest.raises(CommandRefusedError, match="MAV_RESULT 4"):
        driver.set_mode("MOTOR_DETECT")
    driver.set_mode("MANUAL")
    driver.arm()
    wait_until(lambda: driver.telemetry().heartbeat.armed, 3.0, "armed heartbeat")
    x0 = tcp_stub.status()["state"][0]
    hold(driver, 0.5, 1.5)
    truth = tcp_stub.status()["state"]
    assert truth[0] > x0 + 0.2 and truth[4] > 0.1  # moved forward (+x, the cage's direction)
    seen = driver.telemetry()
    assert seen.local_position.x == pytest.approx(truth[0], abs=0.3)  # both lag ~0.1 s
    assert seen.depth.depth_m == pytest.approx(3.0 + truth[2], abs=0.1)
    assert seen.servo_outputs.pwm_us[2] > 1500  # forward thrusters 3, 4 push
    assert "Arming motors" in [t.text for t in seen.status_texts]
    hold(driver, 0.0, 0.2)
    driver.disarm()
    wait_until(lambda: not driver.telemetry().heartbeat.armed, 3.0, "disarmed heartbeat")


def test_manual_control_from_another_sysid_is_ignored(tcp_stub, tcp_driver):
    tcp_driver.arm()
    before = tcp_stub.status()["counters"]["manual_control_ignored"]
    intruder = RawGcs(tcp_stub.client_url, system_id=200)
    try:
        intruder.pump(1.0, every=lambda: intruder.manual(1000))
    finally:
        intruder.close()
    status = tcp_stub.wait_for(
        lambda s: s["counters"]["manual_control_ignored"] >= before + 10, 2.0, "ignored count"
    )
    assert status["last_manual_control"][0] == 0  # only the driver's neutral was accepted
    assert abs(status["applied_command"][0]) < 1e-9
    tcp_driver.disarm()


def test_dead_man_sends_neutral_and_never_forwards_stale(tcp_stub, tcp_driver):
    driver = tcp_driver
    driver.submit_command(0.6, 0.0, 0.0, 0.0, stamp=time.monotonic() - 0.5)  # already stale
    time.sleep(0.3)
    assert driver.stats()["last_sent_manual_control"][0] == 0
    assert tcp_stub.status()["last_manual_control"][0] == 0
    submitted = time.monotonic()
    driver.submit_command(0.6, 0.0, 0.0, 0.0)
    tcp_stub.wait_for(lambda s: s["last_manual_control"][0] == 600, 1.0, "x = 600")
    tcp_stub.wait_for(lambda s: s["last_manual_control"][0] == 0, 1.5, "neutral again")
    elapsed = time.monotonic() - submitted
    assert 0.3 <= elapsed < 1.5  # timeout 0.3 s + one control period + status-file lag
    assert driver.stats()["last_neutral_reason"].startswith("stale command")


def test_bad_command_is_rejected_and_gives_neutral(tcp_stub, tcp_driver):
    tcp_driver.submit_command(0.5, 0.0, 0.0, 0.0)
    reason = tcp_driver.submit_command(float("nan"), 0.0, 0.0, 0.0)
    assert reason is not None and "surge" in reason
    time.sleep(0.15)
    assert tcp_driver.stats()["last_sent_manual_control"] == (0, 0, 500, 0)


def test_garbage_bytes_are_survived_and_counted(tcp_stub, tcp_driver):
    before = tcp_stub.status()["counters"]
    rng = random.Random(5)
    with socket.create_connection(("127.0.0.1", int(tcp_stub.client_url.rsplit(":", 1)[1]))) as s:
        for _ in range(20):
            s.sendall(bytes(rng.randrange(256) for _ in range(512)))
        # A well-formed MAVLink 2 frame with an id no dialect has (bad CRC extra -> counted).
        s.sendall(bytes([0xFD, 1, 0, 0, 0, 9, 9, 0x7F, 0x7F, 0x7F, 0, 0x12, 0x34]))
        time.sleep(0.3)
    after = tcp_stub.wait_for(
        lambda st: st["counters"]["parse_bad_data"] > before["parse_bad_data"], 2.0, "bad data"
    )
    assert after["sim_time_s"] > before.get("sim_time_s", 0)
    stamp = time.monotonic()
    wait_until(lambda: tcp_driver.telemetry().attitude.stamp > stamp, 2.0, "fresh telemetry")


def test_command_timeout_when_nobody_answers(tcp_stub):
    settings = fast_settings(tcp_stub.client_url, target_system=7, command_ack_timeout_s=0.2)
    with make_driver(settings) as driver:
        time.sleep(0.2)
        start = time.monotonic()
        with pytest.raises(CommandTimeoutError, match="arm: no COMMAND_ACK"):
            driver.arm()
        assert time.monotonic() - start < 2.0


def test_udp_heartbeat_arm_and_surge():
    with (
        StubProcess.start("udp", speedup=2.0, extra_args=FAR_FROM_CAGE) as stub,
        make_driver(fast_settings(stub.client_url)) as driver,
    ):
        assert driver.wait_heartbeat(5.0).vehicle_type == 12
        port = int(stub.client_url.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
            rng = random.Random(9)
            for _ in range(30):  # garbage datagrams before the real work
                junk.sendto(bytes(rng.randrange(256) for _ in range(300)), ("127.0.0.1", port))
        stub.wait_for(lambda s: s["counters"]["parse_bad_data"] > 0, 2.0, "bad data counted")
        driver.set_mode("MANUAL")
        driver.arm()
        x0 = stub.status()["state"][0]
        hold(driver, 0.8, 1.0)
        assert stub.status()["state"][0] > x0 + 0.3
        driver.disarm()


def test_udp_vehicle_sends_first_to_a_listening_driver():
    with (
        StubProcess.start("udpout", speedup=1.0, extra_args=FAR_FROM_CAGE) as stub,
        make_driver(fast_settings(stub.client_url)) as driver,
    ):
        assert driver.wait_heartbeat(5.0).autopilot == 3
        driver.arm()
        stub.wait_for(lambda s: s["armed"], 2.0, "armed")


def test_mavlink_check_passes_against_the_stub():
    with StubProcess.start("tcp", speedup=1.0, extra_args=FAR_FROM_CAGE) as stub:
        result = subprocess.run(
            [sys.executable, "-m", "shield.cli", "mavlink-check", stub.client_url, "--json"],
            cwd=REPO,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 0, result.stdout + result.stderr
        report = json.loads(result.stdout)
        assert report["heartbeat"] and report["armed"] and report["mode_set"]
        assert report["disarmed"] and report["errors"] == []
        assert report["moved_m"] > 0.5
        assert stub.status()["armed"] is False


def test_mavlink_check_fails_cleanly_without_a_vehicle():
    from sim_stub.process import free_port

    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "shield.cli",
            "mavlink-check",
            f"tcp:127.0.0.1:{free_port()}",
            "--json",
            "--timeout",
            "1",
        ],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 1
    report = json.loads(result.stdout)
    assert report["heartbeat"] is False and "no heartbeat" in report["errors"][0]
    bad = subprocess.run(
        [sys.executable, "-m", "shield.cli", "mavlink-check", "nonsense", "--json"],
        cwd=REPO,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2 and "SCHEME:HOST:PORT" in bad.stderr
