"""drivers.deadman_hold.DeadmanHold: depth hold when approved commands stop, and back."""

from __future__ import annotations

from drivers.deadman_hold import DeadmanHold

STALE = "stale command (0.412 s old)"


def test_a_stale_command_asks_for_depth_hold_once_and_fresh_commands_ask_the_mode_back() -> None:
    hold = DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", None) is None  # fresh commands: nothing to do
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    assert hold.update(True, "MANUAL", STALE) is None  # asked already, mode not reported yet
    assert hold.update(True, "ALT_HOLD", STALE) is None
    assert hold.update(True, "ALT_HOLD", None) == "MANUAL"
    assert hold.update(True, "ALT_HOLD", None) is None  # asked back once


def test_no_mode_change_before_any_command_for_a_rejection_or_when_disarmed() -> None:
    hold = DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", "no command") is None
    assert hold.update(True, "MANUAL", "command predates link recovery") is None
    assert hold.update(False, "MANUAL", STALE) is None
    assert hold.update(True, None, STALE) is None  # no heartbeat yet


def test_an_operator_s_own_mode_is_left_alone() -> None:
    hold = DeadmanHold("ALT_HOLD")
    assert hold.update(True, "POSHOLD", STALE) is None  # not a pass-through mode
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    assert hold.update(True, "SURFACE", STALE) is None  # the operator took over
    assert hold.update(True, "SURFACE", None) is None  # and keeps it when commands resume


def test_a_refused_request_is_tried_again_and_an_empty_mode_never_acts() -> None:
    hold = DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    hold.request_failed("ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    off = DeadmanHold("")
    assert off.update(True, "MANUAL", STALE) is None


def test_the_gate_names_the_instant_its_command_goes_stale_and_is_neutral_just_after() -> None:
    from drivers.command_gate import CommandGate

    gate = CommandGate(timeout_s=0.3)
    assert gate.stale_at(10.0) is None  # nothing held
    assert gate.submit(0.5, 0.0, 0.0, 0.0, stamp=10.0, now=10.0) is None
    stale = gate.stale_at(10.05)
    assert stale is not None and 10.3 < stale <= 10.302
    assert gate.output(stale - 0.002).reason == "fresh"
    assert gate.output(stale).is_neutral  # the timer's send at that instant is the neutral
    assert gate.stale_at(stale + 1e-6) is None  # passed: no timer loops on it


def test_the_driver_sends_the_dead_man_neutral_at_the_timeout_not_at_its_next_tick() -> None:
    import time

    from drivers.driver_core import DriverCore
    from drivers.mavlink_driver import DriverSettings

    sends: list[tuple[float, bool]] = []

    class _Recorder(DriverCore):
        def _can_send(self) -> bool:
            return True

        def _send_manual_control(self, now: float) -> None:
            sends.append((now, self.gate.output(now).is_neutral))

    core = _Recorder(DriverSettings(connection="udpout:127.0.0.1:9", deadman_timeout_s=0.1))
    stamp = time.monotonic()
    assert core.submit_command(0.4, 0.0, 0.0, 0.0, stamp=stamp) is None
    time.sleep(0.25)  # no periodic loop runs here: only the timer can send the neutral
    neutral = [t for t, is_neutral in sends if is_neutral]
    assert neutral, sends
    assert 0.1 < neutral[0] - stamp < 0.2


def test_the_hold_mode_is_kept_as_the_name_heartbeats_report_and_an_unknown_one_is_refused() -> (
    None
):
    import pytest

    for spelling in ("alt_hold", 2):
        hold = DeadmanHold(spelling)
        assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
        assert hold.update(True, "ALT_HOLD", None) == "MANUAL"  # released: names compare
    with pytest.raises(ValueError, match="BOGUS"):
        DeadmanHold("BOGUS")


def test_a_run_of_unverified_neutral_longer_than_the_hold_time_is_a_hold_trigger() -> None:
    from bus.messages import UNVERIFIED_NEUTRAL_SOURCE
    from drivers.deadman_hold import UnverifiedNeutralWatch

    watch = UnverifiedNeutralWatch(hold_after_s=0.3)
    assert watch.reason(5.0) is None  # nothing seen yet
    watch.observe(UNVERIFIED_NEUTRAL_SOURCE, 10.0)
    watch.observe(UNVERIFIED_NEUTRAL_SOURCE, 10.1)  # the run keeps its first stamp
    assert watch.reason(10.29) is None
    reason = watch.reason(10.31)
    assert reason is not None
    hold = DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", reason) == "ALT_HOLD"
    assert hold.update(True, "ALT_HOLD", watch.reason(10.5)) is None  # still holding
    watch.observe("shield", 10.6)  # a verified command ends the run ...
    assert watch.reason(11.0) is None
    assert hold.update(True, "ALT_HOLD", watch.reason(11.0)) == "MANUAL"  # ... and the hold
    watch.observe("fallback:back_off", 11.1)  # a verified fallback is not unverified neutral
    assert watch.reason(12.0) is None


def test_the_watch_refuses_a_bad_hold_time() -> None:
    import pytest

    from drivers.deadman_hold import UnverifiedNeutralWatch

    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="hold_after_s"):
            UnverifiedNeutralWatch(hold_after_s=bad)


