"""Helpers for tests and bench set-ups of the bus (loopback only).

    free_tcp_port()                         a free port on 127.0.0.1 (bind port 0)
    write_bus_config(folder, port)          a copy of configs/bus.toml on that port
    running_nodes(folder, [("router", None), ("policy", cfg)])
                                            nodes as processes on a fresh loopback bus; waits
                                            until each one's heartbeat is seen, stops them all
    python -m bus.testing put ...           a separate process that puts on a key as some user

The `put` command is how the ACL tests get a publisher in its own process with its own
credentials: `python -m bus.testing put --user policy --topic shield/command --count 5`.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.config import DEFAULT_BUS_CONFIG

__all__ = ["RunningNodes", "free_tcp_port", "running_nodes", "write_bus_config"]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def write_bus_config(
    folder: str | Path, port: int, *, vehicle: str = "rov0", connect_timeout_s: float = 5.0
) -> Path:
    """configs/bus.toml with the router on tcp/127.0.0.1:<port> (same users and ACL)."""
    text = DEFAULT_BUS_CONFIG.read_text()
    text = text.replace('"tcp/127.0.0.1:7447"', f'"tcp/127.0.0.1:{port}"', 1)
    text = text.replace('vehicle = "rov0"', f'vehicle = "{vehicle}"', 1)
    text = text.replace("connect_timeout_s = 10.0", f"connect_timeout_s = {connect_timeout_s}", 1)
    path = Path(folder) / f"bus-{port}.toml"
    path.write_text(text)
    return path


@dataclass
class RunningNodes:
    """What `running_nodes` yields: the bus config (file and parsed), the supervisor."""

    bus_path: Path
    bus: Any  # bus.config.BusConfig
    supervisor: Any  # bus.launch.Supervisor

    @property
    def env(self) -> dict[str, str]:
        """Environment for further child processes on the same bus."""
        import os

        from bus.config import BUS_CONFIG_ENV

        return dict(os.environ, **{BUS_CONFIG_ENV: str(self.bus_path)})


@contextlib.contextmanager
def running_nodes(
    folder: str | Path,
    nodes: Sequence[tuple[str, str | Path | None]],
    *,
    ready_timeout_s: float = 30.0,
) -> Iterator[RunningNodes]:
    """Run `rovshield node NAME --config CFG` processes on a new bus on a free loopback port.

    nodes: (name, config path or None); include ("router", None) first. Waits until every
    node's Health has been seen on the bus (TimeoutError naming the missing ones, after
    stopping everything), and stops them all (SIGTERM, reverse order) on exit.
    """
    from bus.config import load_bus_config
    from bus.launch import LaunchFile, NodeSpec, Supervisor
    from bus.messages import Health
    from bus.pubsub import Subscriber
    from bus.session import open_session

    bus_path = write_bus_config(folder, free_tcp_port())
    bus = load_bus_config(bus_path)
    specs = tuple(NodeSpec(name, Path(cfg) if cfg else None) for name, cfg in nodes)
    supervisor = Supervisor(LaunchFile(nodes=specs, bus=bus_path), bus=bus_path)
    supervisor.start()
    try:
        seen: set[str] = set()
        with open_session(bus, "observer") as session:
            sub = Subscriber(
                session,
                f"rov/{bus.vehicle}/health/*",
                Health,
                lambda r: seen.add(r.message.node),
            )
            deadline = time.monotonic() + ready_timeout_s
            wanted = {name for name, _ in nodes}
            while not wanted <= seen:
                exited = supervisor.exited()
                if exited or time.monotonic() > deadline:
                    raise TimeoutError(
                        f"nodes not up: {sorted(wanted - seen)}; exited: {exited or 'none'}"
                    )
                time.sleep(0.05)
            sub.close()
        yield RunningNodes(bus_path=bus_path, bus=bus, supervisor=supervisor)
    finally:
        supervisor.stop()


def _put(args: argparse.Namespace) -> int:
    from bus import keys
    from bus.config import load_bus_config
    from bus.messages import Command
    from bus.pubsub import Publisher
    from bus.session import BusConnectError, open_session

    bus = load_bus_config(args.bus)
    try:
        session = open_session(bus, args.user)
    except BusConnectError as error:
        print(f"connect failed: {error}", file=sys.stderr)
        return 3
    with session:
        publisher = Publisher(session, keys.key(bus.vehicle, args.topic), Command)
        deadline = time.monotonic() + args.wait_s
        while not publisher.has_subscribers() and time.monotonic() < deadline:
            time.sleep(0.02)
        for i in range(args.count):
            if args.raw is not None:
                publisher.put_raw(args.raw.encode())
            else:
                publisher.put(
                    Command.neutral(
                        stamp=time.monotonic(),
                        seq=publisher.next_seq(),
                        source=f"{args.source}-{i}",
                    )
                )
            time.sleep(args.period_s)
        time.sleep(0.2)  # let the last puts leave before the session closes
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bus.testing")
    sub = parser.add_subparsers(dest="command", required=True)
    put = sub.add_parser("put", help="put neutral Commands (or raw bytes) on a topic")
    put.add_argument("--bus", default=None)
    put.add_argument("--user", required=True)
    put.add_argument("--topic", required=True)
    put.add_argument("--count", type=int, default=5)
    put.add_argument("--period-s", type=float, default=0.02)
    put.add_argument("--wait-s", type=float, default=3.0, help="wait this long for a subscriber")
    put.add_argument("--source", default="test")
    put.add_argument("--raw", default=None, help="put these bytes instead of a Command")
    args = parser.parse_args(argv)
    return _put(args)


if __name__ == "__main__":
    sys.exit(main())
