"""The MAVSDK backend against the stub process (same interface as the pymavlink backend)."""

from __future__ import annotations

import time

import pytest

from drivers.mavlink_driver import CommandRefusedError, DriverError, DriverSettings, make_driver
from drivers.mavsdk_backend import MavsdkDriver, mavsdk_url
from sim_stub.process import StubProcess


def test_connection_strings_convert_and_signing_is_refused():
    assert mavsdk_url("tcp:127.0.0.1:5760") == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("udpin:0.0.0.0:14550") == "udpin://0.0.0.0:14550"
    assert mavsdk_url("/dev/ttyACM0:57600") == "serial:///dev/ttyACM0:57600"
    with pytest.raises(DriverError, match="signing"):
        MavsdkDriver(DriverSettings(backend="mavsdk", signing_key_file="/tmp/key"))


@pytest.mark.integration
def test_mavsdk_backend_modes_arm_surge_and_dead_man():
    with StubProcess.start("tcp", extra_args=("--initial-state=-6,0,0,0,0,0,0,0",)) as stub:
        settings = DriverSettings(connection=stub.client_url, backend="mavsdk")
        with make_driver(settings) as driver:
            assert isinstance(driver, MavsdkDriver)
            heartbeat = driver.wait_heartbeat(8.0)
            assert (heartbeat.vehicle_type, heartbeat.autopilot) == (12, 3)
            driver.set_mode("ALT_HOLD")
            stub.wait_for(lambda s: s["mode"] == "ALT_HOLD", 2.0, "ALT_HOLD")
            with pytest.raises(CommandRefusedError):
                driver.set_mode("MOTOR_DETECT")
            driver.set_mode("MANUAL")
            driver.arm()
            stub.wait_for(lambda s: s["armed"], 2.0, "armed")
            x0 = stub.status()["state"][0]
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                driver.submit_command(0.5, 0.0, 0.0, 0.0)
                time.sleep(0.05)
            assert stub.status()["state"][0] > x0 + 0.2
            # Dead-man: no more commands -> neutral within the timeout (+ one status period).
            stub.wait_for(lambda s: s["last_manual_control"][0] == 0, 1.0, "neutral")
            assert driver.telemetry().depth is not None
            driver.disarm()
            stub.wait_for(lambda s: not s["armed"], 2.0, "disarmed")


@pytest.mark.integration
def test_mavsdk_backend_recovers_after_stub_restart():
    from sim_stub.process import free_port

    port = free_port()
    settings = DriverSettings(
        connection=f"tcp:127.0.0.1:{port}", backend="mavsdk", link_timeout_s=1.0
    )
    with make_driver(settings) as driver:
        with StubProcess.start("tcp", port=port) as first:
            driver.wait_heartbeat(8.0)
            first.wait_for(lambda s: s["counters"]["manual_control_accepted"] > 0, 2.0, "MC")
        deadline = time.monotonic() + 3.0
        while driver.link_up and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not driver.link_up and driver.stats()["link_losses"] == 1
        with StubProcess.start("tcp", port=port) as second:
            driver.wait_heartbeat(8.0)
            driver.arm()
            driver.submit_command(0.4, 0.0, 0.0, 0.0)
            second.wait_for(lambda s: s["last_manual_control"][0] == 400, 1.0, "x = 400")
