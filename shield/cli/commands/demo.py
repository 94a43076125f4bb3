"""`rovshield demo`: fly docking missions with the whole system, with and without the shield.

Starts the SITL stub, the synthetic camera and every node as separate processes over zenoh
on loopback, flies K missions from initial states drawn from the operational profile (the
same states for both runs), and prints a table (or `--json`); writes the MCAP logs and a
report with plots under --out.

`--vehicle CONNECTION` (hardware in the loop, docs/hil.md): no stub is started; the driver
connects to CONNECTION (a real ArduSub SITL, a bench autopilot) and the synthetic camera
renders from the vehicle's reported pose in a virtual cage that each mission places so that
the vehicle's current pose is the drawn initial pose (shield/demo/hil.py). The results are
marked HIL (table line, `"mode": "hil"` in --json, the report's title).
"""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = "fly K docking missions against the SITL stub, with the shield and without it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--missions", type=int, default=6, help="missions per run (default 6)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the initial states")
    parser.add_argument(
        "--no-shield", action="store_true", help="only the baseline run (proposals unverified)"
    )
    parser.add_argument("--shield-only", action="store_true", help="only the shielded run")
    parser.add_argument("--out", default=None, help="run folder (default runs/demo-<UTC time>)")
    parser.add_argument(
        "--mission-timeout", type=float, default=20.0, help="seconds before a mission times out"
    )
    parser.add_argument(
        "--vehicle",
        default=None,
        help="MAVLink connection of a real vehicle or ArduSub SITL instead of the stub "
        "(tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, /dev/ttyACM0[:BAUD]); "
        "hardware in the loop, see docs/hil.md",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import sys

    from shield.demo.runner import DemoError, run_demo

    if args.missions < 1 or args.missions > 1000:
        print(f"--missions must be in 1..1000, got {args.missions}", file=sys.stderr)
        return 2
    if not 1.0 <= args.mission_timeout <= 600.0:
        print(f"--mission-timeout must be in 1..600 s, got {args.mission_timeout}", file=sys.stderr)
        return 2
    if args.vehicle is not None:
        from drivers.mavlink_transport import TransportError, parse_endpoint

        try:
            endpoint = parse_endpoint(args.vehicle)
        except TransportError as err:
            print(f"--vehicle: {err}", file=sys.stderr)
            return 2
        if endpoint.scheme == "tcpin":
            print(
                f"--vehicle {args.vehicle!r}: tcpin listens like a vehicle does; "
                "connect to the vehicle with tcp:HOST:PORT",
                file=sys.stderr,
            )
            return 2
    if args.no_shield and args.shield_only:
        print("--no-shield and --shield-only exclude each other", file=sys.stderr)
        return 2
    try:
        return run_demo(args)
    except DemoError as err:
        print(f"demo failed: {err}", file=sys.stderr)
        return 1
