"""The decision-latency rewrites (issue 7, engineer LAT) stay sound.

- Combination.apply: the remainder of a traced affine combination, now ONE matrix product
  with the rounding factors folded into a precomputed matrix, still bounds (in exact rational
  arithmetic) the float centre and generator errors, the trace-time coefficient errors and
  the nodes' own remainders;
- abs_total / abs_sum_up (sums as BLAS products) bound the exact sum of magnitudes;
- the box check's bounding-disk pre-test only calls boxes safe whose sampled states (corners
  included) touch no wall, and agrees with the yaw-piece test wherever that one decides;
- warm_up traces the plant's jets once, before the first decision.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import box_check
from shield.plant.geometry import body_collides, load_cage
from shield.reach import rounding
from shield.runtime.compiled_levels import Combination, abs_sum_up, abs_total

CAGE = load_cage()


def _exact(x: float) -> Fraction:
    return Fraction(float(x))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
    with_const=st.booleans(),
    exact_nodes=st.booleans(),
)
def test_combination_remainder_bounds_every_error_exactly(
    seed, scale, with_const, exact_nodes
) -> None:
    rng = np.random.default_rng(seed)
    n_nodes, rows, batch, width = 6, 4, 3, 5
    coeff = rng.normal(0.0, 1.0, (rows, n_nodes)) * (rng.uniform(size=(rows, n_nodes)) < 0.7)
    error = np.abs(rng.normal(0.0, 1e-16, (rows, n_nodes))) * (coeff != 0)
    const = rng.normal(0.0, scale, rows) if with_const else np.zeros(rows)
    const_err = np.abs(rng.normal(0.0, 1e-16, rows)) if with_const else np.zeros(rows)
    combination = Combination(coeff, error, const, const_err)
    G = rng.normal(0.0, scale, (n_nodes, batch, width + 1))
    RM = np.empty((n_nodes, 2, batch))
    # nodes without remainders: the float errors alone must be covered
    RM[:, 0] = 0.0 if exact_nodes else np.abs(rng.normal(0.0, 1e-3 * scale, (n_nodes, batch)))
    # magnitude: an upper bound of |c| + sum |g| + r (as every evaluation stores it)
    RM[:, 1] = rounding.inflate_nonneg(np.abs(G).sum(axis=-1) + RM[:, 0], width + 2)
    forms, remainder = combination.apply(G, RM)
    for i in range(rows):
        for b in range(batch):
            # |computed - exact| over the centre and generators (float coefficients taken
            # exactly), plus sum |coeff| r + sum error * mag + const_err
            needed = _exact(const_err[i])
            for k in range(width + 1):
                exact = sum(_exact(coeff[i, j]) * _exact(G[j, b, k]) for j in range(n_nodes))
                exact += _exact(const[i]) if k == 0 else 0
                needed += abs(_exact(forms[i, b, k]) - exact)
            for j in range(n_nodes):
                needed += abs(_exact(coeff[i, j])) * _exact(RM[j, 0, b])
                needed += _exact(error[i, j]) * _exact(RM[j, 1, b])
            assert _exact(remainder[i, b]) >= needed, (i, b)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    exponent=st.sampled_from([-1070, -300, 0, 300]),
    width=st.integers(1, 70),
)
def test_abs_sum_up_bounds_the_exact_sum(seed, exponent, width) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, (3, 4, width)) * 2.0**exponent
    x[0, 0, 0] = 0.0
    bound = abs_sum_up(x)
    assert bound.shape == (3, 4)
    assert np.allclose(abs_total(x), np.abs(x).sum(axis=-1), rtol=1e-13, atol=0.0)
    for index in np.ndindex(3, 4):
        exact = sum(abs(_exact(v)) for v in x[index])
        assert _exact(bound[index]) >= exact


def _corner_and_inner_states(lo, hi, rng, n=200) -> np.ndarray:
    states = rng.uniform(lo, hi, size=(n, 8))
    corners = np.tile(lo, (16, 1))
    for k, bits in enumerate(itertools.product((0, 1), repeat=4)):
        corners[k, :4] = np.where(np.array(bits, dtype=bool), hi[:4], lo[:4])
    return np.vstack([states, corners])


@settings(max_examples=80, deadline=None)
@given(
    x=st.floats(-2.5, 1.2),
    y=st.floats(-0.6, 0.6),
    z=st.floats(-0.4, 0.4),
    psi=st.floats(-3.2, 3.2),
    half=st.floats(0.0, 0.3),
    seed=st.integers(0, 10_000),
)
def test_disk_pre_test_is_sound_and_agrees_with_the_piece_test(x, y, z, psi, half, seed):
    rng = np.random.default_rng(seed)
    centre = np.array([x, y, z, psi, 0.1, 0.0, 0.0, 0.0])
    spread = half * rng.uniform(0.0, 1.0, 8)
    lo, hi = centre - spread, centre + spread
    far = box_check._far_from_walls(lo[None], hi[None], CAGE)[0]
    if far:  # safe: no state of the box touches a wall
        assert not body_collides(_corner_and_inner_states(lo, hi, rng), CAGE).any()
    verdict = box_check.box_collision_verdicts(lo[None], hi[None], CAGE)[0]
    pieces = box_check._piecewise_verdicts(lo[None], hi[None], CAGE, 4)[0]
    # the pre-test only ever turns "unknown" into "safe"
    assert verdict == pieces or (verdict == box_check.SAFE and pieces == box_check.UNKNOWN)
    if verdict == box_check.SAFE:
        assert not body_collides(_corner_and_inner_states(lo, hi, rng), CAGE).any()


def test_disk_pre_test_decides_far_boxes_and_leaves_the_cage_to_the_pieces() -> None:
    far_lo = np.array([-2.0, -0.1, -0.1, -3.0, 0, 0, 0, 0])
    near_lo = np.array([0.2, -0.05, -0.05, -0.1, 0, 0, 0, 0])
    lo = np.stack([far_lo, near_lo])
    hi = lo + 0.1
    far = box_check._far_from_walls(lo, hi, CAGE)
    assert far.tolist() == [True, False]
    assert box_check.box_collision_verdicts(lo, hi, CAGE)[0] == box_check.SAFE


def test_warm_up_traces_the_jets_before_the_first_decision() -> None:
    from shield.plant import load_vehicle
    from shield.plant.dynamics import BlueROVDynamics
    from shield.runtime.fast_reach import warm_up
    from shield.runtime.fast_step import Evaluator

    dynamics = BlueROVDynamics(load_vehicle())
    assert not Evaluator(dynamics)._compiled  # a new dynamics object: nothing traced yet
    warm_up(dynamics)
    assert {"jet2", "jet3"} <= set(Evaluator(dynamics)._compiled)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 100_000), spread=st.sampled_from([1e-3, 0.05, 0.5]))
def test_every_node_magnitude_bounds_its_form(seed, spread) -> None:
    """mag >= |c| + sum |g| + r for every node of the traced jets (product levels now bound
    it without a pass over the generators): exact rational check."""
    from shield.plant import load_vehicle
    from shield.plant.dynamics import BlueROVDynamics
    from shield.runtime.compiled_rhs import CompiledRhs

    rng = np.random.default_rng(seed)
    dynamics = BlueROVDynamics(load_vehicle())
    compiled = CompiledRhs(dynamics.rhs, 8, 4, jet=3)
    batch, width = 2, 4
    c = np.concatenate([rng.normal(0, 0.3, (8, batch)), rng.uniform(-1, 1, (4, batch))])
    g = rng.normal(0, spread, (12, batch, width))
    g[8:] *= rng.uniform(size=(4, 1, 1)) < 0.5  # some held (exact) controls
    r = np.abs(rng.normal(0, spread / 10, (12, batch)))
    G = np.empty((compiled._n_nodes, batch, width + 1))
    RM = np.empty((compiled._n_nodes, 2, batch))
    G[:12, :, 0], G[:12, :, 1:], RM[:12, 0] = c, g, r
    RM[:12, 1] = rounding.inflate_nonneg(np.abs(c) + np.abs(g).sum(axis=-1) + r, width + 2)
    for level in compiled._levels:
        level.evaluate(G, RM)
    for node in range(12, compiled._n_nodes):
        for b in range(batch):
            exact = sum(abs(_exact(v)) for v in G[node, b]) + _exact(RM[node, 0, b])
            assert _exact(RM[node, 1, b]) >= exact, (node, b)
