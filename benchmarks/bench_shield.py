"""Shield decision latency and false-veto rate (issue 7).

`python -m benchmarks shield [--decisions N]` writes benchmarks/results/shield.md.

Realistic inputs: states along simulated docking runs of the shipped policy from the
operational profile, each turned into an observation interval of perception-like half-widths
(HALF_WIDTHS below) around the true state, with the policy's own proposal for the interval's
centre. Each decision verifies N = horizon_steps steps (configs/shield.toml) on one core.
False veto: a veto for which 10^4 trajectories sampled from the interval (the proposal at
step 1, then the policy seeing the state plus an error inside the noise bound) never touch
the cage within the horizon.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "shield.md"
HALF_WIDTHS = np.array([0.03, 0.03, 0.02, 0.03, 0.05, 0.05, 0.03, 0.05])
FALSE_VETO_SAMPLES = 10_000


def _inputs(count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(count, 8) true states from docking runs, and the policy's proposals for them."""
    from policy.actor import load_actor
    from shield.plant import load_profile, load_vehicle
    from shield.plant.simulate import simulate

    actor, params, profile = load_actor(), load_vehicle(), load_profile()
    rng = np.random.default_rng(seed)
    runs = simulate(profile.sample(rng, 64), actor.act, 150, params, record=True)
    states = runs.states.reshape(-1, 8)
    states = states[np.all(np.isfinite(states), axis=1)]
    chosen = states[rng.choice(len(states), size=count, replace=len(states) < count)]
    return chosen, actor.act(chosen)


def _collides_within(shield, lo, hi, proposal, rng) -> bool:
    """Does any of FALSE_VETO_SAMPLES sampled trajectories hit the cage within the horizon?"""
    from shield.plant.simulate import simulate
    from shield.reach.network import network_forward

    x0 = rng.uniform(lo, hi, size=(FALSE_VETO_SAMPLES, 8))
    noise = shield.settings.noise_array
    step = {"k": 0}

    def controller(states: np.ndarray) -> np.ndarray:
        step["k"] += 1
        if step["k"] == 1:
            return np.tile(proposal, (len(states), 1))
        seen = states + rng.uniform(-noise, noise, size=states.shape)
        return network_forward(shield.network, seen)

    result = simulate(
        x0, controller, shield.settings.horizon_steps, shield.params, cage=shield.cage
    )
    return bool(result.collided.any())


def main(argv: list[str] | None = None) -> int:
    import torch

    from bus.messages import Command, StateEstimate
    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    argv = sys.argv[1:] if argv is None else argv
    count = int(argv[argv.index("--decisions") + 1]) if "--decisions" in argv else 1000
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    settings = load_shield_settings()
    shield = Shield(settings)
    states, proposals = _inputs(count, seed=7)
    times, verdicts, vetoes = [], [], []
    for state, proposal in zip(states, proposals, strict=True):
        now = time.monotonic()
        estimate = StateEstimate(
            stamp=now,
            seq=0,
            mean=tuple(state),
            covariance=tuple(map(tuple, np.diag(HALF_WIDTHS**2))),
            lower=tuple(state - HALF_WIDTHS),
            upper=tuple(state + HALF_WIDTHS),
            valid=True,
            age_s=0.0,
        )
        command = Command.from_values(proposal, stamp=now, seq=0, source="policy")
        decision = shield.decide(DecisionInput(estimate, command, now))
        times.append(decision.compute_ms)
        verdicts.append(decision.verdict)
        if decision.verdict == "veto":
            vetoes.append((state - HALF_WIDTHS, state + HALF_WIDTHS, proposal))
    rng = np.random.default_rng(11)
    false_vetoes = sum(not _collides_within(shield, lo, hi, p, rng) for lo, hi, p in vetoes)
    t = np.asarray(times)
    counts = {v: verdicts.count(v) for v in ("approve", "veto", "fail_closed")}
    machine = platform.processor() or platform.machine()
    p50, p99 = np.percentile(t, 50), np.percentile(t, 99)
    lines = [
        "# Shield decision benchmark",
        "",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M UTC}; machine: {machine}, "
        f"{os.cpu_count()} cores, one core pinned, torch threads 1; {count} decisions, one run",
        f"- horizon N = {settings.horizon_steps}, Taylor order {settings.taylor_order}, "
        f"Bernstein order {settings.bernstein_order}, mode {settings.mode}; "
        f"interval half-widths {HALF_WIDTHS.tolist()}",
        "- reproduce: `.venv/bin/python -m benchmarks shield --decisions 1000`",
        "",
        "| p50 ms | p99 ms | max ms | approve | veto | fail closed (deadline) | false vetoes |",
        "|---|---|---|---|---|---|---|",
        f"| {p50:.1f} | {p99:.1f} | {t.max():.1f} | {counts['approve']} | {counts['veto']} | "
        f"{counts['fail_closed']} | {false_vetoes} of {len(vetoes)} |",
        "",
        "Target: p99 < 20 ms. A false veto: none of 10^4 sampled trajectories collides.",
    ]
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
