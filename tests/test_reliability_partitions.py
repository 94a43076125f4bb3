"""Cells and the disjoint union of overlapping boxes (exact masses of unions)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reliability.partitions import (
    clip_to_support,
    disjoint_union,
    grid_cells,
    radius_cells,
)
from shield.reliability.profile import fit_profile


def _inclusion_exclusion(profile, lo, hi):
    """Exact OP mass of a union of a few boxes."""
    total = 0.0
    for r in range(1, lo.shape[0] + 1):
        for subset in itertools.combinations(range(lo.shape[0]), r):
            ilo, ihi = lo[list(subset)].max(0), hi[list(subset)].min(0)
            if np.all(ilo <= ihi):
                total += (-1) ** (r + 1) * profile.box_mass(ilo[None], ihi[None])[0]
    return total


box_sets = st.integers(1, 5).flatmap(
    lambda n: st.tuples(
        st.lists(st.tuples(*[st.floats(-1, 1)] * 3), min_size=n, max_size=n),
        st.lists(st.tuples(*[st.floats(0.05, 1)] * 3), min_size=n, max_size=n),
    )
)


@settings(max_examples=40, deadline=None)
@given(box_sets)
def test_disjoint_union_is_exact_and_disjoint(boxes):
    lo = np.array(boxes[0])
    hi = lo + np.array(boxes[1])
    rng = np.random.default_rng(0)
    profile = fit_profile(rng.normal(0, 0.5, (30, 3)))
    pieces = disjoint_union(lo, hi)
    assert pieces.complete
    union_mass = profile.box_mass(pieces.lo, pieces.hi).sum()
    assert union_mass == pytest.approx(_inclusion_exclusion(profile, lo, hi), abs=1e-12)
    # Pieces lie inside their owner, outside every earlier box, and never overlap.
    points = rng.uniform(-1.2, 2.2, (3000, 3))
    in_piece = np.all((points[:, None] > pieces.lo) & (points[:, None] < pieces.hi), axis=2)
    in_box = np.all((points[:, None] >= lo) & (points[:, None] <= hi), axis=2)
    assert np.all(in_piece.sum(1) <= 1)
    np.testing.assert_array_equal(in_piece.any(1) | ~in_box.any(1), True)
    for p in range(pieces.lo.shape[0]):
        owner = pieces.owner[p]
        assert np.all(pieces.lo[p] >= lo[owner]) and np.all(pieces.hi[p] <= hi[owner])
        centre = 0.5 * (pieces.lo[p] + pieces.hi[p])
        assert not np.any(np.all((centre > lo[:owner]) & (centre < hi[:owner]), axis=1))


def test_budget_gives_a_lower_bound():
    rng = np.random.default_rng(2)
    lo = rng.uniform(-1, 1, (30, 3))
    hi = lo + 0.8
    profile = fit_profile(rng.normal(0, 0.5, (30, 3)))
    exact = disjoint_union(lo, hi)
    tight = disjoint_union(lo, hi, max_pieces_per_box=4)
    assert exact.complete and not tight.complete
    assert profile.box_mass(tight.lo, tight.hi).sum() < profile.box_mass(exact.lo, exact.hi).sum()


def test_radius_and_grid_cells():
    x = np.array([[0.0, 1.0, 5.0], [1.0, 2.0, 5.0]])
    cells = radius_cells(x, np.array([0.1, 0.2, 0.0]))
    np.testing.assert_allclose(cells.lo, x - [0.1, 0.2, 0.0])
    assert cells.kind == "radius" and not cells.disjoint and list(cells.sample_index) == [0, 1]
    grid = grid_cells(np.array([0.0, -1.0, 5.0]), np.array([1.0, 1.0, 5.0]), 4)
    assert len(grid) == 16 and grid.disjoint
    assert np.prod(grid.hi[:, :2] - grid.lo[:, :2], axis=1).sum() == pytest.approx(2.0)
    profile = fit_profile(np.random.default_rng(1).normal(0, 0.5, (40, 3)) * [1, 1, 0] + [0, 0, 5])
    assert profile.box_mass(grid.lo, grid.hi).sum() == pytest.approx(
        profile.box_mass(np.array([[0.0, -1.0, 5.0]]), np.array([[1.0, 1.0, 5.0]]))[0], abs=1e-12
    )
    with pytest.raises(ValueError, match="more than the limit"):
        grid_cells(np.zeros(8), np.ones(8), 10)
    with pytest.raises(ValueError, match="radius"):
        radius_cells(x, -1.0)


def test_a_point_mass_on_a_shared_boundary_is_counted_once():
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.normal(0, 0.3, 40), np.zeros(40)])
    profile = fit_profile(x)  # component 1 fixed at 0
    lo = np.array([[-1.0, -1.0], [-1.0, 0.0]])
    hi = np.array([[1.0, 0.0], [1.0, 1.0]])  # both touch the point mass at 0
    clo, chi, keep = clip_to_support(lo, hi, profile)
    assert keep.all()
    pieces = disjoint_union(clo, chi)
    assert profile.box_mass(pieces.lo, pieces.hi).sum() == pytest.approx(
        profile.box_mass(np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]))[0]
    )
