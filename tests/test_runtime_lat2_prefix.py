"""fast_prefix carries rows with bit-identical start forms and commands once (issue 7).

- _distinct groups exactly the rows equal bit for bit (0.0 and -0.0 apart), the first of
  each group in row order, and maps every row to its group;
- a batch with repeated rows gives every row the enclosures, verdicts and reasons it gets
  alone (the single-row prefix is checked against the simulated plant in
  tests/test_runtime_act2_prefix.py), up to rounding terms.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import BlueROVDynamics, load_vehicle
from shield.runtime.actuation import ActuationSchedule, prefix_stages
from shield.runtime.fast_prefix import _distinct
from shield.runtime.fast_reach import fast_reach

T, L, D = 0.1, 0.09, 0.01


@settings(max_examples=60, deadline=None)
@given(pattern=st.lists(st.integers(0, 3), min_size=1, max_size=12), seed=st.integers(0, 999))
def test_distinct_groups_equal_rows(pattern: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    kinds = [(rng.normal(size=3), rng.normal(size=(3, 2)), rng.normal(size=3),
              rng.normal(size=2), rng.normal(size=2)) for _ in range(4)]  # fmt: skip
    # kinds 2 and 3 compare equal (==) but differ in one bit: a -0.0 centre
    kinds[2] = tuple(np.zeros_like(a) for a in kinds[0])
    kinds[3] = tuple(np.zeros_like(a) for a in kinds[0])
    kinds[3][0][0] = -0.0
    c, g, r, lo, hi = (np.stack([kinds[k][i] for k in pattern]) for i in range(5))
    first, copies = _distinct(c, g, r, lo, hi)
    groups = list(dict.fromkeys(pattern))
    assert first.tolist() == [pattern.index(k) for k in groups]
    mapping = np.arange(len(pattern)) if copies is None else first[copies]
    assert [pattern[i] for i in mapping] == pattern
    assert copies is not None or len(groups) == len(pattern)


@pytest.fixture(scope="module")
def dynamics():
    return BlueROVDynamics(load_vehicle())


def _always_safe(lo, hi):
    return np.zeros(lo.shape[0], dtype=int)


def _run(dynamics, lo, hi, first, previous):
    schedule = ActuationSchedule(deadman_s=0.3)
    schedule.assume_acting(np.zeros(4))
    schedule.record(previous, L - T - D, L - T + D, L - T)
    stages = prefix_stages(schedule, -0.02, L, D, T, first, None)
    batch = first.shape[0]
    return fast_reach(dynamics, None, np.repeat(lo[None], batch, 0), np.repeat(hi[None], batch, 0),
                      first, np.zeros(batch, dtype=bool), 3, T, None, _always_safe,
                      prefix=stages)  # fmt: skip


@pytest.mark.parametrize("seed", range(3))
def test_repeated_rows_get_their_single_row_enclosures(dynamics, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mean = np.array([-1.2, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, 8)
    half = rng.uniform(0.2, 1.0, 8) * np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
    commands = rng.uniform(-1.0, 1.0, (2, 4))
    previous = rng.uniform(-1.0, 1.0, 4)
    pattern = [0, 0, 1, 0, 1, 1]
    batch = _run(dynamics, mean - half, mean + half, commands[pattern], previous)
    for row, kind in enumerate(pattern):
        alone = _run(dynamics, mean - half, mean + half, commands[kind][None], previous)
        assert batch.verified[row] == alone.verified[0]
        assert batch.reasons[row] == alone.reasons[0]
        for got, want in ((batch.prefix_lower, alone.prefix_lower),
                          (batch.prefix_upper, alone.prefix_upper),
                          (batch.period_lower, alone.period_lower),
                          (batch.period_upper, alone.period_upper)):  # fmt: skip
            want_row, got_row = want[0], got[row][: want.shape[1]]
            assert np.array_equal(np.isfinite(got_row), np.isfinite(want_row))
            ok = np.isfinite(want_row)
            scale = 1e-12 * (1.0 + np.abs(want_row[ok]))
            assert np.all(np.abs(got_row[ok] - want_row[ok]) <= scale)
        # the repeated rows' enclosures are non-trivial (the prefix was validated)
        assert np.all(np.isfinite(batch.prefix_lower[row]))
