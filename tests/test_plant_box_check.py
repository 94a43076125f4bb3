"""The sound box collision test against sampled states (hypothesis) and known boxes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant.box_check import CageCollisionCheck, box_collision_verdicts, box_may_collide
from shield.plant.geometry import body_collides, load_cage

CAGE = load_cage()


def _box(centre, half):
    centre = np.asarray(centre + [0.0] * (8 - len(centre)), dtype=float)
    half = np.asarray(half + [0.0] * (8 - len(half)), dtype=float)
    return centre - half, centre + half


def _samples(lo, hi, rng, n=300):
    """Random states in the box plus all corners of its (x, y, z, psi) part."""
    inner = rng.uniform(lo, hi, size=(n, 8))
    corners = np.array(
        [
            np.where(np.array(bits, dtype=bool), hi[:4], lo[:4])
            for bits in itertools.product((0, 1), repeat=4)
        ]
    )
    corner_states = np.tile(lo, (16, 1))
    corner_states[:, :4] = corners
    return np.vstack([inner, corner_states])


@settings(max_examples=150, deadline=None)
@given(
    st.floats(-0.8, 1.2),
    st.floats(-0.5, 0.5),
    st.floats(-0.4, 0.4),
    st.floats(-0.8, 0.8),
    st.tuples(st.floats(0.0, 0.15), st.floats(0.0, 0.15), st.floats(0.0, 0.1), st.floats(0.0, 0.3)),
    st.integers(0, 2**31),
)
def test_verdicts_agree_with_sampled_states(x, y, z, psi, half, seed):
    lo, hi = _box([x, y, z, psi], list(half))
    verdict = box_may_collide(lo, hi, CAGE)
    collides = body_collides(_samples(lo, hi, np.random.default_rng(seed)), CAGE)
    if verdict == "safe":
        assert not collides.any()
    elif verdict == "unsafe":
        assert collides.all()
    else:
        assert verdict == "unknown"


@pytest.mark.parametrize(
    ("centre", "half", "expected"),
    [
        ([-1.5, 0.0, 0.0, 0.0], [0.2, 0.2, 0.1, 0.2], "safe"),  # far in front of the opening
        (list(CAGE.dock_goal) + [0.0], [0.05, 0.05, 0.05, 0.05], "safe"),  # docked region
        ([0.75, 0.0, 0.0, 0.0], [0.02, 0.05, 0.05, 0.05], "unsafe"),  # nose in the back wall
        ([0.4, 0.2, 0.0, 0.0], [0.02, 0.02, 0.02, 0.02], "unsafe"),  # side in the starboard wall
        ([0.5, 0.0, 0.0, 0.0], [0.2, 0.05, 0.05, 0.05], "unknown"),  # some touch the back wall
    ],
)
def test_known_boxes(centre, half, expected):
    lo, hi = _box(centre, half)
    assert box_may_collide(lo, hi, CAGE) == expected
    assert CageCollisionCheck(CAGE).check(lo, hi) == expected


def test_batched_verdicts_match_single_boxes():
    rng = np.random.default_rng(1)
    centres = np.column_stack(
        [
            rng.uniform(-0.6, 1.0, 200),
            rng.uniform(-0.4, 0.4, 200),
            rng.uniform(-0.3, 0.3, 200),
            rng.uniform(-0.5, 0.5, 200),
        ]
    )
    halves = rng.uniform(0.0, 0.1, (200, 4))
    lo = np.zeros((200, 8))
    hi = np.zeros((200, 8))
    lo[:, :4], hi[:, :4] = centres - halves, centres + halves
    codes = box_collision_verdicts(lo, hi, CAGE)
    names = [box_may_collide(a, b, CAGE) for a, b in zip(lo, hi, strict=True)]
    assert [("safe", "unknown", "unsafe")[c] for c in codes] == names
    assert set(names) == {"safe", "unknown", "unsafe"}


def test_bad_boxes_are_rejected():
    lo, hi = _box([0.0, 0.0, 0.0, 0.0], [0.1, 0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="lo > hi"):
        box_may_collide(hi, lo, CAGE)
    lo[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        box_may_collide(lo, hi, CAGE)


@settings(max_examples=150, deadline=None)
@given(
    st.tuples(
        st.floats(-0.4, 1.1), st.floats(-0.45, 0.45), st.floats(-0.3, 0.3), st.floats(-1.6, 1.6)
    ),
    st.tuples(st.floats(0.0, 0.1), st.floats(0.0, 0.1), st.floats(0.0, 0.1), st.floats(0.0, 0.2)),
    st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
)
def test_a_box_around_a_state_never_contradicts_that_state(point, half, position):
    """Any box containing a colliding state is not "safe"; one containing a free state is not
    "unsafe" (the state sits anywhere in the box, boundaries included)."""
    s = np.zeros(8)
    s[:4] = point
    frac = np.asarray(position)
    lo = s.copy()
    hi = s.copy()
    lo[:4] = s[:4] - frac * np.asarray(half)
    hi[:4] = s[:4] + (1.0 - frac) * np.asarray(half)
    verdict = box_may_collide(lo, hi, CAGE)
    if body_collides(s, CAGE):
        assert verdict != "safe"
    else:
        assert verdict != "unsafe"
    # a point box decides exactly, except within rounding of the contact boundary
    point_verdict = box_may_collide(s, s, CAGE)
    assert point_verdict in ("unsafe" if body_collides(s, CAGE) else "safe", "unknown")
