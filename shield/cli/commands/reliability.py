"""`rovshield reliability LOGS...`: flight logs in, probability of failure (with evidence) out."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

NAME = "reliability"
HELP = "Offline reliability from MCAP flight logs: OP, partitions and verified cells, pfd vs MC."

DEFAULT_SYSTEM = "shield.reliability.docking:docking_system"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOGS", help="MCAP files or directories")
    parser.add_argument("--out", default="reliability-report", help="report directory")
    parser.add_argument(
        "--radius",
        default="0.005",
        help="half-width of the cells around mission starts (and Monte Carlo draws): one number"
        " or 8 comma-separated (the verifier proves whole missions from cells of ~0.005)",
    )
    parser.add_argument("--grid", type=int, default=None, help="grid cells per component instead")
    parser.add_argument("--executor", choices=("local", "ray", "serial"), default="local")
    parser.add_argument("--address", default=None, help="Ray cluster address (with ray)")
    parser.add_argument("--workers", type=int, default=None, help="local processes (all cores)")
    parser.add_argument("--mc-samples", type=int, default=1000, help="Monte Carlo runs (0: none)")
    parser.add_argument("--profile", choices=("kde", "gmm"), default="kde", help="OP model")
    parser.add_argument("--bandwidth", default="scott", help="scott, silverman, cv or a factor")
    parser.add_argument(
        "--split-budget",
        type=int,
        default=8,
        help="verifier boxes per cell: an unknown cell is bisected until it has spent these",
    )
    parser.add_argument(
        "--estimate",
        choices=("partitions", "cells", "verified-mc"),
        default="partitions",
        help="which estimate pfd / pfd_upper report: 'partitions' (OP mass of coarse partitions"
        " x the share of their sampled sub-cells not proven safe), 'cells' (OP mass of"
        " verified cells: the formal certified mass) or 'verified-mc' (the Monte Carlo draws"
        " each proven safe or counted failing); all are in the report",
    )
    parser.add_argument(
        "--subcells",
        type=int,
        default=None,
        help="sub-cells of the partitions estimate (default: [partitions] subcells in the config)",
    )
    parser.add_argument("--no-partitions", action="store_true", help="skip the partitions estimate")
    parser.add_argument(
        "--no-verified-mc",
        action="store_true",
        help="do not verify a cell around every Monte Carlo draw (saves mc-samples cells)",
    )
    parser.add_argument("--bootstrap", type=int, default=200, help="bootstrap replicates")
    parser.add_argument("--confidence", type=float, default=0.95, help="one-sided level")
    parser.add_argument("--cache", default=None, help="cache of finished cells (OUT/cache)")
    parser.add_argument("--system", default=DEFAULT_SYSTEM, help="MODULE:FACTORY of the system")
    parser.add_argument(
        "--config", default=None, help="system config (default configs/reliability.toml)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _fail(message: str) -> int:
    print(f"rovshield reliability: {message}", file=sys.stderr)
    return 2


def _parse_radius(text: str) -> float | tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--radius: {text!r} is not a number or a comma-separated list") from None
    if len(values) not in (1, 8) or not all(math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"--radius: need 1 or 8 finite values >= 0, got {text!r}")
    return values[0] if len(values) == 1 else values


def _load_system(spec: str, config: str | None):
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"--system: expected MODULE:FACTORY, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"--system: cannot load {spec!r}: {exc}") from None
    return factory() if config is None else factory(config)


def run(args: argparse.Namespace) -> int:
    from shield.reliability.assess import AssessmentSettings, assess
    from shield.reliability.estimate import EstimateSettings
    from shield.reliability.executor import ExecutorSettings
    from shield.reliability.partition_estimate import load_partition_settings
    from shield.reliability.profile import ProfileSettings
    from shield.reliability.report import summary, write_report

    try:
        radius = _parse_radius(args.radius)
        bandwidth: str | float = args.bandwidth
        if bandwidth not in ("scott", "silverman", "cv"):
            try:
                bandwidth = float(bandwidth)
            except ValueError:
                raise ValueError(
                    f"--bandwidth: {args.bandwidth!r} is not a rule or a number"
                ) from None
        if args.grid is not None and args.grid < 1:
            raise ValueError(f"--grid: need >= 1 cells per component, got {args.grid}")
        if args.mc_samples < 0:
            raise ValueError(f"--mc-samples: need >= 0, got {args.mc_samples}")
        if args.estimate == "verified-mc" and (args.no_verified_mc or args.mc_samples == 0):
            raise ValueError("--estimate verified-mc needs Monte Carlo draws (--mc-samples > 0)")
        if args.estimate == "partitions" and args.no_partitions:
            raise ValueError("--estimate partitions cannot go with --no-partitions")
        if args.subcells is not None and args.subcells < 0:
            raise ValueError(f"--subcells: need >= 0, got {args.subcells}")
        partitions = None
        if not args.no_partitions:
            partitions = load_partition_settings(args.config)
            if args.subcells is not None:
                partitions = replace(partitions, subcells=args.subcells)
        if args.address is not None and args.executor != "ray":
            raise ValueError("--address only applies with --executor ray")
        out = Path(args.out)
        settings = AssessmentSettings(
            radius=radius,
            grid=args.grid,
            split_budget=args.split_budget,
            mc_samples=args.mc_samples,
            verified_mc=not args.no_verified_mc,
            reported=args.estimate,
            partitions=partitions,
            profile=ProfileSettings(method=args.profile, bandwidth=bandwidth),
            estimate=EstimateSettings(confidence=args.confidence, bootstrap=args.bootstrap),
            executor=ExecutorSettings(
                kind=args.executor,
                workers=args.workers,
                address=args.address,
                cache_dir=Path(args.cache) if args.cache else out / "cache",
                progress=not args.no_progress,
            ),
        )
        system = _load_system(args.system, args.config)
        assessment = assess(args.logs, system, settings)
    except ValueError as exc:
        return _fail(str(exc))
    for p in assessment.logs.problems if assessment.logs else ():
        print(
            f"{p.path}: {p.kind}: {p.detail}" + (" (skipped)" if p.skipped else ""), file=sys.stderr
        )
    report = write_report(assessment, out)
    result = summary(assessment)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"report: {report}")
        print(
            f"missions {result['missions']}, cells {result['cells']}: pfd {result['pfd']:.4g} "
            f"(upper {result['pfd_upper']:.4g}, {args.estimate} estimate); Monte Carlo "
            f"{result['mc_pfd']} (upper {result['mc_pfd_upper']}) from {result['mc_samples']}"
            f" runs; certified safe OP mass {assessment.certified_mass:.4g}"
        )
    return 0
