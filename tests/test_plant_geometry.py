"""Exact collision and docking geometry: unit cases and an independent polygon reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant.geometry import WALL_NAMES, body_collides, is_docked, load_cage, wall_contacts

CAGE = load_cage()
A, B, C = CAGE.body_half_extents
L, W, H = CAGE.inner_length_m, CAGE.inner_width_m, CAGE.inner_height_m


def state(x=0.0, y=0.0, z=0.0, psi=0.0, u=0.0, v=0.0, w=0.0, r=0.0):
    return np.array([x, y, z, psi, u, v, w, r])


def test_centred_slow_vehicle_inside_is_docked_and_not_colliding():
    s = state(*CAGE.dock_goal)
    assert not body_collides(s, CAGE)
    assert is_docked(s, CAGE)
    assert not is_docked(state(*CAGE.dock_goal, u=0.2), CAGE)  # too fast


def test_vehicle_in_front_of_the_cage_is_neither():
    s = state(x=-1.5, y=0.3)
    assert not body_collides(s, CAGE) and not is_docked(s, CAGE)


def test_docking_needs_the_margin_past_the_opening():
    x_edge = CAGE.dock_margin_m + A
    assert is_docked(state(x=x_edge + 1e-6), CAGE)
    assert not is_docked(state(x=x_edge - 1e-3), CAGE)


@pytest.mark.parametrize(
    ("s", "wall"),
    [
        (state(x=L - A + 1e-9), "back"),
        (state(x=0.4, y=W / 2 - B), "starboard"),
        (state(x=0.4, y=-(W / 2 - B) - 1e-3), "port"),
        (state(x=0.4, z=-(H / 2 - C)), "top"),
        (state(x=0.4, z=H / 2 - C + 0.01), "bottom"),
    ],
)
def test_contact_with_each_wall(s, wall):
    contacts = wall_contacts(s, CAGE)
    assert contacts[WALL_NAMES.index(wall)]
    assert body_collides(s, CAGE)


def test_just_clear_of_the_back_wall():
    assert not body_collides(state(x=L - A - 1e-9), CAGE)


def test_yawed_body_separated_only_by_a_body_axis():
    """At 45 degrees in front of the starboard wall's front corner (0, W/2) the body's
    axis-aligned bounding box overlaps the wall while the body does not: the body-axis
    separation must be found. Moved 0.1 m along its own x axis, it touches the corner."""
    psi = math.pi / 4
    centre = np.array([-0.231, W / 2 - 0.231])
    clear = state(x=centre[0], y=centre[1], psi=psi)
    h = (A + B) * math.cos(psi)  # half extent of the bounding box along x and y
    assert centre[0] + h > 0.0 and centre[1] + h > W / 2  # bounding box overlaps the wall
    assert not body_collides(clear, CAGE)
    assert not _reference_collides(clear)
    e1 = np.array([math.cos(psi), math.sin(psi)])
    moved = centre + 0.1 * e1
    touching = state(x=moved[0], y=moved[1], psi=psi)
    assert body_collides(touching, CAGE)
    assert _reference_collides(touching)


def _corners(cx, cy, psi, hx, hy):
    c, s = math.cos(psi), math.sin(psi)
    return [
        (cx + c * dx - s * dy, cy + s * dx + c * dy)
        for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    ]


def _inside(point, poly):
    """Point in convex polygon (counter-clockwise or clockwise), boundary included."""
    signs = []
    for i in range(4):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % 4]
        signs.append((x2 - x1) * (point[1] - y1) - (y2 - y1) * (point[0] - x1))
    return all(v >= 0 for v in signs) or all(v <= 0 for v in signs)


def _segments_cross(p1, p2, q1, q2):
    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return d1 * d2 <= 0 and d3 * d4 <= 0


def _reference_collides(s) -> bool:
    """Independent test: rectangles overlap iff a vertex lies in the other or edges cross."""
    body = _corners(s[0], s[1], s[3], A, B)
    for centre, half in zip(CAGE.wall_centres, CAGE.wall_half_extents, strict=True):
        if abs(s[2] - centre[2]) > C + half[2]:
            continue
        wall = _corners(centre[0], centre[1], 0.0, half[0], half[1])
        if any(_inside(p, wall) for p in body) or any(_inside(p, body) for p in wall):
            return True
        for i in range(4):
            for j in range(4):
                if _segments_cross(body[i], body[(i + 1) % 4], wall[j], wall[(j + 1) % 4]):
                    return True
    return False


@settings(max_examples=400, deadline=None)
@given(
    st.floats(-0.6, 1.3),
    st.floats(-0.7, 0.7),
    st.floats(-0.5, 0.5),
    st.floats(-math.pi, math.pi),
)
def test_exact_collision_matches_the_polygon_reference(x, y, z, psi):
    s = state(x, y, z, psi)
    assert bool(body_collides(s, CAGE)) == _reference_collides(s)


def test_batched_equals_elementwise():
    rng = np.random.default_rng(0)
    states = np.column_stack(
        [
            rng.uniform(-0.5, 1.2, 500),
            rng.uniform(-0.6, 0.6, 500),
            rng.uniform(-0.4, 0.4, 500),
            rng.uniform(-0.3, 0.3, 500),
            rng.uniform(-0.08, 0.08, (500, 4)),
        ]
    )
    batched = body_collides(states, CAGE)
    docked = is_docked(states, CAGE)
    assert 0 < batched.sum() < 500  # both outcomes occur
    assert docked.sum() > 0
    assert np.array_equal(batched, [bool(body_collides(s, CAGE)) for s in states])
    assert np.array_equal(docked, [bool(is_docked(s, CAGE)) for s in states])
    assert not np.any(docked & batched)  # docked states never touch a wall
    assert body_collides(states.reshape(50, 10, 8), CAGE).shape == (50, 10)


def test_non_finite_state_is_rejected():
    with pytest.raises(ValueError, match="non-finite"):
        body_collides(state(x=float("nan")), CAGE)
