"""Shield decision latency and false-veto rate (issue 7).

`python -m benchmarks shield [--decisions N] [--latency S] [--output FILE]` writes
benchmarks/results/shield.md (or FILE), keeping its hand-written "## " sections; --latency
overrides configs/shield.toml's actuation_latency_s.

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


def _inputs(count: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(count, 8) true states from docking runs, the policy's proposals for them, and the
    (count, 2, 4) commands the runs applied over the two periods before each state (neutral
    before a run's start): what a scheduled shield has sent before such a decision."""
    from policy.actor import load_actor
    from shield.plant import load_profile, load_vehicle
    from shield.plant.simulate import simulate

    actor, params, profile = load_actor(), load_vehicle(), load_profile()
    rng = np.random.default_rng(seed)
    runs = simulate(profile.sample(rng, 64), actor.act, 150, params, record=True)
    # only states of runs still under way: after docking or a collision the vehicle is frozen
    # (no decision is taken there)
    end = np.where(runs.docked_step >= 0, runs.docked_step, 151)
    end = np.minimum(end, np.where(runs.collision_step >= 0, runs.collision_step, 151))
    steps = np.arange(runs.states.shape[1])[None, :]
    under_way = (steps < end[:, None]) & np.all(np.isfinite(runs.states), axis=2)
    run_index, step_index = np.nonzero(under_way)
    chosen = rng.choice(len(run_index), size=count, replace=len(run_index) < count)
    run_index, step_index = run_index[chosen], step_index[chosen]
    padded = np.concatenate([np.zeros((runs.commands.shape[0], 2, 4)), runs.commands], axis=1)
    before = np.stack([padded[run_index, step_index], padded[run_index, step_index + 1]], 1)
    states = runs.states[run_index, step_index]
    return states, actor.act(states), before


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


def _fast_reach_only(shield, states, proposals) -> dict:
    """CPU ms of ONE fast_reach batch per input in a fixed layout (the decision's rows vary
    with the shield's configuration): the proposal then the policy, the proposal then each
    held fallback, each held fallback from step 1; horizon_steps steps."""
    from shield.runtime.fast_reach import fast_reach

    held = [np.asarray(f.command, dtype=float) for f in shield.settings.fallbacks
            if getattr(f, "kind", "held") == "held"]  # fmt: skip
    rows = 1 + 2 * len(held)
    cpu, verified = [], 0
    for state, proposal in zip(states, proposals, strict=True):
        first = np.vstack([proposal] * (1 + len(held)) + held)
        later = np.vstack([proposal] + held + held)
        use_network = np.zeros(rows, dtype=bool)
        use_network[0] = True
        started = time.process_time()
        result = fast_reach(shield.dynamics, shield.network,
                            np.tile(state - HALF_WIDTHS, (rows, 1)),
                            np.tile(state + HALF_WIDTHS, (rows, 1)), first, use_network,
                            shield.settings.horizon_steps, shield.settings.control_period_s,
                            shield.settings.noise_array, shield.collision.hook.check_batch,
                            shield.fast_settings, later_control=later)  # fmt: skip
        cpu.append((time.process_time() - started) * 1e3)
        verified += int(result.verified.sum())
    return {"cpu": np.asarray(cpu), "rows": rows, "verified": verified}


def _option(argv: list[str], name: str, default: str) -> str:
    return argv[argv.index(name) + 1] if name in argv else default


def _warm_up(shield, state: np.ndarray, proposal: np.ndarray) -> None:
    """One untimed decision: the node's start-up work (imports, tracing the plant's jets,
    ~50 ms once) is not a decision's latency; a node does it when it starts."""
    from bus.messages import Command, StateEstimate
    from shield.runtime.decision import DecisionInput

    now = time.monotonic()
    estimate = StateEstimate.around(state, HALF_WIDTHS, stamp=now, seq=0)
    command = Command.from_values(proposal, stamp=now, seq=0, source="policy")
    shield.decide(DecisionInput(estimate, command, now))
    shield.reset()


