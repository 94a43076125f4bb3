"""fast_reach's prefix (correlated starts under scheduled actuation) against the real plant.

Rows start from an estimate box at its stamp t_e: the previously scheduled command acts until
the switch at a + e0 (|e0| <= d), then the row's command; a backup row switches once more,
to its held tail, at a + T + e1. The enclosures (the prefix hull over [t_e, a + d], the
whole-period boxes of the steps after it) must contain the simulated trajectories (RK4,
2 ms substeps) for every switching instant inside +- d; with the verifier told d = 0 while
the simulation jitters, some trajectory must escape (the test can fail).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shield.plant import BlueROVDynamics, load_vehicle
from shield.plant.simulate import PLANT_NUMPY_OPS, rk4_period
from shield.runtime.actuation import ActuationSchedule, prefix_stages, time_margin
from shield.runtime.fast_prefix import PrefixStage
from shield.runtime.fast_reach import fast_reach

T, L, D = 0.1, 0.09, 0.01
STEPS = 4
SUBSTEP = 2e-3
TOLERANCE = 1e-9  # RK4 at 2 ms: ~1e-12 per period
NEUTRAL = np.zeros(4)


@pytest.fixture(scope="module")
def plant():
    params = load_vehicle()
    return params, BlueROVDynamics(params)


def _always_safe(lo, hi):
    return np.zeros(lo.shape[0], dtype=int)


def _schedule(previous: np.ndarray, older=NEUTRAL) -> ActuationSchedule:
    """`older` acting since ever, then the previous decision's command, switched in one
    period before this decision's (decided at 0, acting from L)."""
    schedule = ActuationSchedule(deadman_s=0.3)
    schedule.assume_acting(older)
    a_previous = L - T
    schedule.record(previous, a_previous - D, a_previous + D, a_previous)
    return schedule


def _verify(plant, lo, hi, previous, first, tail, verifier_jitter, age=0.0, older=NEUTRAL):
    """fast_reach of one row (held `first`, or `first` then `tail` held) through its prefix,
    from an estimate stamped `age` before the decision at 0."""
    params, dynamics = plant
    stages = prefix_stages(_schedule(previous, older), -age, L, verifier_jitter, T,
                           first[None], None if tail is None else tail[None])  # fmt: skip
    held = first if tail is None else tail
    return _one_row(dynamics, lo, hi, held, stages)


def _one_row(dynamics, lo, hi, held, stages, check=_always_safe):
    """fast_reach of one row holding `held` (4,) after the prefix `stages`."""
    return fast_reach(dynamics, None, lo[None], hi[None], held[None], np.array([False]), STEPS,
                      T, None, check, prefix=stages)  # fmt: skip


def _escapes(plant, result, x0, previous, first, tail, e0, e1, age=0.0, older=None,
             e_previous=0.0) -> float:  # fmt: skip
    """How far (max over states and components) the simulated trajectories leave the boxes
    covering their instants; x0 (K, 8) at the estimate's stamp -age; with `age`, `older`
    acts until the previous command's switch at L - T + e_previous."""
    params, _ = plant
    a = L
    start_end = a + D + time_margin(L, 0.0)  # step 1 of the plan begins here (tail: + T)
    if tail is not None:
        start_end += T
    prefix_lo, prefix_hi = result.prefix_lower[0], result.prefix_upper[0]
    segments = [(-age, a + e0, previous)]
    if older is not None:
        switch = L - T + e_previous
        segments = [(-age, switch, older), (switch, a + e0, previous)]
    if tail is None:
        segments.append((a + e0, start_end, first))
        later = first
    else:
        segments += [(a + e0, a + T + e1, first), (a + T + e1, start_end, tail)]
        later = tail
    boxes = [(prefix_lo, prefix_hi)] * len(segments)
    for j in range(STEPS):
        segments.append((start_end + j * T, start_end + (j + 1) * T, later))
        boxes.append((result.period_lower[0, j], result.period_upper[0, j]))
    state = [x0[:, i].copy() for i in range(8)]
    worst = -np.inf
    for (t1, t2, command), (lo, hi) in zip(segments, boxes, strict=True):
        seen = [state]
        if t2 > t1:
            substeps = max(1, int(np.ceil((t2 - t1) / SUBSTEP)))
            state = rk4_period(state, [np.full(len(x0), c) for c in command], params, t2 - t1,
                               substeps, PLANT_NUMPY_OPS, on_substep=seen.append)  # fmt: skip
        for s in seen:
            x = np.stack(s, axis=1)
            worst = max(worst, float(np.max(lo - x)), float(np.max(x - hi)))
    return worst


