"""`rovshield train`: retrain the TD3 docking policy and export actor.pt / actor.onnx."""

from __future__ import annotations

import argparse
import json
import sys

NAME = "train"
HELP = "Train the TD3 docking policy (stable-baselines3) and export the actor."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--timesteps", type=int, default=60_000, help="environment steps (default 60000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of TD3 and the env")
    parser.add_argument("--out", default=None, help="output folder (default policy/weights)")
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=0,
        help="also export the actor every N steps into OUT/checkpoints/step_N (0: never)",
    )
    parser.add_argument("--progress", action="store_true", help="print rates every 50 episodes")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    if args.timesteps < 1:
        print(f"rovshield train: --timesteps must be >= 1, got {args.timesteps}", file=sys.stderr)
        return 2
    from policy.actor import WEIGHTS_DIR
    from policy.train import TrainSettings, train

    if args.checkpoint_every < 0:
        print("rovshield train: --checkpoint-every must be >= 0", file=sys.stderr)
        return 2
    settings = TrainSettings(
        timesteps=args.timesteps, seed=args.seed, checkpoint_every=args.checkpoint_every
    )
    result = train(settings, args.out or WEIGHTS_DIR, progress=args.progress and not args.json)
    summary = {
        "timesteps": settings.timesteps,
        "seed": settings.seed,
        "episodes": len(result.episodes),
        "wall_time_s": round(result.wall_time_s, 1),
        "actor_pt": str(result.actor_pt),
        "actor_onnx": str(result.actor_onnx),
        "training_curve": str(result.curve_png),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        for key, value in summary.items():
            print(f"{key:<16}{value}")
    return 0
