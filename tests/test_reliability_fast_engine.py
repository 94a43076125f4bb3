"""The affine reliability engine: the docking box test, and verified cells against simulation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import load_cage
from shield.plant.geometry import is_docked
from shield.reliability.fast_engine import box_docked

CAGE = load_cage()


def _points(lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator, k: int) -> np.ndarray:
    """k uniform points of the box plus its two extreme corners and all-mixed corners."""
    u = rng.uniform(size=(k, 8))
    corners = rng.integers(0, 2, size=(64, 8)).astype(float)
    return lo + (hi - lo) * np.vstack([u, corners, np.zeros((1, 8)), np.ones((1, 8))])


@settings(max_examples=300, deadline=None)
@given(
    centre=st.tuples(
        st.floats(0.2, 0.7),
        st.floats(-0.15, 0.15),
        st.floats(-0.2, 0.2),
        st.floats(-3.5, 3.5),
        st.floats(-0.15, 0.15),
        st.floats(-0.15, 0.15),
        st.floats(-0.15, 0.15),
        st.floats(-1, 1),
    ),
    radius=st.lists(st.floats(0.0, 0.1), min_size=8, max_size=8),
    seed=st.integers(0, 2**31),
)
def test_a_docked_box_has_only_docked_states(centre, radius, seed):
    lo = np.asarray(centre) - np.asarray(radius)
    hi = np.asarray(centre) + np.asarray(radius)
    if box_docked(lo[None], hi[None], CAGE)[0]:
        assert np.all(is_docked(_points(lo, hi, np.random.default_rng(seed), 200), CAGE))


def test_box_docked_accepts_a_small_box_at_the_goal_and_rejects_one_at_the_opening():
    goal = np.array([*CAGE.dock_goal, 0.0, 0.0, 0.0, 0.0, 0.0])
    r = np.full(8, 0.01)
    at_opening = goal.copy()
    at_opening[0] = CAGE.dock_margin_m + CAGE.body_half_extents[0]  # straddles the margin
    too_fast = goal.copy()
    too_fast[4] = CAGE.dock_max_speed_m_s
    lo = np.stack([goal - r, at_opening - r, too_fast - r])
    hi = np.stack([goal + r, at_opening + r, too_fast + r])
    np.testing.assert_array_equal(box_docked(lo, hi, CAGE), [True, False, False])
    # near the side wall: docked when straight, not once yawed (the footprint widens in y)
    side = np.array([goal - r, goal + r])
    side[:, 1] = [0.11, 0.13]
    assert box_docked(side[:1], side[1:], CAGE)[0]
    side[:, 3] = [0.2, 0.22]
    assert not box_docked(side[:1], side[1:], CAGE)[0]
    assert not is_docked(side[0], CAGE)


@pytest.fixture(scope="module")
def mission_cells():
    """12 cells around states from the plant's OP, verified over the whole mission."""
    import torch

    torch.set_num_threads(1)
    from policy.actor import actor_network
    from shield.plant import BlueROVDynamics, CageCollisionCheck, load_vehicle
    from shield.plant.profile import load_profile
    from shield.reliability.docking import load_reliability_config
    from shield.reliability.fast_engine import fast_verify_cells
    from shield.runtime.fast_reach import FastReachSettings

    config = load_reliability_config()  # the shipped settings, as `rovshield reliability` runs
    centres = load_profile().sample(np.random.default_rng(0), 12)
    radius = np.full(8, 0.003)
    lo, hi = centres - radius, centres + radius
    result = fast_verify_cells(
        BlueROVDynamics(load_vehicle()),
        actor_network(),
        CageCollisionCheck(CAGE),
        lo,
        hi,
        config.steps,
        0.1,
        FastReachSettings(
            substeps=config.integration_substeps,
            max_generators=config.max_generators,
            control_symbols=config.control_symbols,
            mode=config.mode,
        ),
        max_width=config.max_width_m,
        record_boxes=True,
    )
    return lo, hi, result


def test_verified_mission_cells_dock_without_contact_in_simulation(mission_cells):
    from policy.actor import load_actor
    from shield.plant import load_vehicle
    from shield.plant.simulate import simulate

    lo, hi, result = mission_cells
    verified = np.flatnonzero(result.verified)
    # the engine proves whole missions (this could fail: the old engine proved none)
    assert verified.size >= 6, result.reasons
    rng = np.random.default_rng(3)
    for i in verified:
        assert result.reasons[i] == "" and result.docked_step[i] >= 1
        starts = _points(lo[i], hi[i], rng, 48)
        sim = simulate(starts, load_actor().act, 200, load_vehicle(), 0.1, 5, CAGE, record=True)
        assert not sim.collided.any(), f"cell {i}: a verified cell's trajectory touched the cage"
        # every run docks (no timeout), no later than the step at which the whole box docked
        assert sim.docked.all() and np.all(sim.docked_step <= result.docked_step[i])
        # the boxes at the sampling instants contain the runs until they dock (frozen after)
        for k in range(1, int(result.docked_step[i]) + 1):
            flying = sim.docked_step >= k
            x = sim.states[flying, k]
            assert np.all(result.end_lower[i, k - 1] <= x) and np.all(
                x <= result.end_upper[i, k - 1]
            ), f"cell {i}, step {k}: a simulated state is outside the reach box"


def test_unverified_cells_say_where_the_proof_stopped(mission_cells):
    _, _, result = mission_cells
    for i in np.flatnonzero(~result.verified):
        assert "at step" in result.reasons[i]
        assert result.docked_step[i] == -1 and result.steps_done[i] >= 1


def test_end_boxes_contain_simulated_states_with_many_substeps_and_few_generators():
    """Many substeps and a small generator budget: the case where compacting inside a period
    (reordering the state's generators under the period's command) let states escape."""
    from policy.actor import actor_network, load_actor
    from shield.plant import BlueROVDynamics, CageCollisionCheck, load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate
    from shield.reliability.fast_engine import fast_verify_cells
    from shield.runtime.fast_reach import FastReachSettings

    centre = load_profile().sample(np.random.default_rng(0), 1)[0]
    lo, hi = centre - 0.003, centre + 0.003
    result = fast_verify_cells(
        BlueROVDynamics(load_vehicle()),
        actor_network(),
        CageCollisionCheck(CAGE),
        lo[None],
        hi[None],
        12,
        0.1,
        FastReachSettings(substeps=8, max_generators=24),
        record_boxes=True,
    )
    assert result.steps_done[0] == 12  # far from the cage: every step proven
    starts = _points(lo, hi, np.random.default_rng(3), 400)
    sim = simulate(starts, load_actor().act, 12, load_vehicle(), 0.1, 5, CAGE, record=True)
    for k in range(1, 13):
        x = sim.states[:, k]
        assert np.all(result.end_lower[0, k - 1] <= x) and np.all(x <= result.end_upper[0, k - 1])
