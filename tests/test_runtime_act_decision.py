"""The shield under scheduled actuation: apply_at on what it sends, held plans only, and a
plan continued across its scheduled switch stays inside its proof when switches jitter."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from bus.messages import Command, StateEstimate
from drivers.mavlink_driver import load_driver_settings
from shield.plant.config_io import ConfigError
from shield.plant.simulate import MATH_OPS, rk4_period
from shield.reach.network import random_network
from shield.runtime.decision import DecisionInput, Shield
from shield.runtime.settings import load_shield_settings

HALF = np.array([0.02, 0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01])
FAR = [-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
WIDE = np.array([1.9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])  # reaches the walls: nothing verifies
L, D = 0.09, 0.01


def _settings(**changes):
    base = dataclasses.replace(
        load_shield_settings(),
        horizon_steps=3,
        deadline_ms=1e6,
        observation_noise=(0.005,) * 8,
        actuation_latency_s=L,
        switch_jitter_s=D,
        correlated_start=False,  # the B* start boxes (correlated starts: test_runtime_act2_*)
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def policy():
    return random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)


def _inputs(mean, now, half=HALF, proposal=(0.3, 0.0, 0.0, 0.0)) -> DecisionInput:
    estimate = StateEstimate.around(mean, half, stamp=now, seq=1)
    command = Command.from_values(np.asarray(proposal), stamp=now, seq=2, source="policy")
    return DecisionInput(estimate, command, now)


def test_verified_commands_are_scheduled_and_fail_closed_neutral_acts_at_once(policy) -> None:
    shield = Shield(_settings(), network=policy)
    shield.assume_acting(np.zeros(4))
    now = time.monotonic()
    approved = shield.decide(_inputs(FAR, now))
    assert approved.verdict == "approve" and approved.verified
    assert approved.sent.apply_at == pytest.approx(now + L)
    last = shield.schedule.entries[-1]
    assert (last.switch_lo, last.switch_hi) == pytest.approx((now + L - D, now + L + D))
    # under scheduled actuation only held plans are committed
    assert shield._plans and all(p.kind == "held" for p in shield._plans)
    stale = shield.decide(DecisionInput(None, None, now + 0.1))
    assert stale.verdict == "fail_closed" and stale.sent.apply_at is None
    assert shield.schedule.entries[-1].switch_lo == pytest.approx(now + 0.1)


def test_an_overrun_is_sent_at_once(policy) -> None:
    shield = Shield(_settings(deadline_ms=1e-6), network=policy)
    shield.assume_acting(np.zeros(4))
    now = time.monotonic()
    late = shield.decide(_inputs(FAR, now))
    assert "deadline overrun" in late.reason and late.sent.apply_at is None


def _plan_trajectory_inside(shield, plan, lower, upper, x0, previous, proposal, tail, t0, rng):
    """Simulate from x0 at t0 (the estimate's stamp): `previous` until a + e0, `proposal`
    until a + T + e1, then `tail` held for the plan's length; every state of each step must
    lie in that step's proof box (step 1 from the real switch s0, step j >= 2 from s1 on)."""
    period = shield.settings.control_period_s
    a = t0 + L
    e0, e1 = rng.uniform(-D, D, 2)
    x = np.array(rk4_period(list(x0), list(previous), shield.params, a + e0 - t0, 20, MATH_OPS))
    boxes = [(lower[0], upper[0], proposal, period + e1 - e0)]
    boxes += [(lower[j], upper[j], tail, period) for j in range(1, len(lower))]
    for lo, hi, command, span in boxes:
        states = []
        x = np.array(rk4_period(list(x), list(command), shield.params, span, 20, MATH_OPS,
                                on_substep=states.append))  # fmt: skip
        for s in states:
            assert np.all(np.asarray(s) >= lo - 1e-12) and np.all(np.asarray(s) <= hi + 1e-12)


def test_a_backup_plan_is_continued_across_its_switch_and_stays_inside_its_proof(policy):
    """Approve the proposal with a held backup (proposal, then back_off held): with nothing
    provable afterwards, the plan goes on, switching to back_off at its scheduled instant,
    for proven - 2 periods (one fewer than at zero jitter), then neutral. Trajectories whose
    switches jitter within +- d stay inside the plan's proof, step by step."""
    shield = Shield(_settings(plan_steps=6), network=policy)
    shield.assume_acting(np.zeros(4))
    now = 100.0
    first = shield.decide(_inputs(FAR, now))
    assert first.verdict == "approve"
    plan = shield._plans[0]
    assert plan.kind == "held" and plan.name != "policy"
    lower, upper, tail = plan.lower.copy(), plan.upper.copy(), plan.command.copy()
    proven = plan.total_steps
    assert plan.steps_left == proven - 2
    rng = np.random.default_rng(4)
    proposal = np.array([0.3, 0.0, 0.0, 0.0])
    for _ in range(40):
        x0 = rng.uniform(np.asarray(FAR) - HALF, np.asarray(FAR) + HALF)
        _plan_trajectory_inside(shield, plan, lower, upper, x0, np.zeros(4), proposal, tail,
                                now, rng)  # fmt: skip
    sent = []
    for k in range(1, proven):
        t = now + 0.1 * k
        decision = shield.decide(_inputs(FAR, t, half=WIDE))
        sent.append((decision.fallback, decision.sent.as_tuple(), decision.sent.apply_at))
    for fallback, command, apply_at in sent[: proven - 2]:
        assert fallback.startswith("plan:") and command == pytest.approx(tuple(tail))
        assert apply_at is not None  # continued on the schedule
    assert sent[proven - 2][0] == "neutral_unverified"


def test_the_start_box_is_wider_than_the_estimate_by_the_latency(policy) -> None:
    """What latency costs: the shield verifies from the state at now + L, not the estimate."""
    shield = Shield(_settings(), network=policy)
    shield.assume_acting(np.zeros(4))
    inp = _inputs(FAR, 5.0)
    rows = []
    from shield.runtime import candidates

    original = candidates.verify_group

    def spy(shield_, network, noise, feedback, group, lo, hi, starts=None, *rest):
        rows.extend(starts or [])
        return original(shield_, network, noise, feedback, group, lo, hi, starts, *rest)

    candidates.verify_group = spy
    try:
        shield.decide(inp)
    finally:
        candidates.verify_group = original
    own = [s for s in rows if s.step1_lo is None and s.lo is not None]
    assert own
    for start in own:
        width = start.hi - start.lo
        assert np.all(width[:4] >= 2 * HALF[:4] - 1e-12)  # positions: never narrower
        assert width[0] > 2 * HALF[0] + 0.09 * 2 * HALF[4] * 0.5  # x grew with the u spread


def test_latency_settings_are_validated(tmp_path) -> None:
    path = load_shield_settings.__globals__["repo_config_path"]("shield.toml")
    text = path.read_text()
    bad = tmp_path / "shield.toml"
    for shipped in ("actuation_latency_s = 0.0\n", "actuation_latency_s = 0.09\n"):
        text = text.replace(shipped, "actuation_latency_s = 0.05\n")
    bad.write_text(text)
    with pytest.raises(ConfigError, match="timing.actuation_latency_s"):
        load_shield_settings(bad)
    bad.write_text(text.replace("switch_jitter_s = 0.01", "switch_jitter_s = 0.06"))
    with pytest.raises(ConfigError, match="timing.switch_jitter_s"):
        load_shield_settings(bad)
    # the shield may assume the driver's dead-man fires no later than it really does
    shield, driver = load_shield_settings(), load_driver_settings()
    assert shield.deadman_timeout_s <= driver.deadman_timeout_s
    from drivers.command_gate import load_schedule_settings

    assert load_schedule_settings().late_tolerance_s < shield.switch_jitter_s