def _assume_sent(shield, before: np.ndarray, now: float) -> None:
    """Under scheduled actuation, the schedule of a decision in steady operation: the command
    two periods back acting, and the previous one switching in one period after it, at
    now + latency - period (+- the jitter), as the shield's previous decision scheduled it."""
    settings = shield.settings
    if settings.actuation_latency_s <= 0.0:
        return
    shield.assume_acting(before[0])
    switch = now + settings.actuation_latency_s - settings.control_period_s
    jitter = settings.switch_jitter_s
    shield.schedule.record(before[1], switch - jitter, switch + jitter, switch)


def _run(settings, states, proposals, sent_before) -> dict:
    """Decide every (state, proposal); wall and CPU ms, verdict counts, the vetoes."""
    from bus.messages import Command, StateEstimate
    from shield.runtime.decision import DecisionInput, Shield

    shield = Shield(settings)
    wall, cpu, verdicts, vetoes, alarms = [], [], [], [], 0
    _warm_up(shield, states[0], proposals[0])
    for state, proposal, before in zip(states, proposals, sent_before, strict=True):
        shield.reset()  # unrelated inputs: no plan or engaged fallback carries over
        now = time.monotonic()
        _assume_sent(shield, before, now)
        estimate = StateEstimate.around(state, HALF_WIDTHS, stamp=now, seq=0)
        command = Command.from_values(proposal, stamp=now, seq=0, source="policy")
        started = time.process_time()
        decision = shield.decide(DecisionInput(estimate, command, now))
        cpu.append((time.process_time() - started) * 1e3)
        wall.append(decision.compute_ms)
        verdicts.append(decision.verdict)
        alarms += decision.fallback == "neutral_unverified"
        if decision.verdict == "veto" or "deadline" in decision.reason:
            vetoes.append((state - HALF_WIDTHS, state + HALF_WIDTHS, proposal))
    return {"shield": shield, "wall": np.asarray(wall), "cpu": np.asarray(cpu),
            "verdicts": verdicts, "vetoes": vetoes, "alarms": alarms}  # fmt: skip


def _row(engine: str, run: dict, false_vetoes: str) -> str:
    w, c = run["wall"], run["cpu"]
    counts = {v: run["verdicts"].count(v) for v in ("approve", "veto", "fail_closed")}
    return (
        f"| {engine} | {len(w)} | {np.percentile(w, 50):.1f} | {np.percentile(w, 99):.1f} | "
        f"{w.max():.1f} | {np.percentile(c, 50):.1f} | {np.percentile(c, 99):.1f} | "
        f"{c.max():.1f} | "
        f"{counts['approve']} | {counts['veto']} | {counts['fail_closed']} | {run['alarms']} | "
        f"{false_vetoes} |"
    )


