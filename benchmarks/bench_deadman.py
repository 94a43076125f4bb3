"""What the dead-man does to a docking vehicle: is neutral thrust safe once a node dies?

`python -m benchmarks deadman [--missions K] [--seed S] [--hold-s 0.3] [--coast-s 15]` writes
benchmarks/results/deadman.md.

The loop benchmark's shielded missions (bench_shield_loop.run_missions: K missions from the
operational profile, perception-like intervals, commands acting at their scheduled instants).
Every true state along them is a moment at which a node could die. From each, the plant (RK4,
the shield's model) is flown with the command last sent held for the driver's dead-man
timeout and then neutral thrust for `coast_s`, as the driver does when approved commands stop
(drivers/command_gate.py). Outcomes: the body touches the cage (collision), docks, or neither.
Two modes of ArduSub are compared:

- MANUAL (the mission mode): neutral means no thrust; the vehicle is 2 N positively
  buoyant (configs/bluerov2.toml) and rises.
- depth hold, idealised: the same with the net buoyancy set to 0, standing in for ALT_HOLD's
  depth controller holding the depth at zero pilot input (the SITL stub's PD loop is not
  modelled here: the figure is what perfect depth hold would give). The driver asks for
  ALT_HOLD when its dead-man fires (drivers/deadman_hold.py): this is the shipped behaviour
  when the shield (or the bus) dies. A dead policy leaves the shield sending verified
  fallbacks; a dead perception leaves it without an estimate, so once its committed plans run
  out it sends unverified neutral in MANUAL, and after 0.3 s of that the driver holds depth
  too (drivers/deadman_hold.UnverifiedNeutralWatch; the third table).

Contacts are split by where the vehicle was when the node died (the body's front along x,
against the opening at x = 0) and report the speed at contact.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from benchmarks.bench_shield_loop import run_missions

RESULTS = Path(__file__).resolve().parent / "results" / "deadman.md"
CONTROL_PERIOD_S = 0.1
# Where the vehicle is when the node dies, by the body's front x [m] (opening at x = 0).
REGIONS = (("approach, front x < -0.3 m", -np.inf, -0.3), ("at the opening", -0.3, 0.05),
           ("inside, front x >= 0.05 m", 0.05, np.inf))  # fmt: skip


def shielded_states(missions: int, seed: int, steps: int):
    """True states (M, 8) and sent commands (M, 4) along `missions` shielded missions (the
    loop benchmark's missions, configs/shield.toml as shipped), and the missions' outcomes."""
    from shield.plant import load_cage, load_vehicle
    from shield.runtime.settings import load_shield_settings

    settings = dataclasses.replace(load_shield_settings(), deadline_ms=1e9)
    results = run_missions(1.0, missions, seed, steps, settings)
    states = np.array([s for r in results for s in r.states])
    commands = np.array([c for r in results for c in r.sent])
    return states, commands, [r.outcome for r in results], load_vehicle(), load_cage()


def dead_man_outcomes(states, commands, cage, hold_s: float, phases):
    """Fly every state with its command held `hold_s` (under the first phase's parameters),
    then neutral through `phases`, a sequence of (VehicleParams, seconds) flown one after the
    other (e.g. MANUAL for a while, then depth hold). Returns collided, docked (M,) and the
    speed at contact (M,)."""
    from shield.plant.simulate import simulate

    hold_periods = int(round(hold_s / CONTROL_PERIOD_S))
    current = np.array(states, dtype=float)
    collided = np.zeros(len(states), dtype=bool)
    docked = np.zeros(len(states), dtype=bool)
    speed = np.zeros(len(states))
    for index, (params, seconds) in enumerate(phases):
        held = hold_periods if index == 0 else 0
        periods = held + int(round(seconds / CONTROL_PERIOD_S))
        period = {"k": 0}

        def dead_man(batch: np.ndarray, held: int = held, period: dict = period) -> np.ndarray:
            k = period["k"]
            period["k"] += 1
            return commands if k < held else np.zeros((len(batch), 4))

        going = ~(collided | docked)
        result = simulate(current, dead_man, periods, params, cage=cage, record=True)
        rows = np.arange(len(current))
        contact_step = np.clip(result.collision_step, 0, periods)
        contact_speed = np.linalg.norm(result.states[rows, contact_step, 4:7], axis=1)
        speed = np.where(going & result.collided, contact_speed, speed)
        collided |= going & result.collided
        docked |= going & result.docked
        current = result.final_states
    return collided, docked, speed


def _table(states, collided, docked, speed, cage) -> list[str]:
    front_x = states[:, 0] + float(cage.body_half_extents[0])
    rows = []
    for name, lo, hi in (("all states", -np.inf, np.inf), *REGIONS):
        mask = (front_x >= lo) & (front_x < hi)
        n, hits = int(mask.sum()), int((collided & mask).sum())
        speeds = speed[collided & mask]
        speed_text = f"{np.median(speeds):.2f} / {speeds.max():.2f}" if hits else "-"
        share = f"{100 * hits / n:.0f} %" if n else "-"
        rows.append(f"| {name} | {n} | {hits} ({share}) | {int((docked & mask).sum())} | "
                    f"{speed_text} |")  # fmt: skip
    return rows


def main() -> int:
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(prog="bench_deadman", description=__doc__)
    parser.add_argument("--missions", type=int, default=4)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--hold-s", type=float, default=0.3, help="the driver's dead-man timeout")
    parser.add_argument("--coast-s", type=float, default=15.0)
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(sys.argv[1:])
    started = time.perf_counter()
    states, commands, outcomes, params, cage = shielded_states(args.missions, args.seed, args.steps)
    header = "| node dies | states | cage contact | docked | contact speed m/s median / max |"
    lines = [
        "# Dead-man: neutral thrust after a node dies (benchmarks/bench_deadman.py)",
        "",
        f"- Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; shared with other work "
        "(only outcomes are reported, no timings).",
        f"- Command: `.venv/bin/python -m benchmarks deadman -- --missions {args.missions} "
        f"--seed {args.seed} --hold-s {args.hold_s} --coast-s {args.coast_s}`; "
        f"{time.perf_counter() - started:.0f} s for the missions.",
        f"- Shielded missions (profile starts, perception-like intervals at scale 1.0): "
        f"{', '.join(outcomes)}; {len(states)} states. From each: the command sent held "
        f"{args.hold_s} s (dead-man timeout), then neutral for {args.coast_s} s.",
        "",
    ]
    depth_hold = dataclasses.replace(params, net_buoyancy_n=0)
    unverified_s = 0.3  # configs: the driver's node.unverified_hold_s (drivers/node.py)
    for mode, phases in (
        (
            "neutral in MANUAL: no thrust, 2 N buoyant (what a dead perception gave before the "
            "driver held depth on the shield's unverified neutral)",
            [(params, args.coast_s)],
        ),
        (
            "neutral in depth hold, idealised as net buoyancy 0 (a dead shield: the driver's "
            "dead-man asks for ALT_HOLD)",
            [(depth_hold, args.coast_s)],
        ),
        (
            f"a dead perception, shipped: the shield's unverified neutral in MANUAL for "
            f"{unverified_s} s, then the driver's depth hold (idealised as above)",
            [(params, unverified_s), (depth_hold, args.coast_s - unverified_s)],
        ),
    ):
        collided, docked, speed = dead_man_outcomes(states, commands, cage, args.hold_s, phases)
        lines += [f"## {mode}", "", header, "|---|---|---|---|---|",
                  *_table(states, collided, docked, speed, cage), ""]  # fmt: skip
    args.output.write_text("\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
