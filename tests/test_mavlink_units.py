"""Unit and property tests of the MAVLink driver's pure parts and the stub's ArduSub logic."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.command_gate import CommandGate
from drivers.manual_control import (
    NEUTRAL_COMMAND,
    BadCommandError,
    command_to_manual_control,
    validate_command,
)
from drivers.mavlink_wire import MavlinkCodec, SigningKeyError, load_signing_key
from drivers.telemetry import decode_message, depth_from_pressure
from sim_stub.ardusub_input import manual_control_to_rc, rc_to_command, thruster_pwm

unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
# ArduSub truncates PWM to whole microseconds: 1 us = 1/400 of full scale, plus the driver's
# rounding to 1/1000 (x) or 1/500 (z).
ROUND_TRIP_TOL = 1 / 400 + 1 / 500 + 1e-12


@settings(max_examples=300, deadline=None)
@given(unit, unit, unit, unit)
def test_command_round_trip_through_ardusub_mapping(surge, sway, heave, yaw):
    command = validate_command(surge, sway, heave, yaw)
    mc = command_to_manual_control(command)
    assert -1000 <= mc.x <= 1000 and -1000 <= mc.y <= 1000 and -1000 <= mc.r <= 1000
    assert 0 <= mc.z <= 1000
    back = rc_to_command(manual_control_to_rc(mc.x, mc.y, mc.z, mc.r, gain=1.0))
    for sent, received in zip(command.as_tuple(), back, strict=True):
        assert abs(sent - received) <= ROUND_TRIP_TOL


def test_mapping_signs_and_neutral():
    assert command_to_manual_control(NEUTRAL_COMMAND) == (
        command_to_manual_control(validate_command(0, 0, 0, 0))
    )
    neutral = command_to_manual_control(NEUTRAL_COMMAND)
    assert (neutral.x, neutral.y, neutral.z, neutral.r) == (0, 0, 500, 0)
    assert rc_to_command(manual_control_to_rc(0, 0, 500, 0)) == (0.0, 0.0, 0.0, 0.0)
    down = command_to_manual_control(validate_command(0, 0, 1.0, 0))
    assert down.z == 0  # heave +down -> z below 500 (z > 500 is up in ArduSub)
    rc = manual_control_to_rc(0, 0, down.z, 0)
    assert rc.throttle == 1100 and rc_to_command(rc)[2] == 1.0


def test_default_ardusub_gain_halves_the_command():
    half = rc_to_command(manual_control_to_rc(1000, 0, 500, 0, gain=0.5))
    assert half[0] == pytest.approx(0.5, abs=1 / 400)


@pytest.mark.parametrize(
    "values, name",
    [
        ((math.nan, 0, 0, 0), "surge"),
        ((0, math.inf, 0, 0), "sway"),
        ((0, 0, 1.5, 0), "heave"),
        ((0, 0, 0, -1.01), "yaw"),
        ((True, 0, 0, 0), "surge"),
        (("0.1", 0, 0, 0), "surge"),
    ],
)
def test_bad_commands_name_the_component(values, name):
    with pytest.raises(BadCommandError, match=f"command.{name}"):
        validate_command(*values)


def test_gate_forwards_fresh_and_goes_neutral_when_stale():
    gate = CommandGate(timeout_s=0.3)
    assert gate.output(10.0).reason == "no command"
    assert gate.submit(0.5, 0, 0, 0, stamp=10.0, now=10.0) is None
    assert gate.output(10.29).command.surge == 0.5
    stale = gate.output(10.31)
    assert stale.is_neutral and stale.command == NEUTRAL_COMMAND


def test_gate_never_forwards_an_old_command():
    gate = CommandGate(timeout_s=0.3)
    gate.submit(0.7, 0, 0, 0, stamp=9.0, now=10.0)  # arrives 1 s after it was made
    assert gate.output(10.0).is_neutral


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.01, 2.0),
    st.floats(0.0, 100.0),
    st.floats(0.0, 5.0),
    st.floats(0.0, 5.0),
)
def test_gate_forwards_only_within_timeout(timeout, stamp, delay, later):
    gate = CommandGate(timeout_s=timeout)
    gate.submit(0.2, -0.3, 0.4, -0.5, stamp=stamp, now=stamp + delay)
    out = gate.output(stamp + delay + later)
    age = (stamp + delay + later) - stamp
    assert out.is_neutral == (age > timeout)
    if not out.is_neutral:
        assert out.command.as_tuple() == (0.2, -0.3, 0.4, -0.5)


def test_gate_bad_command_withdraws_the_good_one():
    gate = CommandGate(timeout_s=0.3)
    gate.submit(0.5, 0, 0, 0, stamp=1.0, now=1.0)
    reason = gate.submit(math.nan, 0, 0, 0, stamp=1.05, now=1.05)
    assert reason is not None and "surge" in reason
    assert gate.output(1.1).is_neutral and gate.rejected == 1
    assert "future" in gate.submit(0.1, 0, 0, 0, stamp=5.0, now=1.1)
    assert "stamp" in gate.submit(0.1, 0, 0, 0, stamp=math.inf, now=1.1)


def test_gate_older_command_does_not_replace_newer():
    gate = CommandGate(timeout_s=0.3)
    gate.submit(0.5, 0, 0, 0, stamp=2.0, now=2.0)
    gate.submit(-0.5, 0, 0, 0, stamp=1.9, now=2.01)
    assert gate.output(2.05).command.surge == 0.5


def test_gate_after_link_recovery_needs_a_fresh_command():
    gate = CommandGate(timeout_s=0.3)
    gate.submit(0.5, 0, 0, 0, stamp=1.0, now=1.0)
    gate.require_fresh_after(1.1)
    assert gate.output(1.15).is_neutral
    gate.submit(0.6, 0, 0, 0, stamp=1.05, now=1.2)  # made before the recovery
    assert gate.output(1.2).reason == "command predates link recovery"
    gate.submit(0.4, 0, 0, 0, stamp=1.2, now=1.2)
    assert gate.output(1.25).command.surge == 0.4


def test_signing_key_file_formats(tmp_path: Path):
    hex_file = tmp_path / "key.hex"
    hex_file.write_text("ab" * 32 + "\n")
    assert load_signing_key(hex_file) == bytes([0xAB]) * 32
    raw_file = tmp_path / "key.bin"
    raw_file.write_bytes(bytes(range(32)))
    assert load_signing_key(raw_file) == bytes(range(32))
    bad = tmp_path / "short.key"
    bad.write_text("abcd")
    with pytest.raises(SigningKeyError, match="short.key"):
        load_signing_key(bad)
    with pytest.raises(SigningKeyError, match="missing.key"):
        load_signing_key(tmp_path / "missing.key")


def _heartbeat_bytes(codec: MavlinkCodec, armed: bool) -> bytes:
    message = codec.mav.heartbeat_encode(12, 3, 1 | (128 if armed else 0), 19, 4)
    return codec.pack(message)


def test_codec_counts_garbage_and_keeps_parsing():
    sender, receiver = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    junk = bytes([0xFD, 0x05, 0x00, 0x00, 0x01, 0x01, 0x01, 0, 0, 0, 1, 2, 3]) + b"\x00garbage\xfe"
    # A stray start byte can swallow the next frame (as on any MAVLink link); the stream
    # resynchronises after it.
    stream = junk + b"".join(_heartbeat_bytes(sender, armed=True) for _ in range(20))
    messages = receiver.parse(stream)
    assert receiver.counters.bad_data >= 1
    assert 5 <= len(messages) < 20 and {m.get_type() for m in messages} == {"HEARTBEAT"}
    decoded = decode_message(messages[-1], stamp=1.0)
    assert decoded.armed and decoded.mode == "MANUAL" and decoded.vehicle_type == 12


def test_codec_signing_accepts_right_key_rejects_wrong_and_unsigned():
    key, other = bytes(range(32)), bytes(range(1, 33))
    signed = MavlinkCodec(1, 1, key)
    wrong = MavlinkCodec(1, 1, other)
    unsigned = MavlinkCodec(1, 1)
    receiver = MavlinkCodec(255, 190, key)
    assert len(receiver.parse(_heartbeat_bytes(signed, False))) == 1
    assert receiver.parse(_heartbeat_bytes(wrong, False)) == []
    assert receiver.parse(_heartbeat_bytes(unsigned, False)) == []
    assert receiver.counters.bad_signature == 2 and receiver.counters.messages == 1


def test_depth_from_pressure_inverts_hydrostatics():
    # p = p0 + rho g d  ->  d
    press_hpa = (101325.0 + 1025.0 * 9.80665 * 4.2) / 100.0
    assert depth_from_pressure(press_hpa, 101325.0, 1025.0) == pytest.approx(4.2, abs=1e-9)


def test_thrusters_follow_the_vectored_frame():
    assert thruster_pwm((1.0, 0, 0, 0), armed=False)[:6] == (1500,) * 6
    forward = thruster_pwm((0.5, 0, 0, 0), armed=True)
    assert forward[:4] == (1300, 1300, 1700, 1700) and forward[4:6] == (1500, 1500)
    down = thruster_pwm((0, 0, 0.5, 0), armed=True)
    assert down[4:6] == (1700, 1700) and down[:4] == (1500,) * 4
    for pwm in thruster_pwm((1.0, 1.0, -1.0, 1.0), armed=True)[:6]:
        assert 1100 <= pwm <= 1900


@pytest.mark.parametrize(
    "url, problem",
    [
        ("nonsense", "SCHEME:HOST:PORT"),
        ("tcp:127.0.0.1:notaport", "not an integer"),
        ("udpin:127.0.0.1:70000", "outside 0..65535"),
        ("/dev/ttyACM0:12345", "baud rate 12345"),
        ("serial:ttyACM0", "starts with /dev/"),
        ("tcp::5760", "empty host"),
    ],
)
def test_connection_strings_are_checked(url, problem):
    from drivers.mavlink_transport import TransportError, parse_endpoint

    with pytest.raises(TransportError, match=problem):
        parse_endpoint(url)


def test_driver_settings_validate_file_and_values(tmp_path: Path):
    from drivers.mavlink_driver import DriverSettings, load_driver_settings
    from shield.plant.config_io import ConfigError, repo_config_path

    settings = load_driver_settings()
    assert settings.deadman_timeout_s == 0.21 and settings.heartbeat_rate_hz == 1.0
    text = repo_config_path("driver.toml").read_text()
    bad = tmp_path / "driver.toml"
    bad.write_text(text.replace("deadman_timeout_s = 0.21", "deadman_timeout_s = 9.0"))
    with pytest.raises(ConfigError, match=r"driver.toml: key 'driver.deadman_timeout_s'"):
        load_driver_settings(bad)
    with pytest.raises(ValueError, match="backend"):
        DriverSettings(backend="ros")


def test_driver_over_a_serial_port(tmp_path: Path):
    """The driver on a pseudo-terminal; the test plays the autopilot on the other end."""
    import contextlib
    import os
    import time

    from drivers.mavlink_driver import DriverSettings, make_driver

    master, slave = os.openpty()
    path = os.ttyname(slave)
    vehicle = MavlinkCodec(1, 1)
    try:
        settings = DriverSettings(connection=f"{path}:57600", control_rate_hz=50.0)
        with make_driver(settings) as driver:
            os.set_blocking(master, False)
            parser = vehicle.parser()
            seen = []
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and not any(
                m.get_type() == "MANUAL_CONTROL" and m.x == 300 for m in seen
            ):
                os.write(master, _heartbeat_bytes(vehicle, armed=True))
                if driver.link_up:
                    driver.submit_command(0.3, 0.0, 0.0, 0.0)
                time.sleep(0.05)
                with contextlib.suppress(BlockingIOError):
                    seen.extend(parser.parse(os.read(master, 65536)))
            kinds = {m.get_type() for m in seen}
            assert {"HEARTBEAT", "MANUAL_CONTROL"} <= kinds
            assert all(m.get_srcSystem() == 255 for m in seen)
            assert any(m.get_type() == "MANUAL_CONTROL" and m.x == 300 for m in seen)
            assert driver.telemetry().heartbeat.armed
    finally:
        os.close(master)
        os.close(slave)
