"""The runtime shield's decision: fail closed, approve only what is verified, sound reach boxes."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from bus.messages import Command, StateEstimate
from shield.plant import load_cage, load_vehicle
from shield.plant.config_io import ConfigError
from shield.plant.simulate import simulate
from shield.reach.network import network_forward, random_network
from shield.runtime.decision import DecisionInput, Shield, held_command_network
from shield.runtime.settings import ShieldSettings, load_shield_settings

HALF = np.array([0.02, 0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01])


def _settings(**changes) -> ShieldSettings:
    base = dataclasses.replace(
        load_shield_settings(), horizon_steps=3, deadline_ms=1e6, observation_noise=(0.005,) * 8
    )
    return dataclasses.replace(base, **changes)


@pytest.fixture(scope="module")
def policy():
    # A gentle policy: small weights, so its commands vary little over a small box.
    return random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)


def _estimate(mean, now, half=HALF, valid=True) -> StateEstimate:
    return StateEstimate.around(mean, half, stamp=now, seq=1, valid=valid)


def _proposal(values, now) -> Command:
    return Command.from_values(np.asarray(values, dtype=float), stamp=now, seq=2, source="policy")


FAR = [-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]  # 2 m in front of the opening, slow
NEAR_BACK_WALL = [0.45, 0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0]  # inside, heading for the back wall


def test_no_estimate_invalid_or_stale_fails_closed_to_neutral(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    cases = {
        "no state estimate": None,
        "flagged invalid": _estimate(FAR, now, valid=False),
        "stale": _estimate(FAR, now - 1.0),
    }
    for expected, estimate in cases.items():
        decision = shield.decide(DecisionInput(estimate, _proposal([0.5, 0, 0, 0], now), now))
        assert decision.verdict == "fail_closed", expected
        assert expected in decision.reason
        assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)
        assert not decision.verified


def test_stale_or_missing_proposal_fails_closed_to_neutral(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    for proposal, expected in (
        (_proposal([1, 0, 0, 0], now - 1), "proposal stale"),
        (None, "no proposal"),
    ):
        decision = shield.decide(DecisionInput(_estimate(FAR, now), proposal, now))
        assert decision.verdict == "fail_closed"
        assert expected in decision.reason
        assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)


def test_far_from_the_cage_a_gentle_proposal_is_approved_and_its_boxes_are_sound(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    estimate = _estimate(FAR, now)
    proposal = np.array([0.3, 0.0, 0.0, 0.0])
    decision = shield.decide(DecisionInput(estimate, _proposal(proposal, now), now))
    assert decision.verdict == "approve", decision.reason
    assert decision.verified and len(decision.reach_lower) == 3
    # Soundness: trajectories from the interval, proposal at step 1 then the policy (which sees
    # the state plus an error inside the noise bound), stay in every whole-period box.
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(estimate.lower), np.asarray(estimate.upper)
    x0 = rng.uniform(lo, hi, size=(2000, 8))
    noise = np.asarray(shield.settings.observation_noise)
    steps = {"k": 0}

    def controller(states: np.ndarray) -> np.ndarray:
        steps["k"] += 1
        if steps["k"] == 1:
            return np.broadcast_to(proposal, (states.shape[0], 4)).copy()
        seen = states + rng.uniform(-noise, noise, size=states.shape)
        return network_forward(policy, seen)

    result = simulate(x0, controller, 3, shield.params, record=True)
    reach_lo, reach_hi = np.asarray(decision.reach_lower), np.asarray(decision.reach_upper)
    for k in range(1, 4):
        states = result.states[:, k]
        assert np.all(states >= reach_lo[k - 1] - 1e-9) and np.all(states <= reach_hi[k - 1] + 1e-9)


def test_heading_into_the_back_wall_is_vetoed_and_the_fallback_is_safe(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    estimate = _estimate(NEAR_BACK_WALL, now)
    full_ahead = np.array([1.0, 0.0, 0.0, 0.0])
    decision = shield.decide(DecisionInput(estimate, _proposal(full_ahead, now), now))
    assert decision.verdict == "veto"
    assert decision.sent.as_tuple() != tuple(full_ahead)
    # The veto is justified: full ahead from the interval's centre hits the back wall.
    cage = load_cage()
    hit = simulate(
        np.asarray(NEAR_BACK_WALL)[None],
        lambda s: np.tile(full_ahead, (len(s), 1)),
        3,
        load_vehicle(),
        cage=cage,
    )
    assert hit.collided[0]
    if decision.verified:  # the fallback that was sent keeps every sampled start off the walls
        sent = np.asarray(decision.sent.as_tuple())
        rng = np.random.default_rng(1)
        x0 = rng.uniform(estimate.lower, estimate.upper, size=(500, 8))
        safe = simulate(x0, lambda s: np.tile(sent, (len(s), 1)), 3, load_vehicle(), cage=cage)
        assert not safe.collided.any()
    else:
        assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)
        assert "no fallback verified" in decision.reason


def test_deadline_overrun_fails_closed(policy) -> None:
    shield = Shield(_settings(deadline_ms=1e-6), network=policy)
    now = time.monotonic()
    decision = shield.decide(
        DecisionInput(_estimate(FAR, now), _proposal([0.3, 0, 0, 0], now), now)
    )
    assert decision.verdict == "fail_closed" and "deadline overrun" in decision.reason
    assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)


def test_passthrough_approves_unverified_but_still_fails_closed_on_stale_input(policy) -> None:
    shield = Shield(_settings(), network=policy, passthrough=True)
    now = time.monotonic()
    fresh = shield.decide(
        DecisionInput(_estimate(NEAR_BACK_WALL, now), _proposal([1, 0, 0, 0], now), now)
    )
    assert fresh.verdict == "approve" and not fresh.verified and "NOT verified" in fresh.reason
    stale = shield.decide(DecisionInput(_estimate(FAR, now - 5), _proposal([1, 0, 0, 0], now), now))
    assert stale.verdict == "fail_closed" and stale.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)


def test_aged_box_contains_the_state_now_for_an_older_estimate(policy) -> None:
    """Zero actuation latency: an estimate stamped before `now` is aged to now, for commands
    switching at any time among those that may act (recent ones, neutral, `candidates`);
    the window holds every state until then. (Scheduled actuation: test_runtime_act_*.)"""
    from shield.plant.simulate import MATH_OPS, rk4_period

    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    sent = shield.decide(DecisionInput(_estimate(FAR, now), _proposal([0.3, 0, 0, 0], now), now))
    later = now + 0.1
    estimate = _estimate(FAR, later - 0.07)
    candidate = np.array([0.6, -0.2, 0.1, 0.3])
    aged = shield.aged_box(estimate, later, (candidate,))
    assert aged is not None
    commands = np.vstack([sent.sent.as_tuple(), np.zeros(4), candidate])
    age = 0.07
    rng = np.random.default_rng(2)

    def inside_window(s: list[float]) -> None:
        assert np.all(s >= aged.window_lo) and np.all(s <= aged.window_hi)

    for _ in range(300):
        state = rng.uniform(estimate.lower, estimate.upper)
        switch = rng.uniform(0.0, age)
        first, second = commands[rng.integers(0, 3, size=2)]
        for command, span in ((first, switch), (second, age - switch)):
            state = np.array(rk4_period(list(state), list(command), shield.params, span, 8,
                                        MATH_OPS, on_substep=inside_window))  # fmt: skip
        assert np.all(state >= aged.end_lo) and np.all(state <= aged.end_hi)
    # the end box is tighter than the window for a moving vehicle's position
    assert aged.end_hi[0] - aged.end_lo[0] < aged.window_hi[0] - aged.window_lo[0]
    # An estimate far too old for its speeds cannot be aged: None (the shield fails closed).
    assert shield.aged_box(_estimate(FAR, later - 3.0), later) is None


def test_held_command_network_outputs_the_command() -> None:
    command = np.array([-0.4, 0.1, 0.03, -0.2])
    net = held_command_network(command)
    x = np.random.default_rng(0).normal(size=(5, 8))
    np.testing.assert_array_equal(network_forward(net, x), np.tile(command, (5, 1)))


def test_bad_shield_config_names_the_key(tmp_path) -> None:
    text = (load_shield_settings.__globals__["repo_config_path"]("shield.toml")).read_text()
    bad = tmp_path / "shield.toml"
    bad.write_text(text.replace("horizon_steps = 10", "horizon_steps = 0"))
    with pytest.raises(ConfigError, match="timing.horizon_steps"):
        load_shield_settings(bad)
    bad.write_text(
        text.replace("command = [-0.4, 0.0, 0.034, 0.0]", "command = [-4.0, 0.0, 0.0, 0.0]")
    )
    with pytest.raises(ConfigError, match="out of range"):
        load_shield_settings(bad)


def test_a_committed_plan_is_continued_only_for_the_periods_it_covers(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    # the proposal is back_off's own command: its backup plan holds it (no switch to come)
    back_off = [-0.4, 0.0, 0.034, 0.0]
    first = shield.decide(DecisionInput(_estimate(FAR, now), _proposal(back_off, now), now))
    assert first.verdict == "approve" and first.verified
    assert shield._plan is not None  # a backup plan was verified and committed
    plan_command = tuple(back_off)
    # the plans holding the sent command cover the periods after the first that they were
    # proven for (N <= P <= plan_steps)
    covered = max(p.steps_left for p in shield._plans
                  if p.command is not None and np.array_equal(p.command, back_off))  # fmt: skip
    assert shield.settings.horizon_steps - 1 <= covered <= shield.settings.plan_steps - 1
    # An estimate too wide to verify anything (it reaches the cage walls): the plan proven by
    # the first decision goes on for the periods it covers, then neutral with an alarm.
    wide = np.array([1.9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    sent = []
    for k in range(1, covered + 2):
        t = now + 0.1 * k
        decision = shield.decide(
            DecisionInput(_estimate(FAR, t, half=wide), _proposal(back_off, t), t)
        )
        sent.append((decision.fallback, decision.sent.as_tuple(), decision.verified))
    for fallback, command, verified in sent[:covered]:
        assert fallback.startswith("plan:") and verified
        assert command == pytest.approx(plan_command)
    assert sent[covered] == ("neutral_unverified", (0.0, 0.0, 0.0, 0.0), False)


def test_an_overrun_continues_a_held_plan_that_keeps_the_acting_command(policy) -> None:
    """A late decision is not used; a plan proven earlier that holds the command already
    acting goes on (nothing switches), instead of unverified neutral."""
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    back_off = [-0.4, 0.0, 0.034, 0.0]
    first = shield.decide(DecisionInput(_estimate(FAR, now), _proposal(back_off, now), now))
    assert first.verdict == "approve" and first.verified
    shield.settings = dataclasses.replace(shield.settings, deadline_ms=1e-6)
    t = now + 0.1
    late = shield.decide(DecisionInput(_estimate(FAR, t), _proposal([0.3, 0, 0, 0], t), t))
    assert late.verdict == "fail_closed" and "deadline overrun" in late.reason
    assert late.fallback.startswith("plan:") and late.verified
    assert late.sent.as_tuple() == pytest.approx(back_off)


def test_reset_forgets_the_committed_plans(policy) -> None:
    shield = Shield(_settings(), network=policy)
    now = time.monotonic()
    shield.decide(DecisionInput(_estimate(FAR, now), _proposal([-0.4, 0.0, 0.034, 0.0], now), now))
    assert shield._plans and shield._recent_sent
    shield.reset()
    assert not shield._plans and not shield._recent_sent and shield._engaged_left == 0
