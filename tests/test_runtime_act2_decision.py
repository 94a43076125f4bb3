"""The shield under scheduled actuation with correlated starts (settings.correlated_start):
every candidate verified from the estimate's box through its fast_reach prefix, a committed
backup plan continued for proven - 2 periods (step 1 is the lead until its command acts),
and the plant's jittered trajectories inside the proof's boxes at every instant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from shield.plant.config_io import ConfigError
from shield.plant.simulate import MATH_OPS, rk4_period
from shield.reach.network import random_network
from shield.runtime import candidates
from shield.runtime import fast_reach as fast_reach_module
from shield.runtime.actuation import time_margin
from shield.runtime.decision import Shield
from shield.runtime.settings import load_shield_settings

# the same interval half-widths and decision inputs as ACT's tests
from tests.test_runtime_act_decision import HALF, _inputs

FAR = [-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
WIDE = np.array([1.9, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])  # reaches the walls: nothing verifies
L, D, T = 0.09, 0.01, 0.1


@pytest.fixture(scope="module")
def policy():
    return random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)


def _settings(**changes):
    base = dataclasses.replace(load_shield_settings(), horizon_steps=4, deadline_ms=1e6,
                               observation_noise=(0.005,) * 8, actuation_latency_s=L,
                               switch_jitter_s=D, correlated_start=True)  # fmt: skip
    return dataclasses.replace(base, **changes)


def _inside(states, lo, hi) -> bool:
    x = np.asarray(states)
    return bool(np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9))


def test_a_backup_plan_covers_jittered_switches_at_every_instant(policy, monkeypatch) -> None:
    """Approve the proposal p on a held backup (p, then back_off): the plan goes on for
    proven - 2 periods after its first, switching to back_off on the schedule; simulated
    trajectories (previous command until a + e0, p until a + T + e1, then the tail) lie in
    step 1's box (the lead) until a + d, in step 2's over p's period and the tail's switch,
    and in step j's over its period (instants from the tail's start a + T + d)."""
    shield = Shield(_settings(plan_steps=6), network=policy)
    assert shield._jitter_steps == 1
    shield.assume_acting(np.zeros(4))
    now = 100.0
    checked = []
    original = candidates.verify_rows
    monkeypatch.setattr(
        candidates, "verify_rows", lambda *a, **k: checked.extend(original(*a, **k)) or checked
    )
    first = shield.decide(_inputs(FAR, now))
    monkeypatch.setattr(candidates, "verify_rows", original)
    assert first.verdict == "approve" and first.sent.apply_at == pytest.approx(now + L)
    plan = shield._plans[0]
    assert plan.kind == "held" and plan.name == "back_off"
    proven = plan.total_steps
    assert plan.steps_left == proven - 2
    check = next(c for r, c in checked if r.role == "backup" and r.name == "back_off")
    # step 1 the lead (until p acts), step 2 p's period and the tail's switch, then the tail
    assert np.array_equal(check.lower, plan.lower[: shield.settings.horizon_steps])
    assert len(check.lower) == shield.settings.horizon_steps
    lower, upper = plan.lower, plan.upper
    proposal, tail, params = np.array([0.3, 0.0, 0.0, 0.0]), plan.command, shield.params
    rng = np.random.default_rng(4)
    a, margin = now + L, time_margin(now + L, now)
    start = a + T + D + margin
    for e0, e1 in [(-D, D), (D, -D), (D, D), (-D, -D), *rng.uniform(-D, D, (8, 2))]:
        x0 = rng.uniform(np.asarray(FAR) - HALF, np.asarray(FAR) + HALF)
        segments = [(now, a + e0, np.zeros(4), lower[0], upper[0]),
                    (a + e0, a + D + margin, proposal, lower[0], upper[0]),
                    (a + D + margin, a + T + e1, proposal, lower[1], upper[1]),
                    (a + T + e1, start, tail, lower[1], upper[1])]  # fmt: skip
        segments += [(start + (j - 2) * T, start + (j - 1) * T, tail, lower[j], upper[j])
                     for j in range(2, proven)]  # fmt: skip
        x = list(x0)
        for t1, t2, command, lo, hi in segments:
            states = [x]
            x = rk4_period(x, list(command), params, t2 - t1, max(1, int((t2 - t1) / 1e-3)),
                           MATH_OPS, on_substep=states.append)  # fmt: skip
            assert _inside(states, lo, hi), (t1, t2)
    sent = []
    for k in range(1, proven):
        decision = shield.decide(_inputs(FAR, now + T * k, half=WIDE))
        sent.append((decision.fallback, decision.sent.as_tuple(), decision.sent.apply_at))
    for fallback, command, apply_at in sent[: proven - 2]:
        assert fallback.startswith("plan:") and command == pytest.approx(tuple(tail))
        assert apply_at is not None  # continued on the schedule
    assert sent[proven - 2][0] == "neutral_unverified"


def test_every_row_starts_from_the_estimate_through_its_prefix(policy, monkeypatch) -> None:
    """correlated_start: fast_reach gets the estimate's box and a prefix for every row (a
    backup's with its own two stages); off: the B* start boxes and no prefix."""
    calls = []
    original = fast_reach_module.fast_reach

    def spy(*args, **kwargs):
        calls.append((np.asarray(args[2]).copy(), np.asarray(args[3]).copy(),
                      kwargs.get("prefix")))  # fmt: skip
        return original(*args, **kwargs)

    monkeypatch.setattr(fast_reach_module, "fast_reach", spy)
    inp = _inputs(FAR, 5.0)
    lo, hi = np.asarray(inp.estimate.lower), np.asarray(inp.estimate.upper)
    for correlated in (True, False):
        calls.clear()
        shield = Shield(_settings(correlated_start=correlated), network=policy)
        shield.assume_acting(np.zeros(4))
        shield.decide(inp)
        assert calls
        for start_lo, start_hi, prefix in calls:
            if correlated:
                assert np.all(start_lo == lo) and np.all(start_hi == hi)
                durations = [st.duration for st in prefix]
                assert sum(
                    d for d, st in zip(durations, prefix, strict=True) if st.active is None
                ) == pytest.approx(L + D)
                assert any(st.active is not None and st.active.any() for st in prefix)
            else:
                assert prefix is None  # B* at the switch window: the vehicle has moved on
                assert np.all(start_hi[:, 0] - start_lo[:, 0] > hi[0] - lo[0])


def test_correlated_start_setting_is_optional_and_validated(tmp_path) -> None:
    path = load_shield_settings.__globals__["repo_config_path"]("shield.toml")
    text = path.read_text()
    assert "correlated_start = true\n" in text
    bad = tmp_path / "shield.toml"
    bad.write_text(text.replace("correlated_start = true\n", "correlated_start = 3\n"))
    with pytest.raises(ConfigError, match="timing.correlated_start"):
        load_shield_settings(bad)
    off = tmp_path / "off.toml"
    off.write_text(text.replace("correlated_start = true\n", "correlated_start = false\n"))
    assert load_shield_settings(off).correlated_start is False
    missing = tmp_path / "missing.toml"
    missing.write_text(text.replace("correlated_start = true\n", ""))
    assert load_shield_settings(missing).correlated_start is True
