"""Helpers for tests and bench set-ups of the bus (loopback only).

    free_tcp_port()                         a free port on 127.0.0.1 (bind port 0)
    write_bus_config(folder, port)          a copy of configs/bus.toml on that port
    python -m bus.testing put ...           a separate process that puts on a key as some user

The `put` command is how the ACL tests get a publisher in its own process with its own
credentials: `python -m bus.testing put --user policy --topic shield/command --count 5`.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

from bus.config import DEFAULT_BUS_CONFIG

__all__ = ["free_tcp_port", "write_bus_config"]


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
