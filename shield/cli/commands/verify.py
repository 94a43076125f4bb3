"""`rovshield verify SPEC.json`: closed-loop reachability of a `rovshield-reach/1` spec.

Exit codes: 0 verified, 1 violated or unknown, 2 bad spec or arguments.
With --json, one object on stdout: {"name", "verdict", "reason", "seconds", "steps":
[{"step": k, "lower": [...], "upper": [...]}, ...] (k = 0 is the initial set, states in the
spec's order; a non-finite bound is null), "counterexample": {...} or null}.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

NAME = "verify"
HELP = "verify a closed-loop reachability spec (rovshield-reach/1)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="spec file (rovshield-reach/1 JSON)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", metavar="OUT.png", help="draw reach boxes over trajectories")
    parser.add_argument(
        "--plot-states",
        metavar="A,B",
        help="the two states to plot (default: the first two of the spec)",
    )
    parser.add_argument(
        "--split-budget",
        type=int,
        default=0,
        metavar="N",
        help="split the initial set when unknown, analysing at most N boxes (default 0: off)",
    )
    parser.add_argument("--mode", choices=("optimized", "polar"), default="optimized")
    parser.add_argument("--order", type=int, help="Taylor order (default: spec hint or 4)")
    parser.add_argument("--substeps", type=int, help="integration sub-steps per period (2^k)")


def _finite_list(values: Any) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def _fail(message: str) -> int:
    print(f"rovshield verify: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from shield.reach.spec import SpecError, load_spec

    if args.split_budget < 0:
        return _fail("--split-budget must be >= 0")
    if args.order is not None and not 1 <= args.order <= 12:
        return _fail("--order must be in 1..12")
    if args.substeps is not None and args.substeps < 1:
        return _fail("--substeps must be >= 1")
    try:
        spec = load_spec(args.spec)
        problem = spec.to_problem()
    except SpecError as error:
        return _fail(str(error))
    plot_states = (0, min(1, len(spec.states) - 1))
    if args.plot_states:
        names = args.plot_states.split(",")
        unknown = [n for n in names if n not in spec.states]
        if len(names) != 2 or unknown:
            return _fail(f"--plot-states: two of {', '.join(spec.states)}, got {args.plot_states}")
        plot_states = (spec.states.index(names[0]), spec.states.index(names[1]))
    settings = spec.reach_settings(args.mode, args.order, args.substeps)

    from shield.reach.closed_loop import reach
    from shield.reach.refine import reach_with_splitting

    if args.split_budget > 0:
        outcome = reach_with_splitting(problem, settings, args.split_budget)
        verdict, lower, upper, seconds = (
            outcome.verdict,
            outcome.lower,
            outcome.upper,
            outcome.seconds,
        )
    else:
        result = reach(problem, settings)
        verdict, lower, upper, seconds = result.verdict, result.lower, result.upper, result.seconds
    counterexample = getattr(verdict, "counterexample", None)
    if args.plot:
        from shield.verify_plot import plot_reach

        plot_reach(args.plot, spec, problem, lower, upper, plot_states, counterexample)
    if args.json:
        document = {
            "name": spec.name,
            "verdict": verdict.name,
            "reason": getattr(verdict, "reason", None),
            "seconds": seconds,
            "steps": [
                {"step": k, "lower": _finite_list(lower[k]), "upper": _finite_list(upper[k])}
                for k in range(lower.shape[0])
            ],
            "counterexample": None if counterexample is None else counterexample.to_json(),
        }
        print(json.dumps(document, allow_nan=False))
    else:
        print(f"{spec.name}: {verdict.name} in {seconds:.3f} s ({lower.shape[0] - 1} steps)")
        if hasattr(verdict, "reason"):
            print(f"  reason: {verdict.reason}")
        if counterexample is not None:
            print(f"  counterexample: {counterexample.property} at step {counterexample.step}, "
                  f"from {list(map(float, counterexample.initial_state))}")  # fmt: skip
        final = lower.shape[0] - 1
        for i, state in enumerate(spec.states):
            print(f"  step {final} {state}: [{lower[final, i]:.6g}, {upper[final, i]:.6g}]")
    return 0 if verdict.name == "verified" else 1
