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
