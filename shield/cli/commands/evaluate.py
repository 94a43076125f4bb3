"""`rovshield evaluate`: docking success, collision rate and time to dock of the shipped policy.

Runs N episodes from initial states drawn from the operational profile (configs/profile.toml,
[initial_state]; with --training-box from [training_initial_state]) with the batched simulator
(shield.plant.simulate: the same dynamics and geometry as the gymnasium env), the policy alone
(no shield). An episode ends docked, in a collision, or as a timeout after max_steps.
"""

from __future__ import annotations

import argparse
import json
import sys

NAME = "evaluate"
HELP = "Evaluate the policy (no shield): docking success, collisions, time to dock."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=200, help="number of episodes (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial states")
    parser.add_argument("--weights", default=None, help="actor.pt (default policy/weights)")
    parser.add_argument(
        "--profile", default=None, help="profile TOML (default configs/profile.toml)"
    )
    parser.add_argument(
        "--training-box",
        action="store_true",
        help="initial states from the policy's training box, not the operational profile",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def evaluate(
    episodes: int,
    seed: int,
    weights: str | None = None,
    profile_path: str | None = None,
    section: str = "initial_state",
) -> dict:
    """The evaluation summary: {"episodes", "docked", "collisions", "timeouts",
    "mean_time_to_dock_s" (None when nothing docked)}."""
    import numpy as np

    from policy.actor import load_actor
    from shield.plant.geometry import load_cage
    from shield.plant.params import load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate

    actor = load_actor(weights)
    profile = load_profile(profile_path, section)
    rng = np.random.default_rng(seed)
    result = simulate(
        profile.sample(rng, episodes),
        actor.act,
        profile.max_steps,
        load_vehicle(),
        dt_control=profile.control_period_s,
        substeps=profile.substeps,
        cage=load_cage(),
        record=False,
        skip_finished=True,
    )
    docked = int(result.docked.sum())
    collisions = int(result.collided.sum())
    times = result.docked_step[result.docked] * profile.control_period_s
    return {
        "episodes": episodes,
        "docked": docked,
        "collisions": collisions,
        "timeouts": episodes - docked - collisions,
        "mean_time_to_dock_s": round(float(times.mean()), 3) if docked else None,
    }


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        print(f"rovshield evaluate: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    section = "training_initial_state" if args.training_box else "initial_state"
    try:
        summary = evaluate(args.episodes, args.seed, args.weights, args.profile, section)
    except (FileNotFoundError, ValueError) as err:
        print(f"rovshield evaluate: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
        return 0
    n = summary["episodes"]
    mean_t = summary["mean_time_to_dock_s"]
    print(f"{'episodes':<22}{n:>8}")
    for key in ("docked", "collisions", "timeouts"):
        print(f"{key:<22}{summary[key]:>8}  {100.0 * summary[key] / n:6.1f} %")
    print(f"{'mean time to dock':<22}{'-' if mean_t is None else f'{mean_t:.2f} s':>8}")
    return 0
