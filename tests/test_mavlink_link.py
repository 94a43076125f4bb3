"""Failsafes, reconnection and signing against the stub process (loopback TCP)."""

from __future__ import annotations

import time

import pytest

from drivers.mavlink_driver import CommandTimeoutError, DriverError, DriverSettings, make_driver
from sim_stub.process import StubProcess, free_port
from tests.test_mavlink_helpers import RawGcs

pytestmark = pytest.mark.integration

FAR_FROM_CAGE = ("--initial-state=-6,0,0,0,0,0,0,0",)
SPEEDUP = 10.0


def event_time(status: dict, prefix: str) -> float:
    times = [t for t, _, text in status["events"] if text.startswith(prefix)]
    assert times, f"no event {prefix!r} in {status['events']}"
    return times[-1]


def test_failsafes_fire_at_ardusub_times():
    with StubProcess.start("tcp", speedup=SPEEDUP, extra_args=FAR_FROM_CAGE) as stub:
        gcs = RawGcs(stub.client_url)
        try:

            def both() -> None:
                gcs.heartbeat()
                gcs.manual(0)

            gcs.pump(0.2, every=both)
            gcs.command(400, 1.0)  # arm
            gcs.pump(0.2, every=both)
            assert stub.wait_for(lambda s: s["armed"], 1.0, "armed")["armed"]
            # Pilot input stops, heartbeats go on: "Lost manual control" after 3 s (simulated).
            gcs.pump(0.45, every=gcs.heartbeat)
            status = stub.wait_for(lambda s: not s["armed"], 1.0, "pilot failsafe")
            fired = event_time(status, "Lost manual control")
            assert fired - status["last_manual_control"][4] == pytest.approx(3.0, abs=0.03)
            gcs.pump(0.1, every=gcs.heartbeat)  # collect the STATUSTEXT if it came late
            assert "Lost manual control" in gcs.texts()
            # Heartbeats stop, pilot input goes on: GCS failsafe disarms after 5 s.
            gcs.pump(0.1, every=both)
            gcs.command(400, 1.0)
            gcs.pump(0.1, every=both)
            stub.wait_for(lambda s: s["armed"], 1.0, "armed again")
            gcs.pump(0.7, every=lambda: gcs.manual(0))
            status = stub.wait_for(lambda s: not s["armed"], 1.0, "GCS failsafe")
            fired = event_time(status, "MYGCS: 255, heartbeat lost")
            assert fired - status["last_gcs_heartbeat_s"] == pytest.approx(5.0, abs=0.03)
            assert status["counters"]["failsafe_gcs"] == 1
        finally:
            gcs.close()


def test_driver_keeps_vehicle_armed_past_failsafe_times():
    """The driver's own heartbeat and MANUAL_CONTROL hold both failsafes off."""
    with StubProcess.start("tcp", speedup=SPEEDUP, extra_args=FAR_FROM_CAGE) as stub:
        # 1 Hz wall heartbeat would be 10 s simulated: scale it with the speed-up.
        settings = DriverSettings(connection=stub.client_url, heartbeat_rate_hz=SPEEDUP)
        with make_driver(settings) as driver:
            driver.wait_heartbeat(5.0)
            driver.arm()
            time.sleep(0.8)  # 8 s simulated > both timeouts
            status = stub.status()
            assert status["armed"]
            assert status["counters"]["failsafe_pilot_input"] == 0
            assert status["counters"]["failsafe_gcs"] == 0


