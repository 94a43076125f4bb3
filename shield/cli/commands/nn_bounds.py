"""`rovshield nn-bounds`: sound output bounds of a network over an input box.

    rovshield nn-bounds NETWORK --input "lo:hi,lo:hi,..." [--format polar|onnx|torch]
        [--taylor-order K] [--bernstein-order D] [--mode optimized|polar] [--json]

Prints one line per output (`u_i in [lower, upper]`), or with --json exactly one object
{"lower": [...], "upper": [...], "seconds": s, "mode": ..., "taylor_order": K,
 "bernstein_order": D, "interval_lower": [...], "interval_upper": [...], "network": ...,
 "finite": bool}. Exit codes: 0 bounds found, 1 bounds not finite (overflow: no bound),
2 bad input (unreadable network, malformed box).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

NAME = "nn-bounds"
HELP = "sound bounds of a network's outputs over an input box (Taylor models + Bernstein)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("network", metavar="NETWORK", help="network file")
    parser.add_argument(
        "--input",
        required=True,
        metavar="BOX",
        help='input box "lo:hi,lo:hi,..." (one interval per input; "v" means v:v)',
    )
    parser.add_argument(
        "--format", choices=("polar", "onnx", "torch"), default=None, help="default: by suffix"
    )
    parser.add_argument(
        "--activations",
        default=None,
        help="comma-separated activations, for a torch state_dict (e.g. relu,relu,tanh)",
    )
    parser.add_argument("--taylor-order", type=int, default=2, metavar="K")
    parser.add_argument("--bernstein-order", type=int, default=1, metavar="D")
    parser.add_argument("--mode", choices=("optimized", "polar"), default="optimized")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


class BoxError(ValueError):
    """A malformed --input box."""


def parse_box(text: str) -> tuple[list[float], list[float]]:
    """Parse "lo:hi,lo:hi,..." into (lower, upper) lists; raises BoxError saying what is wrong."""
    lower, upper = [], []
    parts = text.split(",")
    for index, part in enumerate(parts):
        pieces = part.strip().split(":")
        if len(pieces) not in (1, 2) or not all(p.strip() for p in pieces):
            raise BoxError(f"input {index}: {part.strip()!r} is not 'lo:hi'")
        try:
            values = [float(p) for p in pieces]
        except ValueError:
            raise BoxError(f"input {index}: {part.strip()!r} is not a number pair") from None
        if not all(math.isfinite(v) for v in values):
            raise BoxError(f"input {index}: {part.strip()!r} is not finite")
        lo, hi = values[0], values[-1]
        if lo > hi:
            raise BoxError(f"input {index}: lower {lo} > upper {hi}")
        lower.append(lo)
        upper.append(hi)
    return lower, upper


def _fail(message: str) -> int:
    print(f"rovshield nn-bounds: error: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from shield.reach.interval_propagation import interval_bounds
    from shield.reach.loaders import load_network
    from shield.reach.network import NetworkFormatError
    from shield.reach.nn_reach import NetworkReachSettings, network_output_bounds

    try:
        settings = NetworkReachSettings(args.taylor_order, args.bernstein_order, args.mode)
    except ValueError as error:
        return _fail(str(error))
    try:
        lower, upper = parse_box(args.input)
    except BoxError as error:
        return _fail(f"--input: {error}")
    activations = args.activations.split(",") if args.activations else None
    try:
        network = load_network(args.network, args.format, activations=activations)
    except NetworkFormatError as error:
        return _fail(str(error))
    if len(lower) != network.n_inputs:
        return _fail(
            f"--input has {len(lower)} intervals, the network {args.network} takes "
            f"{network.n_inputs} inputs"
        )
    lo, hi = np.array([lower]), np.array([upper])
    start = time.perf_counter()
    out_lo, out_hi = network_output_bounds(network, lo, hi, settings)
    seconds = time.perf_counter() - start
    ibp_lo, ibp_hi = interval_bounds(network, lo, hi)
    finite = bool(np.all(np.isfinite(out_lo)) and np.all(np.isfinite(out_hi)))
    if args.json:
        print(
            json.dumps(
                {
                    "lower": _floats(out_lo[0]),
                    "upper": _floats(out_hi[0]),
                    "seconds": seconds,
                    "mode": settings.mode,
                    "taylor_order": settings.taylor_order,
                    "bernstein_order": settings.bernstein_order,
                    "interval_lower": _floats(ibp_lo[0]),
                    "interval_upper": _floats(ibp_hi[0]),
                    "network": str(args.network),
                    "architecture": network.describe(),
                    "finite": finite,
                }
            )
        )
    else:
        print(f"network {args.network}: {network.describe()}")
        columns = (out_lo[0], out_hi[0], ibp_lo[0], ibp_hi[0])
        rows = zip(*(c.tolist() for c in columns), strict=True)
        for i, (a, b, ia, ib) in enumerate(rows):
            print(f"u{i} in [{a!r}, {b!r}]  (interval propagation [{ia!r}, {ib!r}])")
        print(
            f"{settings.mode} mode, Taylor order {settings.taylor_order}, Bernstein order "
            f"{settings.bernstein_order}: {seconds * 1e3:.3f} ms"
        )
    if not finite:
        print("rovshield nn-bounds: bounds are not finite (overflow): no bound", file=sys.stderr)
        return 1
    return 0


def _floats(values) -> list[float | None]:
    """JSON-safe floats (non-finite -> null)."""
    return [float(v) if math.isfinite(v) else None for v in values]
