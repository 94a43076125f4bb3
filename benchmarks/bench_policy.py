"""Policy and plant speed: actor step latency (target < 0.2 ms), env step, batched rollouts.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks policy

(OpenBLAS threads fight over the 2 shared cores; one thread is faster for these small matmuls.)

Writes benchmarks/results/policy.md. Medians over repeated runs on a machine shared with
other work (the numbers are upper bounds for an idle machine).
"""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "policy.md"


def _median_time(fn, repeats: int, inner: int) -> tuple[float, float]:
    """(median, max-of-medians-spread) seconds per call over `repeats` timings of `inner` calls."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples), max(samples)


def main() -> int:
    import torch

    torch.set_num_threads(1)
    from policy.actor import load_actor
    from shield.plant.box_check import CageCollisionCheck
    from shield.plant.geometry import load_cage
    from shield.plant.params import load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate
    from sim_stub.env import BlueROVDockEnv

    actor = load_actor()
    obs = np.array([-1.5, 0.1, 0.05, 0.1, 0.2, 0.0, 0.0, 0.0])
    batch = np.tile(obs, (1000, 1))
    rows = []
    median, worst = _median_time(lambda: actor.act(obs), repeats=21, inner=2000)
    rows.append(("actor.act, one observation (8,)", median, worst, "per step", 0.2e-3))
    median, worst = _median_time(lambda: actor.act(batch), repeats=11, inner=200)
    rows.append(("actor.act, batch of 1000", median, worst, "per call", None))

    env = BlueROVDockEnv()
    env.reset(seed=0)
    action = np.zeros(4, dtype=np.float32)

    def env_step() -> None:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=0)

    median, worst = _median_time(env_step, repeats=11, inner=200)
    rows.append(("env.step (RK4 x5 + collision checks)", median, worst, "per step", None))

    profile = load_profile()
    params, cage = load_vehicle(), load_cage()
    check = CageCollisionCheck(cage)
    box_lo = np.array([0.3, -0.05, -0.05, -0.05, 0.0, 0.0, 0.0, 0.0])
    box_hi = box_lo + 0.1
    median, worst = _median_time(lambda: check.check(box_lo, box_hi), repeats=11, inner=200)
    rows.append(
        ("CageCollisionCheck.check, one box (4 yaw pieces)", median, worst, "per box", None)
    )
    many_lo, many_hi = np.tile(box_lo, (1000, 1)), np.tile(box_hi, (1000, 1))
    median, worst = _median_time(lambda: check.check_batch(many_lo, many_hi), repeats=11, inner=5)
    rows.append(("CageCollisionCheck.check_batch, 1000 boxes", median, worst, "per call", None))
    state0 = profile.sample(np.random.default_rng(0), 100_000)
    start = time.perf_counter()
    simulate(state0, actor.act, 10, params, cage=cage, record=False)
    rollout = (time.perf_counter() - start) / 10
    rows.append(
        ("simulate, 10^5 vehicles, one control period", rollout, rollout, "per period", None)
    )
    missions = profile.sample(np.random.default_rng(1), 10_000)
    start = time.perf_counter()
    simulate(
        missions, actor.act, profile.max_steps, params, cage=cage, record=False, skip_finished=True
    )
    full = time.perf_counter() - start
    rows.append(
        ("simulate, 10^4 whole missions (200 steps, skip_finished)", full, full, "per call", None)
    )

    lines = [
        "# Policy and plant benchmarks",
        "",
        f"- date: {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
        f"python {platform.python_version()}, numpy {np.__version__}, torch threads 1",
        "- runs: medians of 21 x 2000 (actor, one obs), 11 x 200 (batch, env), 1 x 10 periods "
        "(simulate), 1 x (missions); the machine was shared with other engineers' work "
        "while measuring.",
        "- command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks policy` "
        f"(this run: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')})",
        f"- load average (1 min) when finished: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores",
        "",
        "| what | median | slowest run | unit | target |",
        "|---|---|---|---|---|",
    ]
    status = 0
    for name, med, slow, unit, target in rows:
        verdict = (
            "" if target is None else ("< 0.2 ms: met" if med < target else "< 0.2 ms: MISSED")
        )
        if target is not None and med >= target:
            status = 1
        lines.append(f"| {name} | {med * 1e3:.4f} ms | {slow * 1e3:.4f} ms | {unit} | {verdict} |")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return status


if __name__ == "__main__":
    raise SystemExit(main())
