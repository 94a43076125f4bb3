"""Scheduled actuation in the shield (shield/runtime/actuation.py): what acts when, and the
start boxes enclose simulated trajectories whose switches jitter within +- d of apply_at."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import BlueROVDynamics, load_vehicle
from shield.plant.simulate import MATH_OPS, rk4_period
from shield.runtime.actuation import ActuationSchedule, start_boxes

PARAMS = load_vehicle()
DYNAMICS = BlueROVDynamics(PARAMS)
HALF = np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
T, L, D = 0.1, 0.09, 0.01


def test_the_schedule_is_exact_between_switch_windows() -> None:
    schedule = ActuationSchedule(deadman_s=0.3)
    a, b = np.array([0.3, 0, 0, 0]), np.array([-0.4, 0.1, 0, 0])
    schedule.record(a, 0.99, 1.01, 1.0)
    schedule.record(b, 1.09, 1.11, 1.1)
    pieces = schedule.pieces(0.5, 1.5)
    # before the first known command: anything; then a; both in the window; then b
    assert np.array_equal(pieces[0][2], -np.ones(4)) and pieces[0][1] == pytest.approx(1.01)
    assert np.array_equal(pieces[1][2], a) and np.array_equal(pieces[1][3], a)
    assert pieces[1][:2] == pytest.approx((1.01, 1.09))
    window = pieces[2]
    assert window[:2] == pytest.approx((1.09, 1.11))
    assert np.array_equal(window[2], np.minimum(a, b)) and np.array_equal(
        window[3], np.maximum(a, b)
    )
    assert np.array_equal(pieces[3][2], b) and pieces[3][1] == pytest.approx(1.4)
    # the dead-man may fire 0.3 s after b's instant: neutral from then
    assert np.array_equal(pieces[4][2], np.zeros(4)) and pieces[4][1] == pytest.approx(1.5)


def _simulate(state, segments, check=None):
    """Run (command, duration) segments; check(state) at every substep."""
    for command, span in segments:
        if span > 0.0:
            steps = max(1, int(np.ceil(span / 0.005)))
            state = np.array(rk4_period(list(state), list(command), PARAMS, span, steps, MATH_OPS,
                                        on_substep=check))  # fmt: skip
    return state


def _inside(state, lo, hi) -> bool:
    return bool(np.all(state >= lo - 1e-12) and np.all(state <= hi + 1e-12))


def _recorder(out: list[bool], lo, hi):
    """A substep callback appending whether each state lies in [lo, hi]."""
    return lambda s: out.append(_inside(np.asarray(s), lo, hi))


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), estimate_age=st.floats(0.0, 0.08))
def test_start_boxes_enclose_trajectories_switching_within_the_jitter(seed, estimate_age):
    """The estimate's box at its stamp; the previous command scheduled at a_prev, this
    decision's candidate c at a = now + L, the proposal p's held tail c' at a + T; every
    switch at its instant + e, |e| <= d. Then: every state until a - d is in the prefix
    window, x(a + e_0) in B*, x at the tail's switch in B*_2, and every state over
    p's step in its step-1 box."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform([-1.5, -0.3, -0.1, -0.3, 0.0, -0.1, -0.05, -0.1],
                         [-0.6, 0.3, 0.1, 0.3, 0.4, 0.1, 0.05, 0.1])  # fmt: skip
    now = 10.0
    stamp = now - estimate_age
    previous, before = rng.uniform(-0.6, 0.6, 4), rng.uniform(-0.6, 0.6, 4)
    schedule = ActuationSchedule(deadman_s=0.3)
    # `before` acts since long ago; `previous` was scheduled by the last decision
    schedule.record(before, now - 0.3 - D, now - 0.3 + D, now - 0.3)
    a_prev = now - T + L
    schedule.record(previous, a_prev - D, a_prev + D, a_prev)
    candidate, proposal = rng.uniform(-0.8, 0.8, 4), rng.uniform(-0.8, 0.8, 4)
    tail = np.array([-0.4, 0.0, 0.034, 0.0])
    a = now + L
    boxes = start_boxes(DYNAMICS, schedule, centre - HALF, centre + HALF, stamp, a, D, T,
                        np.array([candidate, proposal]), proposal, tail[None])  # fmt: skip
    assert boxes is not None
    assert np.all(np.isfinite(boxes.first_lo)) and np.all(np.isfinite(boxes.tail_lo))
    for _ in range(25):
        x0 = rng.uniform(centre - HALF, centre + HALF)
        e_prev, e0, e1 = rng.uniform(-D, D, 3)
        switch_prev = max(a_prev + e_prev, stamp)
        # up to a - d: `before` (if still acting), then `previous`; every state in the window
        prefix = [(before, switch_prev - stamp), (previous, a - D - switch_prev)]
        in_prefix: list[bool] = []
        x = _simulate(x0, prefix, _recorder(in_prefix, boxes.prefix_lo, boxes.prefix_hi))
        assert all(in_prefix)
        # the candidate's switch at a + e0
        x_c = _simulate(x, [(previous, e0 + D)])
        assert _inside(x_c, boxes.first_lo[0], boxes.first_hi[0])
        # the proposal from a + e0, the tail from a + T + e1
        x_p = _simulate(x, [(previous, e0 + D)])
        assert _inside(x_p, boxes.first_lo[1], boxes.first_hi[1])
        in_step: list[bool] = []
        x_t = _simulate(x_p, [(proposal, T + e1 - e0)],
                        _recorder(in_step, boxes.step1_lo[0], boxes.step1_hi[0]))  # fmt: skip
        assert all(in_step) and len(in_step) > 10
        assert _inside(x_t, boxes.tail_lo[0], boxes.tail_hi[0])


def test_a_zero_jitter_start_box_is_the_state_at_the_instant() -> None:
    schedule = ActuationSchedule(deadman_s=0.3)
    schedule.assume_acting(np.zeros(4))
    centre = np.array([-1.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    boxes = start_boxes(DYNAMICS, schedule, centre - HALF, centre + HALF, 0.0, L, 0.0, T,
                        np.zeros((1, 4)), None, np.zeros((0, 4)))  # fmt: skip
    x = _simulate(centre, [(np.zeros(4), L)])
    assert _inside(x, boxes.first_lo[0], boxes.first_hi[0])
    # the box moved with the vehicle (0.2 m/s surge for 0.09 s) and grew by its speed spread
    assert boxes.first_lo[0][0] > centre[0] - HALF[0]
    assert boxes.first_hi[0][0] - boxes.first_lo[0][0] > 2 * HALF[0]


def test_before_its_first_command_the_shield_assumes_any_until_the_dead_man() -> None:
    schedule = ActuationSchedule(deadman_s=0.3)
    schedule.start_unknown(5.0)
    pieces = schedule.pieces(5.0, 5.5)
    assert np.array_equal(pieces[0][2], -np.ones(4)) and pieces[0][1] == pytest.approx(5.3)
    assert np.array_equal(pieces[1][2], np.zeros(4)) and np.array_equal(pieces[1][3], np.zeros(4))
    schedule.start_unknown(6.0)  # only once: later calls change nothing
    assert len(schedule.entries) == 1