def test_the_shield_s_fail_closed_command_carries_the_source_the_driver_watches_for() -> None:
    import time

    import numpy as np

    from bus.messages import UNVERIFIED_NEUTRAL_SOURCE, Command
    from shield.reach.network import random_network
    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    network = random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)
    shield = Shield(load_shield_settings(), network=network)
    now = time.monotonic()
    proposal = Command.from_values(np.full(4, 0.5), stamp=now, seq=1, source="policy")
    decision = shield.decide(DecisionInput(None, proposal, now))  # no estimate: fail closed
    assert decision.verdict == "fail_closed"
    assert decision.sent.source == UNVERIFIED_NEUTRAL_SOURCE


def test_perception_models_the_command_as_unknown_outside_pass_through_modes() -> None:
    import dataclasses

    from bus.messages import Command, Telemetry
    from bus.pubsub import Received
    from perception.node import AppliedCommands, model_command

    applied = AppliedCommands()
    command = Command.from_values((0.4, 0.0, 0.1, 0.0), stamp=1.0, seq=1, source="shield")
    applied.observe(Received(message=command, key="shield/command", received=1.0))
    manual = Telemetry(stamp=1.0, seq=1, connected=True, armed=True, mode="MANUAL")
    assert model_command(applied, 1.05, manual) == command.as_tuple()
    assert model_command(applied, 1.05, None) == command.as_tuple()  # no telemetry: as before
    for other in (dataclasses.replace(manual, mode="ALT_HOLD"),
                  dataclasses.replace(manual, mode="UNKNOWN"),
                  dataclasses.replace(manual, armed=False),
                  dataclasses.replace(manual, holding=True)):  # fmt: skip
        assert model_command(applied, 1.05, other) is None


class _FakeDriver:
    """set_mode records whether the node's holding flag was set when the request went out."""

    def __init__(self, holding, fail: bool = False) -> None:
        from drivers.command_gate import CommandGate

        self.holding, self.fail, self.requests = holding, fail, []
        self.gate = CommandGate(timeout_s=0.3)

    def set_mode(self, name: str) -> None:
        from drivers.mavlink_driver import DriverError

        self.requests.append((name, self.holding.is_set()))
        if self.fail:
            raise DriverError(f"{name} refused")


def test_the_hold_is_announced_before_it_is_asked_for_and_ends_only_once_acknowledged() -> None:
    import threading

    from drivers.node import _request_mode

    holding = threading.Event()
    driver, hold = _FakeDriver(holding), DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    _request_mode(driver, hold, "ALT_HOLD", holding, 0.001, {})
    assert driver.requests == [("ALT_HOLD", True)] and holding.is_set()
    assert driver.gate.submit(0.5, 0.0, 0.0, 0.0, stamp=10.0, now=10.0) is None
    assert hold.update(True, "ALT_HOLD", None) == "MANUAL"
    _request_mode(driver, hold, "MANUAL", holding, 0.001, {})
    assert driver.requests[-1] == ("MANUAL", True)  # still flagged while the request is out
    assert not holding.is_set()
    # commands decided before the way back was acknowledged are not forwarded
    assert driver.gate.output(10.01).is_neutral


def test_a_refused_hold_clears_the_flag_and_a_refused_way_back_is_asked_again() -> None:
    import threading

    from drivers.node import _request_mode

    holding = threading.Event()
    driver, hold = _FakeDriver(holding, fail=True), DeadmanHold("ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    _request_mode(driver, hold, "ALT_HOLD", holding, 0.0, {})
    assert not holding.is_set()  # not held: the heartbeat's mode says if it was all the same
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"  # tried again
    driver.fail = False
    _request_mode(driver, hold, "ALT_HOLD", holding, 0.0, {})
    assert hold.update(True, "ALT_HOLD", None) == "MANUAL"
    driver.fail = True
    _request_mode(driver, hold, "MANUAL", holding, 0.0, {})
    assert holding.is_set()  # the way back failed: still holding ...
    assert hold.update(True, "ALT_HOLD", None) == "MANUAL"  # ... and asked again


def test_a_refused_position_hold_falls_back_to_depth_hold() -> None:
    import threading

    from drivers.node import _request_mode

    holding = threading.Event()
    driver, hold = _FakeDriver(holding, fail=True), DeadmanHold("POSHOLD", "ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "POSHOLD"
    _request_mode(driver, hold, "POSHOLD", holding, 0.0, {})  # no position source: refused
    assert hold.update(True, "MANUAL", STALE) == "ALT_HOLD"
    driver.fail = False
    _request_mode(driver, hold, "ALT_HOLD", holding, 0.0, {})
    assert driver.requests[-1] == ("ALT_HOLD", True) and holding.is_set()
    assert hold.update(True, "ALT_HOLD", None) == "MANUAL"


def test_the_way_back_is_asked_for_even_before_the_heartbeat_shows_the_hold() -> None:
    # ArduSub's HEARTBEAT comes at 1 Hz: a hold may have begun while it still says MANUAL.
    hold = DeadmanHold("POSHOLD", "ALT_HOLD")
    assert hold.update(True, "MANUAL", STALE) == "POSHOLD"
    assert hold.update(True, "MANUAL", None) == "MANUAL"  # not forgotten: asked back
    assert hold.left_mode is None
