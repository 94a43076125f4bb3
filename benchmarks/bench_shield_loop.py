"""The shield in the loop: docking missions with the plant, the shipped actor and Shield.decide.

`python -m benchmarks shield_loop [--missions K] [--scales 1.0,0.5,0.2] [--seed S]
[--steps 200]` writes benchmarks/results/shield_loop.md.

In-process, no bus: every control period the vehicle's true state is observed as an interval
of perception-like half-widths (PERCEPTION_HALF_WIDTHS times a scale) whose mean is offset
from the truth by a uniform draw inside 0.8 of the half-widths (so the truth is always
inside the interval, as perception promises); the actor proposes its command for the mean,
the shield decides, and the plant (RK4, 5 substeps a period) moves under the command sent.
Missions start from the operational profile (configs/profile.toml), seeded. Outcome per
mission: docked, collision or timeout (profile max_steps), with approvals, vetoes by reason,
the time share of every command source and the decision times.

Actuation as the driver does it (Actuator): with scheduled actuation (actuation_latency_s >
0) each command starts acting at its apply_at plus a jitter inside switch_jitter_s, and the
previous one acts until then; collisions are checked at every 20 ms substep, switches
included. `--latency S` overrides actuation_latency_s (0: the proof's zero-latency model,
commands acting at the decision); `--boxes-start` verifies scheduled candidates from the
switch window's boxes (correlated_start = false) instead of the estimate through a prefix.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import re
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "shield_loop.md"
# Perception's interval half-widths near the cage (x y z psi u v w r) [m, rad, m/s, rad/s]:
# the figures issue 7's coordinator measured; a scale multiplies them.
PERCEPTION_HALF_WIDTHS = np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
MEAN_OFFSET_FRACTION = 0.8  # the mean sits within 0.8 half-widths of the truth
# "close" starts: near the opening, misaligned and moving in (outside the operational
# profile), where the bare policy on perception-like estimates hits the cage
CLOSE_LO = np.array([-0.9, -0.35, -0.1, -0.6, 0.1, -0.2, -0.05, -0.2])
CLOSE_HI = np.array([-0.5, 0.35, 0.1, 0.6, 0.6, 0.2, 0.05, 0.2])
# a scheduled command switches at apply_at + a uniform draw within this fraction of the
# shield's switch_jitter_s (inside the bound the proof assumes)
JITTER_FRACTION = 0.8
SUBSTEP_S = 0.02  # RK4 substep of the simulated vehicle; collisions are checked at each


@dataclass
class MissionResult:
    """One mission: outcome "docked" | "collision" | "timeout", steps flown, per-decision
    counts (verdict, reason class, command source) and decision times [ms], and the true
    state and the command sent at every decision."""

    outcome: str
    steps: int
    final_state: np.ndarray
    verdicts: Counter = field(default_factory=Counter)
    veto_reasons: Counter = field(default_factory=Counter)
    sources: Counter = field(default_factory=Counter)
    compute_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    unverified_neutral: int = 0
    states: list[np.ndarray] = field(default_factory=list)
    sent: list[np.ndarray] = field(default_factory=list)


def reason_class(reason: str) -> str:
    """A decision's reason without numbers and step indices (for counting)."""
    head = reason.split(";")[0]
    return re.sub(r"\d+(\.\d+)?", "#", head)[:90]


def command_source(decision) -> str:
    """Which controller's command went out: "policy" (approved) or the fallback's name."""
    if decision.verdict == "approve":
        return "policy"
    return decision.fallback or "?"


