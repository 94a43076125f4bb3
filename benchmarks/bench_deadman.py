"""What the dead-man does to a docking vehicle: is neutral thrust safe once a node dies?

`python -m benchmarks deadman [--missions K] [--seed S] [--hold-s 0.3] [--coast-s 15]` writes
benchmarks/results/deadman.md.

The loop benchmark's shielded missions (bench_shield_loop.run_missions: K missions from the
operational profile, perception-like intervals, commands acting at their scheduled instants).
Every true state along them is a moment at which a node could die. From each, the plant (RK4,
the shield's model) is flown with the command last sent held for the driver's dead-man
timeout and then neutral thrust for `coast_s`, as the driver does when approved commands stop
(drivers/command_gate.py). Outcomes: the body touches the cage (collision), docks, or neither.
Compared: neutral in MANUAL (no thrust; the vehicle is 2 N positively buoyant,
configs/bluerov2.toml, and rises); ALT_HOLD and POSHOLD at neutral sticks with the SITL stub's
hold laws (sim_stub/holds.py, gains from configs/sim.toml; not ArduSub's own controllers, see
there). The driver asks for POSHOLD when its dead-man fires (a dead shield or bus) and after
0.1 s of the shield's unverified neutral (a dead perception), ALT_HOLD if the vehicle refuses
POSHOLD (drivers/deadman_hold.py). A dead policy leaves the shield sending verified fallbacks.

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


def dead_man_outcomes(states, commands, params, cage, hold_s: float, phases):
    """Fly every state with its command held `hold_s`, then through `phases`, a sequence of
    (mode, seconds) flown one after the other: "MANUAL" (neutral: no thrust), "ALT_HOLD" or
    "POSHOLD" (the stub's hold laws at neutral sticks, sim_stub/holds.py, holding where the
    vehicle was when the mode began). Returns collided, docked and the speed at contact (M,)."""
    from shield.plant.simulate import simulate
    from sim_stub.holds import depth_hold_heave, position_hold_command
    from sim_stub.sim_settings import load_sim_settings

    gains = load_sim_settings().hold_gains
    hold_periods = int(round(hold_s / CONTROL_PERIOD_S))
    current = np.array(states, dtype=float)
    collided = np.zeros(len(states), dtype=bool)
    docked = np.zeros(len(states), dtype=bool)
    speed = np.zeros(len(states))
    for index, (mode, seconds) in enumerate(phases):
        held = hold_periods if index == 0 else 0
        periods = held + int(round(seconds / CONTROL_PERIOD_S))
        target = current[:, :4].copy()
        period = {"k": 0}

        def controller(batch, held=held, period=period, target=target, mode=mode):
            k = period["k"]
            period["k"] += 1
            if k < held:
                return commands
            if k == held:  # the mode begins: hold where the vehicle is now
                target[:] = batch[:, :4]
            if mode == "POSHOLD":
                return position_hold_command(batch, target, gains)
            command = np.zeros((len(batch), 4))
            if mode == "ALT_HOLD":
                command[:, 2] = depth_hold_heave(batch, target[:, 2], gains)
            return command

        going = ~(collided | docked)
        # the hold laws act every control period here (the stub: every physics step)
        result = simulate(current, controller, periods, params, cage=cage, record=True)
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
    manual_s = 0.1 + 0.08  # the driver's node.unverified_hold_s, then its hold announcement
    for title, phases in (
        ("neutral in MANUAL: no thrust, 2 N buoyant (no hold mode at all)",
         [("MANUAL", args.coast_s)]),
        ("ALT_HOLD (depth hold at neutral sticks: the stub's law; the fallback when the "
         "vehicle refuses POSHOLD, e.g. without a DVL)", [("ALT_HOLD", args.coast_s)]),
        ("POSHOLD (position hold, with a DVL: the stub's law) - a dead shield or bus, shipped",
         [("POSHOLD", args.coast_s)]),
        (f"a dead perception, shipped: the shield's unverified neutral in MANUAL for "
         f"{manual_s} s, then POSHOLD", [("MANUAL", manual_s), ("POSHOLD", args.coast_s)]),
    ):  # fmt: skip
        collided, docked, speed = dead_man_outcomes(
            states, commands, params, cage, args.hold_s, phases
        )
        lines += [f"## {title}", "", header, "|---|---|---|---|---|",
                  *_table(states, collided, docked, speed, cage), ""]  # fmt: skip
    args.output.write_text("\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
