"""Feedback fallbacks (realign, align) and committed plans: design, config, soundness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import Command, StateEstimate
from shield.plant import load_vehicle
from shield.plant.config_io import ConfigError, repo_config_path
from shield.plant.simulate import simulate
from shield.reach.network import network_forward
from shield.runtime.decision import DecisionInput, Shield
from shield.runtime.feedback import design_lqr_feedback, feedback_command, feedback_network
from shield.runtime.plans import Plan
from shield.runtime.settings import load_shield_settings

NEAR_HALF = 0.5 * np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
ALIGNED_IN_FRONT = np.array([-0.6, 0.01, 0.0, 0.01, 0.15, 0.0, 0.0, 0.0])


def _fallback(name: str):
    return next(f for f in load_shield_settings().fallbacks if f.name == name)


def test_the_shipped_gains_are_the_documented_lqr_design() -> None:
    params, weights_r = load_vehicle(), [30, 10, 10, 30]
    gain, offset = design_lqr_feedback(
        params, [0.45, 0, 0, 0, 0, 0, 0, 0], [1, 20, 10, 20, 3, 3, 1, 1], weights_r
    )
    realign, align = _fallback("realign"), _fallback("align")
    np.testing.assert_allclose(np.asarray(realign.gain), gain, atol=6e-5)
    np.testing.assert_allclose(np.asarray(realign.offset), offset, atol=6e-5)
    # align: about the stand-off x_ref = -0.8 with a heavier x weight
    align_gain, align_offset = design_lqr_feedback(
        params, [-0.8, 0, 0, 0, 0, 0, 0, 0], [3, 20, 10, 20, 3, 3, 1, 1], weights_r
    )
    np.testing.assert_allclose(np.asarray(align.gain), align_gain, atol=6e-5)
    np.testing.assert_allclose(np.asarray(align.offset), align_offset, atol=6e-5)
    # the closed loop about the docked pose is stable (discrete-time poles inside |z| < 1)
    from shield.plant.dynamics import state_derivative
    from shield.plant.numpy_ops import PLANT_NUMPY_OPS

    x = np.array([0.45, 0, 0, 0, 0, 0, 0, 0.0])
    rng = np.random.default_rng(0)
    states = x + rng.uniform(-0.05, 0.05, size=(64, 8))
    run = simulate(states, lambda s: feedback_command(gain, offset, s), 150, params)
    assert np.abs(run.final_states - x).max() < 0.01
    assert np.all(np.isfinite(state_derivative(list(x), list(offset), params, PLANT_NUMPY_OPS)))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.01, 20.0))
def test_the_feedback_network_is_the_clipped_law(seed: int, spread: float) -> None:
    rng = np.random.default_rng(seed)
    gain, offset = rng.normal(size=(4, 8)), rng.normal(size=4)
    x = rng.normal(scale=spread, size=(50, 8))
    law = feedback_command(gain, offset, x)
    assert np.all(np.abs(law) <= 1.0)
    np.testing.assert_allclose(network_forward(feedback_network(gain, offset), x), law,
                               atol=1e-12 * (1 + np.abs(x).sum()))  # fmt: skip


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ('kind = "feedback"', 'kind = "pid"', r"fallback\[0\]\.kind"),
        ("  [0.0, 0.0, 0.0, -0.7872, 0.0, 0.0, 0.0, -0.1875],\n]", "]", r"fallback\[0\]\.gain"),
        ("[-0.1785, 0.0, 0.0, 0.0, -0.3721, 0.0, 0.0, 0.0]", "[-0.1785, 0.0]",
         r"fallback\[0\]\.gain\.0"),
        ("offset = [0.0803, 0.0, 0.0333, 0.0]", "offset = [0.0803, 0.0, 0.0333, nan]",
         r"fallback\[0\]\.offset\[3\]"),
        ('name = "align"', 'name = "realign"', "unique"),
        ("plan_steps = 10", "plan_steps = 5", "verification.plan_steps"),
        ("require_held_plan = true", "require_held_plan = 1", "verification.require_held_plan"),
        ("engaged_steps = 30", "engaged_steps = -1", "verification.engaged_steps"),
    ],
)  # fmt: skip
def test_bad_feedback_config_names_the_key(tmp_path, old: str, new: str, key: str) -> None:
    text = repo_config_path("shield.toml").read_text()
    assert old in text
    bad = tmp_path / "shield.toml"
    bad.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=key):
        load_shield_settings(bad)


def _shield(**changes) -> Shield:
    base = dataclasses.replace(load_shield_settings(), deadline_ms=1e9, horizon_steps=5,
                               plan_steps=8)  # fmt: skip
    return Shield(dataclasses.replace(base, **changes))


def test_realign_from_an_aligned_start_verifies_and_its_boxes_contain_the_closed_loop() -> None:
    shield = _shield()
    lo, hi = ALIGNED_IN_FRONT - NEAR_HALF, ALIGNED_IN_FRONT + NEAR_HALF
    rows = shield.verify_rows(lo, hi, None, ALIGNED_IN_FRONT)
    row, check = next((r, c) for r, c in rows if r.name == "realign" and r.role == "own")
    assert check.verified, check.reason
    assert check.proven_steps >= 5 and check.plan_lower.shape == (check.proven_steps, 8)
    realign = _fallback("realign")
    np.testing.assert_allclose(row.first, realign.command_for(ALIGNED_IN_FRONT))
    # Soundness: the first command exactly, then the law on state + an error inside its
    # noise bound; every sampled trajectory stays in the plan's whole-period boxes.
    rng = np.random.default_rng(3)
    x0 = rng.uniform(lo, hi, size=(3000, 8))
    noise = check.noise
    step = {"k": 0}

    def controller(states: np.ndarray) -> np.ndarray:
        step["k"] += 1
        if step["k"] == 1:
            return np.tile(row.first, (len(states), 1))
        seen = states + rng.choice([-1.0, 1.0], size=states.shape) * noise
        return realign.command_for(seen)

    run = simulate(x0, controller, check.proven_steps, shield.params, record=True)
    for k in range(1, check.proven_steps + 1):
        inside = (run.states[:, k] >= check.plan_lower[k - 1]) & (
            run.states[:, k] <= check.plan_upper[k - 1]
        )
        assert inside.all(), k


def test_a_feedback_plan_is_not_continued_when_the_estimate_is_wider_than_its_noise() -> None:
    boxes = np.zeros((4, 8))
    noise = np.full(8, 0.05)
    plan = Plan("realign", "feedback", boxes, boxes, 3, law=lambda x: 0.1 * x[:4], noise=noise)
    mean = np.full(8, 1.0)
    command, index = plan.next_command(mean, mean - 0.04, mean + 0.04)  # type: ignore[misc]
    assert index == 2 and command == pytest.approx(np.full(4, 0.1))
    refused = plan.next_command(mean, mean - 0.04, mean + 0.06)
    assert isinstance(refused, str) and "noise bound" in refused
    assert plan.steps_left == 2  # a refused step does not advance the plan
    # an interval exactly at the configured widths passes a law verified with NOISE_SLACK
    from shield.runtime.candidates import NOISE_SLACK

    widths = np.asarray(_fallback("realign").observation_noise)
    exact = Plan("realign", "feedback", boxes, boxes, 3, law=lambda x: x[:4],
                 noise=widths * (1.0 + NOISE_SLACK))  # fmt: skip
    centre = np.array([-0.61, 0.013, 0.2, 0.031, 0.17, -0.09, 0.01, 0.3])
    at_width = StateEstimate.around(centre, widths, stamp=0.0, seq=0)
    assert not isinstance(exact.peek(centre, np.asarray(at_width.lower),
                                     np.asarray(at_width.upper)), str)  # fmt: skip
    held = Plan("back_off", "held", boxes, boxes, 1, command=np.ones(4))
    assert held.next_command(mean, mean - 9, mean + 9)[1] == 4  # type: ignore[index]
    assert "ran out" in held.next_command(mean, mean, mean)  # type: ignore[operator]


def test_a_wide_estimate_after_a_decision_continues_a_held_spare_not_neutral() -> None:
    shield = _shield()
    now = 10.0
    estimate = StateEstimate.around(ALIGNED_IN_FRONT, NEAR_HALF, stamp=now, seq=1)
    swerve = Command.from_values([1.0, 0.6, 0.0, 0.8], stamp=now, seq=1, source="policy")
    first = shield.decide(DecisionInput(estimate, swerve, now))
    assert first.verified
    kinds = {p.kind for p in shield._plans}
    assert "held" in kinds  # every plan sharing the command sent was committed, held ones too
    assert all(p.total_steps >= shield.settings.horizon_steps for p in shield._plans)
    # the estimate becomes too wide to verify anything (and wider than any law's noise
    # bound): a held plan goes on, so the shield never falls to unverified neutral here
    wide = StateEstimate.around(ALIGNED_IN_FRONT, np.full(8, 0.4), stamp=now + 0.1, seq=2)
    proposal = Command.from_values([1.0, 0, 0, 0], stamp=now + 0.1, seq=2, source="policy")
    second = shield.decide(DecisionInput(wide, proposal, now + 0.1))
    assert second.verdict == "veto" and second.verified, second.reason
    step = 2 + shield._jitter_steps  # scheduled actuation: step 1 ends when its command acts
    assert second.fallback.startswith("plan:") and f"at its step {step}" in second.reason
    assert all(p.kind == "held" for p in shield._plans)
    assert any(np.allclose(second.sent.as_tuple(), p.command) for p in shield._plans)


def test_a_fail_closed_neutral_clears_the_committed_plans() -> None:
    shield = _shield()
    now = 10.0
    estimate = StateEstimate.around(ALIGNED_IN_FRONT, NEAR_HALF, stamp=now, seq=1)
    swerve = Command.from_values([1.0, 0.6, 0.0, 0.8], stamp=now, seq=1, source="policy")
    assert shield.decide(DecisionInput(estimate, swerve, now)).verified and shield._plans
    # a stale estimate: neutral goes out, so no plan's proof holds any more
    stale = shield.decide(DecisionInput(estimate, swerve, now + 1.0))
    assert stale.verdict == "fail_closed" and stale.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)
    assert shield._plans == []
    wide = StateEstimate.around(ALIGNED_IN_FRONT, np.full(8, 0.4), stamp=now + 1.1, seq=2)
    proposal = Command.from_values([1.0, 0, 0, 0], stamp=now + 1.1, seq=2, source="policy")
    after = shield.decide(DecisionInput(wide, proposal, now + 1.1))
    assert after.fallback == "neutral_unverified" and not after.verified


def test_an_engaged_fallback_is_not_handed_back_on_a_backup_plan_alone() -> None:
    engaged = _shield(engaged_steps=5)
    free = _shield(engaged_steps=0)
    now = 10.0
    # as after a veto: a proposal that only a backup plan covers is then vetoed by the
    # engaged shield and approved by the free one
    engaged._engaged_left = 5
    estimate = StateEstimate.around(ALIGNED_IN_FRONT, NEAR_HALF, stamp=now, seq=1)
    swerve = Command.from_values([1.0, 0.6, 0.0, 0.8], stamp=now, seq=1, source="policy")
    approved = free.decide(DecisionInput(estimate, swerve, now))
    held_back = engaged.decide(DecisionInput(estimate, swerve, now))
    assert approved.verdict == "approve" and "backup plan" in approved.reason
    assert held_back.verdict == "veto" and held_back.verified
    assert held_back.fallback in {"realign", "realign/held", "align", "align/held", "back_off"}


def test_with_require_held_plan_every_commit_includes_a_held_plan() -> None:
    # only the feedback fallbacks: their first command held is the only held plan there is
    base = load_shield_settings()
    laws = tuple(f for f in base.fallbacks if f.kind == "feedback")
    shield = _shield(fallbacks=laws, require_held_plan=True)
    rng = np.random.default_rng(8)
    committed = 0
    for k in range(6):
        now = 10.0 + 0.1 * k
        mean = ALIGNED_IN_FRONT + rng.uniform(-1, 1, 8) * NEAR_HALF * 0.8
        estimate = StateEstimate.around(mean, NEAR_HALF, stamp=now, seq=k)
        proposal = Command.from_values(rng.uniform(-1, 1, 4), stamp=now, seq=k, source="policy")
        decision = shield.decide(DecisionInput(estimate, proposal, now))
        if decision.verified and not decision.fallback.startswith("plan:"):
            committed += 1
            assert any(p.kind == "held" for p in shield._plans), decision.reason
    assert committed > 0


def test_a_non_finite_estimate_mean_fails_closed_before_any_law_sees_it() -> None:
    shield = _shield()
    now = 10.0
    estimate = StateEstimate.around(ALIGNED_IN_FRONT, NEAR_HALF, stamp=now, seq=1)
    # messages refuse non-finite numbers; the shield checks again (a corrupted object)
    object.__setattr__(estimate, "mean", (float("nan"),) + estimate.mean[1:])
    proposal = Command.from_values([0.1, 0, 0, 0], stamp=now, seq=1, source="policy")
    decision = shield.decide(DecisionInput(estimate, proposal, now))
    assert decision.verdict == "fail_closed" and "not finite" in decision.reason
    assert decision.sent.as_tuple() == (0.0, 0.0, 0.0, 0.0)
