"""`rovshield sim`: the SITL stub, a stand-in ArduSub BlueROV2 in front of the cage."""

from __future__ import annotations

import argparse
import json
import math
import sys

NAME = "sim"
HELP = "Run the ArduSub SITL stub (MAVLink on tcp 127.0.0.1:5760 by default)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink",
        default=None,
        metavar="ENDPOINT",
        help="where to speak MAVLink: tcpin:HOST:PORT (default tcpin:127.0.0.1:5760), "
        "udpin:HOST:PORT or udpout:HOST:PORT",
    )
    parser.add_argument("--speedup", type=float, default=None, help="simulated s per wall s")
    parser.add_argument("--seed", type=int, default=None, help="seed (initial spread, noise)")
    parser.add_argument(
        "--initial-state",
        default=None,
        metavar="X,Y,Z,PSI,U,V,W,R",
        help="8 comma-separated numbers: the docking state in the cage frame "
        "(write --initial-state=-1.5,0,0,0,0,0,0,0 when the first is negative)",
    )
    parser.add_argument("--config", default=None, help="sim settings (default configs/sim.toml)")
    parser.add_argument("--signing-key-file", default=None, help="MAVLink 2 signing key file")
    parser.add_argument("--status-file", default=None, help="write the stub's status JSON here")
    parser.add_argument(
        "--duration", type=float, default=None, help="stop after this many wall seconds"
    )
    parser.add_argument("--json", action="store_true", help="print the final status as JSON")


def _fail(message: str) -> int:
    print(f"rovshield sim: {message}", file=sys.stderr)
    return 2


def _parse_state(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--initial-state: {text!r} is not 8 comma-separated numbers") from None
    if len(values) != 8 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--initial-state: need 8 finite numbers, got {text!r}")
    return values


def run(args: argparse.Namespace) -> int:
    from drivers.mavlink_transport import TransportError
    from drivers.mavlink_wire import SigningKeyError
    from shield.plant.config_io import ConfigError
    from sim_stub.runner import run_sim
    from sim_stub.sim_settings import load_sim_settings

    try:
        settings = load_sim_settings(args.config)
        if args.speedup is not None and not (
            math.isfinite(args.speedup) and 0.1 <= args.speedup <= 50
        ):
            raise ValueError(f"--speedup: {args.speedup} is outside [0.1, 50]")
        if args.seed is not None and not 0 <= args.seed < 2**32:
            raise ValueError(f"--seed: {args.seed} is outside [0, 2^32)")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration: {args.duration} must be > 0")
        settings = settings.with_overrides(
            mavlink=args.mavlink,
            speedup=args.speedup,
            seed=args.seed,
            signing_key_file=args.signing_key_file,
            initial_state=_parse_state(args.initial_state) if args.initial_state else None,
        )

        def announce(server) -> None:
            print(
                f"rovshield sim: ArduSub stub on {settings.mavlink} "
                f"(speed-up {settings.speedup:g}, seed {settings.seed})",
                file=sys.stderr,
                flush=True,
            )

        status = run_sim(settings, args.status_file, args.duration, on_ready=announce)
    except (ConfigError, TransportError, SigningKeyError, ValueError) as err:
        return _fail(str(err))
    if args.json:
        print(json.dumps(status))
    else:
        print(f"rovshield sim: stopped at t = {status['sim_time_s']:.2f} s", file=sys.stderr)
    return 0
