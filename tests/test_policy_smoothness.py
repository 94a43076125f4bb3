"""The shipped actor is smooth: its command varies little over a small box of states.

The runtime shield verifies N steps ahead from a box of states with Taylor models; a policy
whose command jumps across [-1, 1] inside such a box (the earlier bang-bang actor) can never
be verified. These are properties of the shipped weights (policy/weights/TRAINING.md has the
measurements they come from), not timings.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.actor import DEFAULT_ACTOR_PATH, actor_network, load_actor

torch.set_num_threads(1)

# half-widths of the box (x, y, z, psi, u, v, w, r) [m, rad, m/s, rad/s]
BOX_HALF_WIDTH = np.array([0.03, 0.03, 0.02, 0.03, 0.05, 0.05, 0.03, 0.05])
# states on the way into the cage (the approach corridor of the operational profile)
APPROACH_STATES = np.array(
    [
        [x, y, 0.0, psi, 0.2, 0.0, 0.0, 0.0]
        for x in (-2.2, -1.8, -1.5, -1.2)
        for y in (-0.2, 0.0, 0.2)
        for psi in (-0.1, 0.1)
    ]
)
# measured on the shipped actor (TRAINING.md): max spreads 0.002, 0.51, 0.27, 0.26 over these
# states; thresholds with a margin. The earlier bang-bang actor had 1.9, 1.8, 1.7 in sway,
# heave and yaw here and fails this test.
MAX_SPREAD = np.array([0.1, 0.7, 0.4, 0.4])
# the verifier's view: width of the Taylor-model enclosure (order 2, Bernstein order 3) of the
# command over the box; measured at most 0.01, 0.85, 0.39, 0.42 (the bang-bang actor: up to 4.6)
MAX_ENCLOSURE_WIDTH = 1.2


def command_spread(actor, state: np.ndarray, samples: int = 1000, seed: int = 0) -> np.ndarray:
    """max - min of each command component over `samples` uniform states in the box."""
    rng = np.random.default_rng(seed)
    commands = actor.act(state + BOX_HALF_WIDTH * rng.uniform(-1.0, 1.0, (samples, 8)))
    return commands.max(axis=0) - commands.min(axis=0)


def test_command_spread_over_a_small_box_is_small():
    actor = load_actor(DEFAULT_ACTOR_PATH)
    spreads = np.array([command_spread(actor, s) for s in APPROACH_STATES])
    assert np.all(spreads.max(axis=0) <= MAX_SPREAD), spreads.max(axis=0)
    # and it is a real controller, not a constant: the command does change over the box
    assert spreads.max() > 0.02


@pytest.mark.parametrize("state", APPROACH_STATES[::6].tolist())
def test_verifier_encloses_the_command_tightly(state):
    from shield.reach import TaylorModel, bound
    from shield.reach.nn_reach import NetworkReachSettings, propagate_network

    centre = np.asarray(state)
    box = TaylorModel.from_box(centre - BOX_HALF_WIDTH, centre + BOX_HALF_WIDTH, 2)
    enclosure = propagate_network(actor_network(), box, NetworkReachSettings(2, 3, "optimized"))
    lo, hi = (np.asarray(b) for b in bound(enclosure))
    sampled = command_spread(load_actor(), centre)
    assert np.all(hi - lo >= sampled - 1e-9)  # an enclosure (sound) ...
    assert np.all(hi - lo <= MAX_ENCLOSURE_WIDTH), hi - lo  # ... and a tight one