def _case(rng, width_scale=1.0):
    mean = np.array([-1.2, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, 8) * [
        1, 1, 0.5, 1, 0.5, 0.4, 0.2, 0.5]  # fmt: skip
    half = (
        width_scale
        * rng.uniform(0.2, 1.0, 8)
        * np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
    )
    commands = rng.uniform(-1.0, 1.0, (3, 4))
    return mean - half, mean + half, commands


def _samples(rng, lo, hi, k=24):
    corners = rng.integers(0, 2, (k // 2, lo.size))
    inside = rng.uniform(lo, hi, (k - k // 2, lo.size))
    return np.vstack([lo + corners * (hi - lo), inside])


JITTERS = (-D, -0.5 * D, 0.0, 0.37 * D, D)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("backup", [False, True])
def test_prefix_enclosures_contain_jittered_switches(plant, seed, backup) -> None:
    rng = np.random.default_rng(100 + seed)
    lo, hi, commands = _case(rng)
    previous, first, tail = commands[0], commands[1], commands[2] if backup else None
    result = _verify(plant, lo, hi, previous, first, tail, D)
    assert result.verified[0], result.reasons
    x0 = _samples(rng, lo, hi)
    pairs = [(e0, 0.0) for e0 in JITTERS]
    if backup:  # the extremes of both switches, and some inside
        pairs = [(-D, -D), (-D, D), (D, -D), (D, D), (0.0, 0.37 * D), (-0.5 * D, 0.0)]
    for e0, e1 in pairs:
        assert _escapes(plant, result, x0, previous, first, tail, e0, e1) <= TOLERANCE


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), e0=st.floats(-D, D), e1=st.floats(-D, D),
       backup=st.booleans())  # fmt: skip
def test_prefix_enclosures_property(plant, seed, e0, e1, backup) -> None:
    rng = np.random.default_rng(seed)
    lo, hi, commands = _case(rng)
    tail = commands[2] if backup else None
    result = _verify(plant, lo, hi, commands[0], commands[1], tail, D)
    if not result.verified[0]:  # nothing claimed (e.g. an enclosure not validated)
        return
    x0 = _samples(rng, lo, hi, 8)
    assert _escapes(plant, result, x0, commands[0], commands[1], tail, e0, e1) <= TOLERANCE


@pytest.mark.parametrize("seed", range(3))
def test_prefix_from_an_older_estimate_through_the_previous_switch(plant, seed) -> None:
    """An estimate stamped 0.05 s before the decision: the previous decision's switch window
    lies in the prefix (any switching there), then its command exactly, then the row's."""
    rng = np.random.default_rng(200 + seed)
    lo, hi, commands = _case(rng)
    older, previous, first = commands
    result = _verify(plant, lo, hi, previous, first, None, D, age=0.05, older=older)
    assert result.verified[0], result.reasons
    x0 = _samples(rng, lo, hi)
    for e_previous, e0 in [(-D, -D), (D, D), (-D, D), (0.3 * D, -0.6 * D)]:
        worst = _escapes(plant, result, x0, previous, first, None, e0, 0.0, age=0.05,
                         older=older, e_previous=e_previous)  # fmt: skip
        assert worst <= TOLERANCE


def test_mutation_verifier_without_jitter_misses_the_switch(plant) -> None:
    """d = 0 in the verifier while the switch jitters by d: a trajectory escapes (so the
    containment assertions above can fail)."""
    rng = np.random.default_rng(7)
    lo, hi, _ = _case(rng, width_scale=0.05)
    previous, first = np.array([-1.0, 0.5, 0.0, -0.5]), np.array([1.0, -0.5, 0.3, 0.5])
    result = _verify(plant, lo, hi, previous, first, None, 0.0)
    assert result.verified[0]
    x0 = _samples(rng, lo, hi)
    assert _escapes(plant, result, x0, previous, first, None, D, 0.0) > 1e-4
    # the same with the right d stays inside
    result = _verify(plant, lo, hi, previous, first, None, D)
    assert _escapes(plant, result, x0, previous, first, None, D, 0.0) <= TOLERANCE


@pytest.mark.parametrize("seed", range(3))
def test_prefix_keeps_the_estimates_correlation(plant, seed) -> None:
    """Where no other command can act (the row keeps the scheduled command), the prefix is
    exact throughout and its boxes are narrower than restarting from the aged box
    (actuation.start_boxes' B*) in position, and nowhere wider. (With a real switch the
    window's any-switching enclosure costs about what the correlation gains: within a few
    per cent of B*, benchmarks/results/shield_loop.md.)"""
    from shield.runtime.actuation import start_boxes

    params, dynamics = plant
    rng = np.random.default_rng(3 + seed)
    lo, hi, commands = _case(rng)
    previous = first = commands[0]
    with_prefix = _verify(plant, lo, hi, previous, first, None, D)
    boxes = start_boxes(dynamics, _schedule(previous), lo, hi, 0.0, L, D, T, first[None],
                        None, np.zeros((0, 4)))  # fmt: skip
    restarted = fast_reach(dynamics, None, boxes.first_lo, boxes.first_hi, first[None],
                           np.array([False]), STEPS, T, None, _always_safe)  # fmt: skip
    w_prefix = with_prefix.period_upper[0] - with_prefix.period_lower[0]
    w_box = restarted.period_upper[0] - restarted.period_lower[0]
    assert np.all(w_prefix[:, :2] < w_box[:, :2])  # x, y at every step
    assert np.all(w_prefix <= w_box * 1.02 + 1e-9)


def test_a_failed_prefix_stops_the_row_unverified(plant) -> None:
    """A stage that is not clear of the cage (here: every box "unsafe") or not validated
    stops its row with steps_done 0; the default path is unchanged without a prefix."""
    params, dynamics = plant
    lo, hi, commands = _case(np.random.default_rng(5))
    stages = [PrefixStage(0.05, commands[:1], commands[:1])]
    blocked = _one_row(dynamics, lo, hi, commands[1], stages, lambda a, b: np.ones(a.shape[0], int))
    assert not blocked.verified[0] and blocked.steps_done[0] == 0
    assert "before step 1" in blocked.reasons[0]
    huge = [PrefixStage(50.0, -np.ones((1, 4)), np.ones((1, 4)))]
    diverged = _one_row(dynamics, lo, hi, commands[1], huge)
    assert not diverged.verified[0] and diverged.steps_done[0] == 0
    with pytest.raises(ValueError, match="prefix stage 0"):
        _one_row(dynamics, lo, hi, commands[1], [PrefixStage(-1.0, commands[:1], commands[:1])])
