"""shield.runtime.vehicle_mode: no proof from an estimate taken while the vehicle was held."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bus.messages import UNVERIFIED_NEUTRAL_SOURCE, Command, StateEstimate, Telemetry
from shield.runtime.vehicle_mode import PASS_THROUGH_MODES, RESUME_SOURCE, VehicleModeGuard


def _telemetry(stamp: float, mode: str = "MANUAL", armed: bool = True, holding: bool = False):
    return Telemetry(stamp=stamp, seq=1, connected=True, armed=armed, mode=mode, holding=holding)


def test_the_pass_through_modes_are_the_driver_s() -> None:
    from drivers.telemetry import PASS_THROUGH_MODES as DRIVER_MODES

    assert PASS_THROUGH_MODES == DRIVER_MODES


def test_an_estimate_must_be_stamped_settle_s_after_the_last_report_of_a_hold() -> None:
    guard = VehicleModeGuard(settle_s=0.08)
    guard.observe(_telemetry(10.0))
    assert guard.problem(9.0) is None  # never held: nothing to wait for
    for reported, expected in (
        (_telemetry(10.1, holding=True), "dead-man"),
        (_telemetry(10.2, mode="ALT_HOLD"), "ALT_HOLD"),
        (_telemetry(10.3, armed=False), "disarmed"),
    ):
        guard.observe(reported)
        problem = guard.problem(reported.stamp + 0.079)
        assert problem is not None and expected in problem
        assert guard.problem(reported.stamp + 0.08) is None
    guard.observe(_telemetry(10.25, mode="ALT_HOLD"))  # an older report changes nothing
    assert guard.problem(10.38) is None
    guard.observe(_telemetry(10.5))  # back in MANUAL: the last hold still counts
    assert guard.problem(10.37) is not None


def test_a_bad_settle_time_is_refused() -> None:
    for bad in (-0.1, float("nan"), 6.0):
        with pytest.raises(ValueError, match="settle_s"):
            VehicleModeGuard(settle_s=bad)


def test_the_shield_sends_a_neutral_that_asks_the_driver_back_not_one_that_holds() -> None:
    from shield.reach.network import random_network
    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    shield = Shield(
        load_shield_settings(), network=random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)
    )
    now = time.monotonic()
    estimate = StateEstimate.around(
        [-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0], np.full(8, 0.01), stamp=now, seq=1
    )
    proposal = Command.from_values(np.zeros(4), stamp=now, seq=2, source="policy")
    decision = shield.decide(
        DecisionInput(estimate, proposal, now, vehicle_problem="vehicle in ALT_HOLD")
    )
    assert decision.verdict == "fail_closed" and "ALT_HOLD" in decision.reason
    assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0) and not decision.verified
    assert decision.sent.source == f"fallback:{RESUME_SOURCE}" != UNVERIFIED_NEUTRAL_SOURCE
    assert decision.sent.apply_at is None  # sent at once, like any unverified neutral
    # the same inputs without the problem are decided normally (verified or vetoed)
    after = shield.decide(DecisionInput(estimate, proposal, now + 0.1))
    assert after.verdict != "fail_closed"


def test_with_no_usable_proposal_the_shield_keeps_the_hold() -> None:
    from shield.reach.network import random_network
    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    shield = Shield(
        load_shield_settings(), network=random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)
    )
    now = time.monotonic()
    estimate = StateEstimate.around(
        [-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0], np.full(8, 0.01), stamp=now, seq=1
    )
    stale = Command.from_values(np.zeros(4), stamp=now - 1.0, seq=2, source="policy")
    decision = shield.decide(DecisionInput(estimate, stale, now, vehicle_problem="vehicle held"))
    assert decision.verdict == "fail_closed" and "proposal stale" in decision.reason
    assert decision.sent.source == UNVERIFIED_NEUTRAL_SOURCE  # the driver's hold trigger