class Actuator:
    """When each sent command starts acting on the simulated vehicle, as the driver does it
    (drivers/command_gate.py): a scheduled command (apply_at) at apply_at + a jitter drawn
    inside +- JITTER_FRACTION x the shield's switch_jitter_s; one sent at once (apply_at
    None) on arrival, within switch_jitter_s of its decision (zero latency: at the decision
    itself, as the shield then assumes). A newer command replaces every scheduled one due at
    or after its own instant; the previous command acts until a switch."""

    def __init__(self, rng, jitter: float, scheduled: bool) -> None:
        self.rng, self.jitter, self.scheduled = rng, jitter, scheduled
        self.acting = np.zeros(4)  # the vehicle starts under neutral (the shield is told so)
        self.pending: list[tuple[float, np.ndarray]] = []

    def send(self, command: np.ndarray, now: float, apply_at: float | None) -> None:
        if apply_at is None:
            start = now + (self.rng.uniform(0.0, self.jitter) if self.scheduled else 0.0)
        else:
            start = apply_at + self.rng.uniform(-1.0, 1.0) * JITTER_FRACTION * self.jitter
        self.pending = [p for p in self.pending if p[0] < start] + [(start, command)]

    def fly(self, state: np.ndarray, t0: float, t1: float, params, check) -> np.ndarray:
        """Integrate [t0, t1] through the switches due in it; check(state) per substep."""
        from shield.plant.simulate import MATH_OPS, rk4_period

        t = t0
        while True:
            due = self.pending[0][0] if self.pending else np.inf
            end = min(max(due, t), t1)
            if end > t:
                substeps = max(1, int(np.ceil((end - t) / SUBSTEP_S)))
                state = np.array(rk4_period(list(state), list(self.acting), params, end - t,
                                            substeps, MATH_OPS, on_substep=check))  # fmt: skip
                t = end
            if due <= t1:
                self.acting = self.pending.pop(0)[1]
                continue
            return state


def fly_mission(shield, actor, start, scale, rng, steps, params, cage) -> MissionResult:
    """Fly one mission from `start` (8,) with the shield deciding every period."""
    from bus.messages import Command, StateEstimate
    from shield.plant.geometry import body_collides, is_docked
    from shield.runtime.decision import DecisionInput

    half = scale * PERCEPTION_HALF_WIDTHS
    state = np.asarray(start, dtype=float).copy()
    result = MissionResult("timeout", steps, state)
    actuator = Actuator(rng, shield.settings.switch_jitter_s, shield.scheduled)
    shield.assume_acting(actuator.acting)
    collided = []

    def check(s: list[float]) -> None:  # between sampling instants too (every substep)
        if not collided and body_collides(np.asarray(s)[None], cage)[0]:
            collided.append(True)

    for k in range(steps):
        now = k * 0.1
        mean = state + rng.uniform(-1.0, 1.0, 8) * half * MEAN_OFFSET_FRACTION
        estimate = StateEstimate.around(mean, half, stamp=now, seq=k)
        proposal = Command.from_values(actor.act(mean), stamp=now, seq=k, source="policy")
        cpu_started = time.process_time()
        decision = shield.decide(DecisionInput(estimate, proposal, now))
        result.cpu_ms.append((time.process_time() - cpu_started) * 1e3)
        result.verdicts[decision.verdict] += 1
        result.sources[command_source(decision)] += 1
        result.compute_ms.append(decision.compute_ms)
        if decision.verdict != "approve":
            result.veto_reasons[reason_class(decision.reason)] += 1
        if decision.fallback == "neutral_unverified":
            result.unverified_neutral += 1
        result.states.append(state)
        result.sent.append(np.array(decision.sent.as_tuple()))
        actuator.send(result.sent[-1], now, decision.sent.apply_at)
        state = actuator.fly(state, now, now + 0.1, params, check)
        if collided:
            result.outcome, result.steps = "collision", k + 1
            break
        if is_docked(state[None], cage)[0]:
            result.outcome, result.steps = "docked", k + 1
            break
    result.final_state = state
    return result