def test_reconnects_after_stub_restart_and_stays_neutral_until_fresh_command():
    port = free_port()
    settings = DriverSettings(
        connection=f"tcp:127.0.0.1:{port}", reconnect_interval_s=0.1, command_ack_timeout_s=0.5
    )
    with make_driver(settings) as driver:
        with StubProcess.start("tcp", port=port, extra_args=FAR_FROM_CAGE) as first:
            driver.wait_heartbeat(5.0)
            driver.arm()
            driver.submit_command(0.5, 0, 0, 0)
            first.wait_for(lambda s: s["last_manual_control"][0] == 500, 1.0, "x = 500")
        deadline = time.monotonic() + 2.0
        while driver.link_up and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not driver.link_up
        with StubProcess.start("tcp", port=port, extra_args=FAR_FROM_CAGE) as second:
            driver.wait_heartbeat(5.0)
            time.sleep(0.3)
            status = second.status()
            assert status["counters"]["manual_control_accepted"] > 0
            assert status["last_manual_control"][0] == 0  # neutral until a fresh command
            stats = driver.stats()
            assert stats["connects"] >= 2 and stats["link_losses"] >= 1
            driver.set_mode("MANUAL")
            driver.arm()
            driver.submit_command(0.5, 0, 0, 0)
            second.wait_for(lambda s: s["last_manual_control"][0] == 500, 1.0, "fresh x = 500")


def test_signing_accepts_the_right_key_and_rejects_a_wrong_one(tmp_path):
    key, wrong = bytes(range(32)), bytes(range(100, 132))
    key_file, wrong_file = tmp_path / "key.hex", tmp_path / "wrong.hex"
    key_file.write_text(key.hex())
    wrong_file.write_text(wrong.hex())
    extra = (*FAR_FROM_CAGE, f"--signing-key-file={key_file}")
    with StubProcess.start("tcp", extra_args=extra) as stub:
        good = DriverSettings(connection=stub.client_url, signing_key_file=str(key_file))
        with make_driver(good) as driver:
            driver.wait_heartbeat(5.0)
            driver.arm()
            stub.wait_for(lambda s: s["armed"], 2.0, "armed by the signed driver")
            # An unsigned intruder using the GCS id is dropped by the signature check.
            before = stub.status()["counters"]["parse_bad_signature"]
            intruder = RawGcs(stub.client_url, system_id=255)
            try:
                intruder.pump(0.5, every=lambda: intruder.manual(1000))
            finally:
                intruder.close()
            status = stub.wait_for(
                lambda s: s["counters"]["parse_bad_signature"] >= before + 5, 2.0, "rejections"
            )
            assert status["last_manual_control"][0] == 0
        bad = DriverSettings(
            connection=stub.client_url,
            signing_key_file=str(wrong_file),
            command_ack_timeout_s=0.3,
            command_attempts=1,
        )
        with make_driver(bad) as driver:
            with pytest.raises(DriverError, match="no heartbeat"):
                driver.wait_heartbeat(1.5)
            with pytest.raises(CommandTimeoutError):
                driver.disarm()
            assert driver.stats()["bad_signature"] > 0
            assert stub.status()["armed"] is True  # the wrongly signed disarm did nothing


def test_telemetry_comes_at_the_requested_interval_and_can_be_disabled():
    with StubProcess.start("tcp", speedup=5.0, extra_args=FAR_FROM_CAGE) as stub:
        gcs = RawGcs(stub.client_url)
        try:
            attitude_id = 30  # MAVLINK_MSG_ID_ATTITUDE
            gcs.command(511, attitude_id, 50_000.0)  # every 50 ms (simulated)
            got = gcs.pump(1.0, every=gcs.heartbeat, period_s=0.2)
            acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == 511]
            assert acks and acks[0].result == 0
            boot_ms = [m.time_boot_ms for m in got if m.get_type() == "ATTITUDE"]
            gaps = [b - a for a, b in zip(boot_ms[-20:], boot_ms[-19:], strict=False)]
            assert len(gaps) >= 15 and all(40 <= gap <= 60 for gap in gaps), gaps
            gcs.command(511, attitude_id, -1.0)  # disable
            gcs.pump(0.3, every=gcs.heartbeat, period_s=0.2)
            later = gcs.pump(0.5, every=gcs.heartbeat, period_s=0.2)
            assert not [m for m in later if m.get_type() == "ATTITUDE"]
            gcs.command(511, 999_999, 1000.0)  # no such message: refused
            refused = gcs.pump(0.3, every=gcs.heartbeat, period_s=0.2)
            assert [m.result for m in refused if m.get_type() == "COMMAND_ACK"] == [2]
        finally:
            gcs.close()