def main(argv: list[str] | None = None) -> int:
    import dataclasses

    import torch

    from shield.runtime.settings import load_shield_settings

    argv = sys.argv[1:] if argv is None else argv
    count = int(_option(argv, "--decisions", "1000"))
    baseline = int(_option(argv, "--baseline-decisions", "0"))
    checked = int(_option(argv, "--false-veto-max", "200"))
    output = Path(_option(argv, "--output", str(RESULTS)))
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    settings = load_shield_settings()
    if "--latency" in argv:  # override actuation_latency_s (0: the zero-latency model)
        latency = float(_option(argv, "--latency", "0"))
        settings = dataclasses.replace(settings, actuation_latency_s=latency)
    states, proposals, sent_before = _inputs(count, seed=7)
    load_before = os.getloadavg()
    rows = []
    run = _run(settings, states, proposals, sent_before)
    rng = np.random.default_rng(11)
    vetoes = run["vetoes"]
    sample = [vetoes[i] for i in rng.permutation(len(vetoes))[:checked]]
    false = sum(not _collides_within(run["shield"], lo, hi, p, rng) for lo, hi, p in sample)
    rows.append(_row(settings.engine, run, f"{false} of {len(sample)} checked"))
    if baseline:
        other = "taylor" if settings.engine == "affine" else "affine"
        base = _run(dataclasses.replace(settings, engine=other), states[:baseline],
                    proposals[:baseline], sent_before[:baseline])  # fmt: skip
        rows.append(_row(other, base, "not measured"))
    fixed = _fast_reach_only(run["shield"], states, proposals)
    load_after = os.getloadavg()
    machine = platform.processor() or platform.machine()
    lines = [
        "# Shield decision benchmark",
        "",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M UTC}; machine: {machine}, "
        f"{os.cpu_count()} cores, one core pinned, torch threads 1, OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; one run",
        f"- SHARED machine: load average {load_before[0]:.1f} before, {load_after[0]:.1f} after "
        "(other engineers' work on the same 2 cores): wall times are inflated by the load; "
        "CPU times (process_time) are the figure for one free core",
        f"- horizon N = {settings.horizon_steps}, engine {settings.engine}, substeps "
        f"{settings.substeps}, max_generators {settings.max_generators}, mode {settings.mode}, "
        f"{len(settings.fallbacks)} fallbacks, observation noise {settings.observation_noise[0]}, "
        f"deadline {settings.deadline_ms} ms (wall); interval half-widths {HALF_WIDTHS.tolist()}; "
        f"actuation latency {settings.actuation_latency_s} s (scheduled actuation when > 0: "
        "each input's schedule holds the run's two previous commands, the later one switching "
        "in at now + latency - period, +- the jitter)",
        "- inputs: states along 64 simulated docking runs of the shipped policy from the "
        "operational profile, before each run docks or collides; proposal = the policy's "
        "command at the interval centre",
        "- one untimed warm-up decision before the timed ones: imports and tracing the plant's "
        "jets (~50 ms) happen once when a node starts, not per decision",
        f"- reproduce: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks.bench_shield "
        f"--decisions {count} --baseline-decisions {baseline}`",
        "",
        "| engine | decisions | wall p50 ms | wall p99 | wall max | CPU p50 ms | CPU p99 | CPU max "
        "| approve | veto | fail closed | neutral unverified | false vetoes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"fast_reach alone, fixed batch ({fixed['rows']} rows: the proposal then the policy, "
        "the proposal then each held fallback, each held fallback from step 1; "
        f"{settings.horizon_steps} steps; same inputs): CPU p50 "
        f"{np.percentile(fixed['cpu'], 50):.1f} ms, p99 {np.percentile(fixed['cpu'], 99):.1f}, "
        f"max {fixed['cpu'].max():.1f}; rows verified {fixed['verified']} of "
        f"{fixed['rows'] * len(states)}. Before FAST's 14:00-15:00 changes, measured the same "
        "way on the first 300 of these inputs at load ~8: p50 3.3, p99 26.7, max 31.4 ms, 147 of "
        "2700 rows verified (now, same 300 and load: p50 2.6, p99 37.1 ms, 181 rows: more rows "
        "survive to step 10, where a step costs ~3.5 ms).",
        "",
        "Target: p99 < 20 ms. A false veto: a veto (or deadline fail-closed) for which none of "
        f"{FALSE_VETO_SAMPLES} sampled trajectories (proposal at step 1, then the policy seeing "
        "the state plus an error inside the noise bound) touches the cage within the horizon; "
        "checked on a random subset of the vetoes. Neutral unverified: no candidate verified "
        "(or the deadline passed): neutral and an alarm.",
    ]
    # hand-written "## " sections (earlier work, notes) survive a re-run
    previous = output.read_text() if output.exists() else ""
    kept = previous[previous.index("\n## ") :] if "\n## " in previous else ""
    output.write_text("\n".join(lines) + "\n" + kept)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
