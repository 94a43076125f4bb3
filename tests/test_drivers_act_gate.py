"""Scheduled actuation in the driver's gate (drivers/command_gate.py): pure logic over `now`.

A command with apply_at is held and acts exactly from apply_at (the previous one until
then), the dead-man counts from apply_at, and a late, far-ahead or non-finite schedule is
rejected (neutral, reason recorded).
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.command_gate import CommandGate, ScheduleSettings, load_schedule_settings
from drivers.manual_control import NEUTRAL_COMMAND
from shield.plant.config_io import ConfigError

SCHEDULE = ScheduleSettings(late_tolerance_s=0.003, max_ahead_s=0.5)


def _gate(timeout: float = 0.3) -> CommandGate:
    return CommandGate(timeout_s=timeout, schedule=SCHEDULE)


def test_a_scheduled_command_acts_at_apply_at_and_not_before() -> None:
    gate = _gate()
    assert gate.submit(0.2, 0, 0, 0, stamp=10.0, now=10.0) is None  # at once
    assert gate.submit(-0.4, 0, 0, 0, stamp=10.1, now=10.12, apply_at=10.19) is None
    assert gate.next_due() == pytest.approx(10.19)
    # until its instant the previous command acts
    assert gate.output(10.15).command.surge == 0.2
    assert gate.output(math.nextafter(10.19, 0.0)).command.surge == 0.2
    assert gate.output(10.19).command.surge == -0.4
    assert gate.next_due() is None


def test_the_dead_man_counts_from_apply_at() -> None:
    gate = _gate(timeout=0.3)
    gate.submit(0.5, 0, 0, 0, stamp=1.0, now=1.01, apply_at=1.09)
    assert gate.output(1.09 + 0.299).reason == "fresh"  # 0.389 s after its stamp: still fresh
    stale = gate.output(1.09 + 0.301)
    assert stale.is_neutral and "stale" in stale.reason and stale.age_s == pytest.approx(0.301)


def test_a_late_command_is_rejected_and_the_gate_goes_neutral() -> None:
    gate = _gate()
    gate.submit(0.3, 0, 0, 0, stamp=5.0, now=5.0)
    reason = gate.submit(0.6, 0, 0, 0, stamp=5.0, now=5.095, apply_at=5.09)
    assert reason is not None and "late" in reason and "0.005" in reason
    out = gate.output(5.1)
    assert out.is_neutral and out.command == NEUTRAL_COMMAND
    assert gate.late == 1 and gate.rejected == 1 and "late" in gate.last_rejection


def test_a_command_within_the_late_tolerance_acts_at_once() -> None:
    gate = _gate()
    assert gate.submit(0.6, 0, 0, 0, stamp=5.0, now=5.092, apply_at=5.09) is None
    assert gate.output(5.092).command.surge == 0.6
    assert gate.next_due() is None


@pytest.mark.parametrize(
    "apply_at, words",
    [
        (1.0 + 0.51, "implausibly far"),
        (math.nan, "finite"),
        (math.inf, "finite"),
        (0.5, "before its stamp"),
        (True, "number"),
    ],
)
def test_a_bad_schedule_is_rejected_and_withdraws_the_held_command(apply_at, words) -> None:
    gate = _gate()
    gate.submit(0.3, 0, 0, 0, stamp=0.99, now=0.99)
    gate.submit(0.4, 0, 0, 0, stamp=0.99, now=0.995, apply_at=1.05)  # scheduled, pending
    reason = gate.submit(0.1, 0, 0, 0, stamp=1.0, now=1.0, apply_at=apply_at)
    assert reason is not None and "apply_at" in reason and words in reason
    # neutral from then on: neither the held nor the scheduled command acts
    assert gate.output(1.0).is_neutral and gate.output(1.06).is_neutral
    assert gate.next_due() is None


def test_a_newer_command_supersedes_what_was_scheduled_after_its_instant() -> None:
    gate = _gate()
    gate.submit(0.1, 0, 0, 0, stamp=1.0, now=1.0, apply_at=1.2)
    gate.submit(0.2, 0, 0, 0, stamp=1.05, now=1.05, apply_at=1.15)
    assert gate.output(1.16).command.surge == 0.2
    assert gate.output(1.25).command.surge == 0.2  # the one due at 1.2 was replaced


def test_several_scheduled_commands_act_in_turn() -> None:
    """A latency longer than the control period: two commands wait at once."""
    gate = _gate()
    gate.submit(0.1, 0, 0, 0, stamp=1.0, now=1.0, apply_at=1.25)
    gate.submit(0.2, 0, 0, 0, stamp=1.1, now=1.1, apply_at=1.35)
    assert gate.output(1.2).reason == "no command"
    assert gate.output(1.3).command.surge == 0.1
    assert gate.output(1.36).command.surge == 0.2


@settings(max_examples=300, deadline=None)
@given(
    delay=st.floats(0.0, 0.3),
    ahead=st.floats(0.0, 0.45),
    later=st.floats(-0.3, 0.6),
)
def test_a_scheduled_command_acts_exactly_over_its_window(delay, ahead, later) -> None:
    """Taken iff it arrives by apply_at + tolerance; then it acts exactly for t in
    [apply_at, apply_at + timeout] and the previous command before."""
    gate = _gate(timeout=0.3)
    gate.submit(0.7, 0, 0, 0, stamp=0.9, now=0.9)
    stamp = 1.0
    apply_at = stamp + ahead
    arrival = stamp + delay
    reason = gate.submit(-0.3, 0.1, 0, 0, stamp=stamp, now=arrival, apply_at=apply_at)
    taken = arrival <= apply_at + SCHEDULE.late_tolerance_s
    assert (reason is None) == taken
    t = max(arrival, apply_at + later)
    out = gate.output(t)
    if not taken:
        assert out.is_neutral
    elif t >= apply_at:
        assert (out.command.surge == -0.3) == (t - apply_at <= 0.3)
        assert out.is_neutral == (t - apply_at > 0.3)
    else:  # before its instant: the previous command (fresh until 0.3 s after its stamp)
        assert out.command.surge == (0.7 if t - 0.9 <= 0.3 else 0.0)


def test_schedule_settings_from_the_driver_config(tmp_path) -> None:
    shipped = load_schedule_settings()
    assert 0.0 < shipped.late_tolerance_s <= 0.01 and shipped.max_ahead_s >= 0.1
    bad = tmp_path / "driver.toml"
    bad.write_text("[schedule]\nlate_tolerance_s = 0.2\n")
    with pytest.raises(ConfigError, match="schedule.late_tolerance_s"):
        load_schedule_settings(bad)
    bad.write_text("[schedule]\nmax_ahed_s = 0.2\n")
    with pytest.raises(ConfigError, match="schedule.max_ahed_s"):
        load_schedule_settings(bad)
    bad.write_text("[driver]\n")
    assert load_schedule_settings(bad) == ScheduleSettings()


class _RecordingDriver:
    """DriverCore with a fake link: records (time, command) of every MANUAL_CONTROL."""

    def __new__(cls):
        from drivers.driver_core import DriverCore
        from drivers.mavlink_driver import DriverSettings

        class Recording(DriverCore):
            def __init__(self) -> None:
                super().__init__(DriverSettings(control_rate_hz=1.0))
                self.sent: list[tuple[float, float]] = []
                self.lock = threading.Lock()

            def _can_send(self) -> bool:
                return True

            def _send_manual_control(self, now: float) -> None:
                output = self.gate.output(max(now, time.monotonic()))
                with self.lock:
                    self.sent.append((time.monotonic(), output.command.surge))

        return Recording()


def test_the_driver_sends_a_manual_control_at_the_scheduled_instant() -> None:
    """No periodic tick runs here (1 Hz, not started): only the schedule timer can send the
    new command, and it must do so at apply_at, not before."""
    driver = _RecordingDriver()
    now = time.monotonic()
    driver.submit_command(0.2, 0, 0, 0, stamp=now)
    apply_at = now + 0.06
    assert driver.submit_command(-0.5, 0, 0, 0, stamp=now, apply_at=apply_at) is None
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        with driver.lock:
            if any(surge == -0.5 for _, surge in driver.sent):
                break
        time.sleep(0.005)
    with driver.lock:
        sent = list(driver.sent)
    first_new = next(t for t, surge in sent if surge == -0.5)
    assert first_new >= apply_at
    assert first_new - apply_at < 0.5  # generous: a shared, loaded machine
    assert all(surge == 0.2 for t, surge in sent if t < apply_at)
    stats = driver.stats()
    assert stats["scheduled_sends"] == 1 and 0.0 <= stats["schedule_max_late_s"] < 0.5


def test_command_apply_at_round_trips_defaults_to_at_once_and_refuses_non_finite() -> None:
    from bus.codec import CodecError, decode, encode
    from bus.messages import Command
    from bus.schema import json_schema

    sent = Command.from_values([0.1, 0.0, 0.0, 0.0], stamp=3.0, seq=1, source="shield",
                               apply_at=3.09)  # fmt: skip
    assert decode(encode(sent), Command).apply_at == 3.09
    old = (b'{"type":"Command","v":1,"stamp":3.0,"seq":1,"surge":0.1,"sway":0.0,'
           b'"heave":0.0,"yaw":0.0,"source":"shield"}')  # fmt: skip
    assert decode(old, Command).apply_at is None  # a payload without it: at once
    for bad in (b"NaN", b"Infinity", b'"soon"', b"-1.0"):
        payload = encode(sent).replace(b"3.09", bad)
        with pytest.raises(CodecError) as err:
            decode(payload, Command)
        assert "apply_at" in str(err.value) or err.value.reason == "non_finite"
    schema = json_schema(Command)["properties"]["apply_at"]
    assert {"type": "null"} in schema["anyOf"]
    assert "apply_at" not in json_schema(Command)["required"]


def test_the_driver_s_proof_jitter_is_the_shield_s_and_covers_the_late_tolerance(tmp_path) -> None:
    import pytest

    from bus.config import ConfigError
    from drivers.command_gate import ScheduleSettings, load_schedule_settings
    from shield.runtime.settings import load_shield_settings

    shipped = load_schedule_settings()
    assert shipped.proof_jitter_s == load_shield_settings().switch_jitter_s
    assert shipped.late_tolerance_s <= shipped.proof_jitter_s
    with pytest.raises(ValueError, match="exceeds proof_jitter_s"):
        ScheduleSettings(late_tolerance_s=0.02, proof_jitter_s=0.01)
    bad = tmp_path / "driver.toml"
    bad.write_text("[schedule]\nlate_tolerance_s = 0.02\nproof_jitter_s = 0.01\n")
    with pytest.raises((ConfigError, ValueError), match="schedule.late_tolerance_s"):
        load_schedule_settings(bad)
