"""Bus speed: codec encode/decode per message type, and put -> callback latency via the router.

`python -m benchmarks bus` writes benchmarks/results/bus.md.

- codec: encode + decode (the full check of every field) of a StateEstimate, a Command, a
  ShieldDecision with 10 reach boxes and a 60 kB JPEG Frame (the camera node's default).
- latency: a router session and two client sessions in this process (separate zenoh
  transports over TCP on 127.0.0.1, user/password and ACL on, exactly as the nodes run):
  time from Publisher.put(Command) in one client until the typed Subscriber's callback in
  the other has the decoded message; and the same for a StateEstimate.
"""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "bus.md"


def _messages() -> dict[str, object]:
    from bus.messages import Command, Frame, ShieldDecision, StateEstimate

    command = Command(stamp=1.0, seq=1, surge=0.3, sway=-0.1, heave=0.05, yaw=0.2, source="policy")
    return {
        "StateEstimate": StateEstimate(
            stamp=1.0,
            seq=1,
            mean=[0.1 * i for i in range(8)],
            covariance=[[0.01 * (i == j) for j in range(8)] for i in range(8)],
            lower=[0.1 * i - 0.05 for i in range(8)],
            upper=[0.1 * i + 0.05 for i in range(8)],
            valid=True,
            age_s=0.02,
        ),
        "Command": command,
        "ShieldDecision (10 boxes)": ShieldDecision(
            stamp=1.0,
            seq=1,
            verdict="approve",
            reason="verified",
            proposed=command,
            sent=command,
            verified=True,
            reach_lower=[[-2.0 + 0.1 * k] * 8 for k in range(10)],
            reach_upper=[[-1.9 + 0.1 * k] * 8 for k in range(10)],
            compute_ms=5.0,
        ),
        "Frame (60 kB JPEG)": Frame(
            stamp=1.0, seq=1, width=640, height=480, encoding="jpeg", data=os.urandom(60_000)
        ),
    }


def _codec_us(message: object, repeats: int) -> list[float]:
    from bus.codec import decode, encode

    out = []
    for _ in range(repeats):
        started = time.perf_counter()
        decode(encode(message), type(message))
        out.append((time.perf_counter() - started) * 1e6)
    return out


def _latency_ms(message_factory: object, message_type: type, samples: int) -> list[float]:
    from bus import keys
    from bus.config import load_bus_config
    from bus.pubsub import Publisher, Subscriber
    from bus.session import open_session
    from bus.testing import free_tcp_port, write_bus_config

    folder = tempfile.mkdtemp(prefix="bench-bus-")
    bus = load_bus_config(write_bus_config(folder, free_tcp_port()))
    arrived = threading.Event()
    arrivals: list[float] = []

    def on_message(_received: object) -> None:
        arrivals.append(time.perf_counter())
        arrived.set()

    out = []
    key = keys.key(bus.vehicle, keys.POLICY_PROPOSAL)
    with (
        open_session(bus, "router", router=True),
        open_session(bus, "policy") as sender,
        open_session(bus, "shield") as receiver,
    ):
        subscriber = Subscriber(receiver, key, message_type, on_message)
        publisher = Publisher(sender, key, message_type)
        deadline = time.monotonic() + 5
        while not publisher.has_subscribers() and time.monotonic() < deadline:
            time.sleep(0.01)
        for i in range(samples + 5):
            arrived.clear()
            message = message_factory(i)  # type: ignore[operator]
            started = time.perf_counter()
            publisher.put(message)
            if arrived.wait(1.0) and i >= 5:  # the first few warm the route up
                out.append((arrivals[-1] - started) * 1e3)
            time.sleep(0.01)
        subscriber.close()
        publisher.close()
    return out


def _row(name: str, values: list[float], unit: str) -> str:
    p99 = statistics.quantiles(values, n=100)[98] if len(values) >= 100 else max(values)
    return (
        f"| {name} [{unit}] | {len(values)} | {statistics.median(values):.3g} | "
        f"{min(values):.3g} | {max(values):.3g} | {p99:.3g} |"
    )


def main() -> int:
    from bus.messages import Command, StateEstimate

    rows = []
    for name, message in _messages().items():
        rows.append(_row(f"encode+decode {name}", _codec_us(message, 300), "us"))
    estimate = _messages()["StateEstimate"]

    def command(i: int) -> Command:
        return Command(stamp=time.monotonic(), seq=i, surge=0.1, sway=0, heave=0, yaw=0, source="b")

    def estimate_at(i: int) -> StateEstimate:
        from dataclasses import replace

        return replace(estimate, stamp=time.monotonic(), seq=i)

    rows.append(_row("put -> decoded callback, Command", _latency_ms(command, Command, 300), "ms"))
    rows.append(
        _row(
            "put -> decoded callback, StateEstimate",
            _latency_ms(estimate_at, StateEstimate, 300),
            "ms",
        )
    )
    load = os.getloadavg()[0]
    text = "\n".join(
        [
            "# Bus benchmarks (codec, loopback latency through the router)",
            "",
            f"- Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; machine: {platform.machine()}, "
            f"{os.cpu_count()} cores, Python {platform.python_version()}; 1-min load average "
            f"at the end {load:.1f}.",
            "- The machine was shared with other work (other engineers' tests and jobs) while "
            "measuring: treat the figures as pessimistic.",
            "- Latency: router + 2 client sessions in one process, separate TCP transports on "
            "127.0.0.1, user/password auth and the ACL on (configs/bus.toml).",
            "",
            "| measurement | runs | median | min | max | p99 |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            "Reproduce: `.venv/bin/python -m benchmarks bus`.",
            "",
        ]
    )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
