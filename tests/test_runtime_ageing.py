"""Ageing a state interval (shield/runtime/ageing.py): sound for switching commands."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import BlueROVDynamics, load_vehicle
from shield.plant.simulate import MATH_OPS, rk4_period
from shield.runtime.ageing import age_interval

PARAMS = load_vehicle()
DYNAMICS = BlueROVDynamics(PARAMS)
CENTRE_LO = np.array([-2.5, -0.7, -0.3, -0.6, -0.3, -0.3, -0.1, -0.3])
CENTRE_HI = np.array([0.5, 0.7, 0.3, 0.6, 0.8, 0.3, 0.1, 0.3])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), age=st.floats(0.0, 0.12), spread=st.floats(0.0, 0.6))
def test_aged_interval_holds_every_switching_trajectory(seed: int, age: float, spread: float):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(CENTRE_LO, CENTRE_HI)
    half = rng.uniform(0.0, 0.08, 8)
    command_centre = rng.uniform(-0.7, 0.7, 4)
    command_lo = np.clip(command_centre - spread / 2, -1, 1)
    command_hi = np.clip(command_centre + spread / 2, -1, 1)
    aged = age_interval(DYNAMICS, centre - half, centre + half, age, command_lo, command_hi)
    if aged is None:  # not proven: the shield fails closed, nothing to check
        return
    assert np.all(aged.end_lo <= aged.end_hi) and np.all(aged.window_lo <= aged.end_lo)
    assert np.all(aged.end_hi <= aged.window_hi)

    def inside_window(s: list[float]) -> None:
        assert np.all(s >= aged.window_lo) and np.all(s <= aged.window_hi)

    for _ in range(40):
        state = centre + rng.uniform(-1.0, 1.0, 8) * half
        switch = rng.uniform(0.0, age)
        first, second = rng.uniform(command_lo, command_hi, size=(2, 4))
        for command, span in ((first, switch), (second, age - switch)):
            if span > 0.0:
                state = np.array(rk4_period(list(state), list(command), PARAMS, span, 6,
                                            MATH_OPS, on_substep=inside_window))  # fmt: skip
        assert np.all(state >= aged.end_lo) and np.all(state <= aged.end_hi)


def test_a_zero_age_returns_the_interval_and_a_long_one_is_refused() -> None:
    lo, hi = np.full(8, -0.01), np.full(8, 0.01)
    aged = age_interval(DYNAMICS, lo, hi, 0.0, -np.ones(4), np.ones(4))
    assert aged is not None and np.array_equal(aged.end_lo, lo) and np.array_equal(aged.end_hi, hi)
    assert age_interval(DYNAMICS, lo, hi, 5.0, -np.ones(4), np.ones(4)) is None


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), age=st.floats(0.0, 0.12))
def test_the_held_command_step_holds_every_trajectory_and_is_tighter(seed: int, age: float):
    """age_held (one command held exactly: fast_step's Taylor step) encloses the simulated
    end states and the states on the way, and is no wider than the any-switching bound."""
    from shield.runtime.ageing import age_held

    rng = np.random.default_rng(seed)
    centre = rng.uniform(CENTRE_LO, CENTRE_HI)
    half = rng.uniform(0.0, 0.08, 8)
    command = rng.uniform(-0.8, 0.8, 4)
    held = age_held(DYNAMICS, centre - half, centre + half, age, command)
    switching = age_interval(DYNAMICS, centre - half, centre + half, age, command, command)
    assert held is not None
    if switching is not None and age > 0.02:
        # the x-u correlation kept to second order: never looser in the positions
        assert np.all(held.end_hi[:3] - held.end_lo[:3] <= switching.end_hi[:3]
                      - switching.end_lo[:3] + 1e-9)  # fmt: skip

    def inside_window(s: list[float]) -> None:
        assert np.all(s >= held.window_lo) and np.all(s <= held.window_hi)

    for _ in range(40):
        state = centre + rng.uniform(-1.0, 1.0, 8) * half
        if age > 0.0:
            state = np.array(rk4_period(list(state), list(command), PARAMS, age, 6, MATH_OPS,
                                        on_substep=inside_window))  # fmt: skip
        assert np.all(state >= held.end_lo) and np.all(state <= held.end_hi)


def test_ageing_many_boxes_at_once_matches_one_at_a_time() -> None:
    from shield.runtime.ageing import age_intervals

    rng = np.random.default_rng(3)
    centres = rng.uniform(CENTRE_LO, CENTRE_HI, size=(4, 8))
    half = np.full(8, 0.03)
    commands = rng.uniform(-0.5, 0.5, size=(4, 4))
    ages = np.array([0.0, 0.02, 0.09, 5.0])  # the last is too long: not proven
    batch = age_intervals(DYNAMICS, centres - half, centres + half, ages, commands - 0.1,
                          commands + 0.1)  # fmt: skip
    for b in range(4):
        single = age_interval(DYNAMICS, centres[b] - half, centres[b] + half, ages[b],
                              commands[b] - 0.1, commands[b] + 0.1)  # fmt: skip
        if single is None:
            assert batch[b] is None
            continue
        np.testing.assert_allclose(batch[b].end_lo, single.end_lo, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch[b].window_hi, single.window_hi, rtol=0, atol=1e-12)
    assert batch[3] is None
