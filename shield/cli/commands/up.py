"""`rovshield up`: start the on-vehicle nodes as processes from a launch file; Ctrl-C stops them.

Nodes start in the launch file's order (configs/launch.toml: router first) and stop in reverse
order on Ctrl-C / SIGTERM (each gets SIGTERM, then SIGKILL after stop_timeout_s). A node that
exits by itself is reported on stderr and NOT restarted; with on_exit = "stop_all" (the
default) the others are stopped too and `up` exits 1. Exit 0 after a requested stop in which
every node exited cleanly. `--json` prints one object with each node's exit code at the end.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

NAME = "up"
HELP = "Start the on-vehicle nodes from a launch file (configs/launch.toml); Ctrl-C stops them."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--launch", default=None, help="launch file (default configs/launch.toml)")
    parser.add_argument("--bus", default=None, help="bus config (overrides the launch file's)")
    parser.add_argument("--only", default=None, help="comma-separated node names to start")
    parser.add_argument("--json", action="store_true", help="print one JSON object at the end")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from bus.config import ConfigError, load_bus_config, repo_root
    from bus.launch import Supervisor, load_launch_file
    from shield.cli.commands.node import NODE_MAINS

    path = Path(args.launch) if args.launch else repo_root() / "configs" / "launch.toml"
    try:
        launch = load_launch_file(path, tuple(NODE_MAINS))
        if args.only:
            wanted = [name.strip() for name in args.only.split(",") if name.strip()]
            missing = sorted(set(wanted) - {n.name for n in launch.nodes})
            if missing:
                raise ConfigError(f"--only: {missing} not in {path}")
            launch = replace(launch, nodes=tuple(n for n in launch.nodes if n.name in wanted))
        bus = Path(args.bus) if args.bus else launch.bus
        load_bus_config(bus)  # refuse a bad bus config before starting anything
    except ConfigError as error:
        print(f"rovshield up: {error}", file=sys.stderr)
        return 2

    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    supervisor = Supervisor(launch, bus=bus)
    failed: list[tuple[str, int]] = []
    try:
        supervisor.start(stop_requested=stop.is_set)
        names = ", ".join(n.spec.name for n in supervisor.running)
        print(f"rovshield up: started {names}; Ctrl-C stops them", file=sys.stderr)
        while not stop.wait(0.2):
            for name, code in supervisor.exited():
                failed.append((name, code))
                print(
                    f"rovshield up: node {name} exited with code {code}; it is NOT restarted",
                    file=sys.stderr,
                )
            if failed and launch.on_exit == "stop_all":
                print(
                    "rovshield up: stopping the other nodes (on_exit = stop_all)", file=sys.stderr
                )
                break
            if not supervisor.alive():
                break
    finally:
        codes = supervisor.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    clean = not failed and all(code == 0 for code in codes.values())
    if args.json:
        print(json.dumps({"nodes": codes, "failed": dict(failed), "clean": clean}))
    else:
        print(f"rovshield up: stopped: {codes}", file=sys.stderr)
    return 0 if clean else 1