def run_missions(
    scale: float,
    missions: int,
    seed: int = 1,
    steps: int | None = None,
    settings=None,
    passthrough: bool = False,
    close: bool = False,
) -> list[MissionResult]:
    """`missions` seeded missions from the operational profile (or the close box) at
    half-width `scale`."""
    from policy.actor import load_actor
    from shield.plant import load_cage, load_profile, load_vehicle
    from shield.runtime.decision import Shield
    from shield.runtime.settings import load_shield_settings

    params, cage, actor, profile = load_vehicle(), load_cage(), load_actor(), load_profile()
    settings = settings if settings is not None else load_shield_settings()
    steps = steps if steps is not None else profile.max_steps
    rng = np.random.default_rng(seed)
    starts = profile.sample(rng, missions)
    if close:
        starts = rng.uniform(CLOSE_LO, CLOSE_HI, size=(missions, 8))
    results = []
    for start in starts:
        shield = Shield(settings, params=params, cage=cage, passthrough=passthrough)
        results.append(fly_mission(shield, actor, start, scale, rng, steps, params, cage))
    return results


def summarise(results: list[MissionResult]) -> dict:
    """Totals over missions: outcomes, decisions, verdicts, sources (time shares), reasons."""
    outcomes = Counter(r.outcome for r in results)
    verdicts, reasons, sources = Counter(), Counter(), Counter()
    for r in results:
        verdicts.update(r.verdicts)
        reasons.update(r.veto_reasons)
        sources.update(r.sources)
    decisions = sum(verdicts.values())
    times = np.concatenate([r.compute_ms for r in results]) if decisions else np.zeros(1)
    cpu = np.concatenate([r.cpu_ms for r in results]) if decisions else np.zeros(1)
    docked_steps = [r.steps for r in results if r.outcome == "docked"]
    return {
        "missions": len(results),
        "docked": outcomes["docked"],
        "collisions": outcomes["collision"],
        "timeouts": outcomes["timeout"],
        "decisions": decisions,
        "verdicts": dict(verdicts),
        "sources": {k: v / max(decisions, 1) for k, v in sources.most_common()},
        "veto_reasons": dict(reasons.most_common(6)),
        "unverified_neutral": sum(r.unverified_neutral for r in results),
        "dock_steps": docked_steps,
        "ms_p50": float(np.percentile(times, 50)),
        "ms_p99": float(np.percentile(times, 99)),
        "ms_max": float(times.max()),
        "cpu_ms_p50": float(np.percentile(cpu, 50)),
        "cpu_ms_p99": float(np.percentile(cpu, 99)),
    }


def _table_row(label: str, s: dict) -> str:
    shares = ", ".join(f"{k} {v:.0%}" for k, v in s["sources"].items())
    steps = f"{min(s['dock_steps'])}-{max(s['dock_steps'])}" if s["dock_steps"] else "-"
    return (
        f"| {label} | {s['missions']} | {s['docked']} | {s['collisions']} | {s['timeouts']} | "
        f"{steps} | {s['verdicts'].get('approve', 0)}/{s['decisions']} | "
        f"{s['unverified_neutral']} | {shares} | {s['cpu_ms_p50']:.0f} / {s['cpu_ms_p99']:.0f} | "
        f"{s['ms_p50']:.0f} / {s['ms_p99']:.0f} |"
    )


