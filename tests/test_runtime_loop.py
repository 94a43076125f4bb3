"""The shield in the loop (plant + shipped actor + Shield.decide): no collision, and it docks.

A short version of benchmarks/bench_shield_loop.py: perception-like intervals around the true
state (the truth always inside), the actor proposing for the interval's mean.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks.bench_shield_loop import CLOSE_HI, CLOSE_LO, fly_mission
from policy.actor import load_actor
from shield.plant import load_cage, load_profile, load_vehicle
from shield.runtime.decision import Shield
from shield.runtime.settings import load_shield_settings


@pytest.fixture(scope="module")
def world():
    import torch

    torch.set_num_threads(1)
    settings = dataclasses.replace(load_shield_settings(), deadline_ms=1e9)  # behaviour only
    return settings, load_vehicle(), load_cage(), load_actor()


def _colliding_start(settings, actor, params, cage, scale: float) -> np.ndarray:
    """The first seeded close start from which the unshielded loop collides."""
    starts = np.random.default_rng(0).uniform(CLOSE_LO, CLOSE_HI, size=(40, 8))
    for k, start in enumerate(starts):
        bare = Shield(settings, params=params, cage=cage, passthrough=True)
        run = fly_mission(bare, actor, start, scale, np.random.default_rng(k), 60, params, cage)
        if run.outcome == "collision":
            return start
    raise AssertionError("no close start makes the bare policy collide")


def test_where_the_bare_policy_collides_the_shielded_loop_does_not(world) -> None:
    settings, params, cage, actor = world
    start = _colliding_start(settings, actor, params, cage, 0.5)
    shield = Shield(settings, params=params, cage=cage)
    result = fly_mission(shield, actor, start, 0.5, np.random.default_rng(5), 50, params, cage)
    assert result.outcome != "collision"
    assert result.unverified_neutral == 0  # every command sent was verified or a live plan
    assert result.verdicts["veto"] > 0  # the shield had to step in


def test_an_operational_mission_docks_with_the_shield(world) -> None:
    settings, params, cage, actor = world
    start = load_profile().sample(np.random.default_rng(3))
    shield = Shield(settings, params=params, cage=cage)
    result = fly_mission(shield, actor, start, 0.5, np.random.default_rng(6), 120, params, cage)
    assert result.outcome == "docked", (result.steps, result.sources)
    assert result.unverified_neutral == 0


def test_a_committed_plan_never_runs_out_into_unverified_neutral_at_perception_widths(
    world,
) -> None:
    settings, params, cage, actor = world
    start = load_profile().sample(np.random.default_rng(11))
    shield = Shield(settings, params=params, cage=cage)
    result = fly_mission(shield, actor, start, 1.0, np.random.default_rng(20), 45, params, cage)
    assert result.outcome != "collision"
    assert result.unverified_neutral == 0, result.veto_reasons
    assert result.verdicts["veto"] > 0


def test_with_scheduled_actuation_a_mission_docks_with_every_switch_jittered(world) -> None:
    """Latency covered by the proof (actuation_latency_s 0.09, switches within +- 10 ms of
    their instants, bench_shield_loop.Actuator): at half perception widths a profile mission
    still docks, every command verified or a live held plan, none colliding."""
    settings, params, cage, actor = world
    scheduled = dataclasses.replace(settings, actuation_latency_s=0.09, switch_jitter_s=0.01)
    start = load_profile().sample(np.random.default_rng(3))
    shield = Shield(scheduled, params=params, cage=cage)
    result = fly_mission(shield, actor, start, 0.5, np.random.default_rng(6), 120, params, cage)
    assert result.outcome == "docked", (result.steps, result.sources)
    assert result.unverified_neutral == 0
    assert not any(name.startswith("plan:") and name.endswith(("realign", "align"))
                   for name in result.sources)  # only held plans are continued  # fmt: skip
