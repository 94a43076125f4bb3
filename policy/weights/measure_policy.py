"""Measure an actor as in TRAINING.md: (a) docking rates, (b) command spread over a box,
(c) the shield's N-step verification from that box.

    .venv/bin/python policy/weights/measure_policy.py WEIGHTS [N_SHIELD_STATES]

Prints one JSON object. (b) and (c) use states drawn from the actor's own docking runs
(200 operational-profile episodes, seed 0) and the 24 approach states of
tests/test_policy_smoothness.py. Takes minutes (about 1 s per shield check under load).
"""

from __future__ import annotations

import json
import sys

import numpy as np

# half-widths (x, y, z, psi, u, v, w, r) of the box [m, rad, m/s, rad/s]
BOX_HALF_WIDTH = np.array([0.03, 0.03, 0.02, 0.03, 0.05, 0.05, 0.03, 0.05])
APPROACH_STATES = np.array(
    [
        [x, y, 0.0, psi, 0.2, 0.0, 0.0, 0.0]
        for x in (-2.2, -1.8, -1.5, -1.2)
        for y in (-0.2, 0.0, 0.2)
        for psi in (-0.1, 0.1)
    ]
)


def docking_run_states(actor, n: int, rng: np.random.Generator) -> np.ndarray:
    """n states visited (before docking) by the actor's docked operational episodes."""
    from shield.plant import load_cage, load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate

    profile = load_profile()
    res = simulate(
        profile.sample(rng, 200),
        actor.act,
        profile.max_steps,
        load_vehicle(),
        dt_control=profile.control_period_s,
        substeps=profile.substeps,
        cage=load_cage(),
        record=True,
    )
    pool = np.concatenate([res.states[i, : res.docked_step[i]] for i in np.flatnonzero(res.docked)])
    return pool[rng.choice(len(pool), n, replace=False)]


def shield_figures(shield, actor, states: np.ndarray) -> dict:
    """Verified count and the mean number of steps proven before the proof fails."""
    proven = []
    for s in states:
        outcome = shield.check(s - BOX_HALF_WIDTH, s + BOX_HALF_WIDTH, actor.act(s))
        last = outcome.reason.split()[-1]
        proven.append(10 if outcome.verified else int(last) - 1 if last.isdigit() else 0)
    proven = np.array(proven)
    return {
        "verified": f"{int((proven == 10).sum())}/{len(states)}",
        "mean_proven_steps": round(float(proven.mean()), 2),
    }


def main(weights: str, n_shield: int) -> dict:
    import torch

    from policy.actor import actor_network, load_actor
    from shield.cli.commands.evaluate import evaluate
    from shield.runtime.decision import Shield
    from shield.runtime.settings import load_shield_settings

    torch.set_num_threads(1)
    actor = load_actor(weights)
    rng = np.random.default_rng(0)
    out: dict = {"weights": weights, "evaluate": evaluate(200, 0, weights)}
    states = docking_run_states(actor, 200, rng)
    spreads = []
    for s in states:
        commands = actor.act(s + BOX_HALF_WIDTH * rng.uniform(-1.0, 1.0, (1000, 8)))
        spreads.append(commands.max(axis=0) - commands.min(axis=0))
    spreads = np.array(spreads)
    out["spread_mean"] = np.round(spreads.mean(axis=0), 3).tolist()
    out["spread_median"] = np.round(np.median(spreads, axis=0), 3).tolist()
    out["spread_p90"] = np.round(np.percentile(spreads, 90, axis=0), 3).tolist()
    if n_shield:
        shield = Shield(load_shield_settings(), network=actor_network(weights))
        out["shield_docking_states"] = shield_figures(shield, actor, states[:n_shield])
        out["shield_approach_states"] = shield_figures(shield, actor, APPROACH_STATES)
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 0)))