def main() -> int:
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(prog="bench_shield_loop", description=__doc__)
    parser.add_argument("--missions", type=int, default=6)
    parser.add_argument("--scales", default="1.0,0.5,0.2")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=None, help="default: profile max_steps")
    parser.add_argument("--no-shield-baseline", action="store_true",
                        help="also fly the same missions unshielded (passthrough)")  # fmt: skip
    parser.add_argument(
        "--close-missions",
        type=int,
        default=0,
        help="also fly this many missions from the close box (CLOSE_LO/HI)",
    )
    parser.add_argument("--plan-steps", type=int, default=None, help="override plan_steps")
    parser.add_argument("--latency", type=float, default=None,
                        help="override actuation_latency_s (0 = off)")  # fmt: skip
    parser.add_argument("--jitter", type=float, default=None, help="override switch_jitter_s")
    parser.add_argument("--hysteresis", type=int, default=None,
                        help="override hysteresis_steps (scheduled actuation)")  # fmt: skip
    parser.add_argument("--boxes-start", action="store_true",
                        help="correlated_start = false (B* start boxes)")  # fmt: skip
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args(sys.argv[1:])
    from shield.runtime.settings import load_shield_settings

    # the harness measures behaviour, not timing on a shared machine: no deadline here
    settings = dataclasses.replace(load_shield_settings(), deadline_ms=1e9)
    if args.plan_steps is not None:
        settings = dataclasses.replace(settings, plan_steps=args.plan_steps)
    if args.latency is not None:
        settings = dataclasses.replace(settings, actuation_latency_s=args.latency)
    if args.jitter is not None:
        settings = dataclasses.replace(settings, switch_jitter_s=args.jitter)
    if args.hysteresis is not None:
        settings = dataclasses.replace(settings, hysteresis_steps=args.hysteresis)
    if args.boxes_start:
        settings = dataclasses.replace(settings, correlated_start=False)
    rows, details = [], []
    started = time.perf_counter()
    cpu_started = time.process_time()
    runs = []
    for scale in (float(s) for s in args.scales.split(",")):
        if args.missions:
            runs.append((scale, "profile", args.missions))
        if args.close_missions:
            runs.append((scale, "close", args.close_missions))
    for scale, starts, missions in runs:
        modes = [("shield", False)] + ([("no shield", True)] if args.no_shield_baseline else [])
        for mode, passthrough in modes:
            label = f"{mode}, {starts} starts"
            results = run_missions(scale, missions, args.seed, args.steps, settings,
                                   passthrough, close=starts == "close")  # fmt: skip
            summary = summarise(results)
            rows.append(_table_row(f"{label}, scale {scale}", summary))
            details.append(f"- {label}, scale {scale}: veto reasons {summary['veto_reasons']}; "
                           f"max decision {summary['ms_max']:.0f} ms")  # fmt: skip
            print(rows[-1], flush=True)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    lines = [
        "# Shield in the loop: docking missions (benchmarks/bench_shield_loop.py)",
        "",
        f"- Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; SHARED with other "
        f"engineers' work while measuring (decision times are upper bounds).",
        f"- Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks shield_loop -- "
        f"--missions {args.missions} --scales {args.scales} --seed {args.seed}"
        f"{' --no-shield-baseline' if args.no_shield_baseline else ''}"
        f"{f' --close-missions {args.close_missions}' if args.close_missions else ''}"
        f"{'' if args.plan_steps is None else f' --plan-steps {args.plan_steps}'}"
        f"{'' if args.latency is None else f' --latency {args.latency}'}"
        f"{'' if args.jitter is None else f' --jitter {args.jitter}'}"
        f"{'' if args.hysteresis is None else f' --hysteresis {args.hysteresis}'}"
        f"{' --boxes-start' if args.boxes_start else ''}`; "
        f"wall {wall:.0f} s, CPU {cpu:.0f} s.",
        f"- Estimate: truth +- scale x {PERCEPTION_HALF_WIDTHS.tolist()}, mean within "
        f"{MEAN_OFFSET_FRACTION} half-widths of the truth; the actor proposes for the mean; "
        f"configs/shield.toml as shipped, no deadline (behaviour, not timing); actuation "
        f"latency {settings.actuation_latency_s} s, switch jitter {settings.switch_jitter_s} s "
        f"(switches drawn within {JITTER_FRACTION} of it).",
        "",
        "| run | missions | docked | collisions | timeouts | dock steps | approvals | "
        "unverified neutral | command time share | decision CPU ms p50 / p99 | wall ms p50 / p99 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *details,
        "",
    ]
    # keep the hand-written sections ("## ..." headings) of an existing results file
    kept = ""
    if args.output.exists():
        old = args.output.read_text()
        kept = old[old.index("\n## ") :] if "\n## " in old else ""
    args.output.write_text("\n".join(lines) + kept)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
