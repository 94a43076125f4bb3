"""MAVLink driver and stub speed: command latency, parse rate, simulation step rate.

`python -m benchmarks mavlink` writes benchmarks/results/mavlink.md.

- submit -> wire: time from `driver.submit_command` until a loopback TCP "vehicle" (in this
  process, own thread) has parsed the MANUAL_CONTROL carrying it (the driver forwards a fresh
  command at once, besides its periodic 20 Hz sends).
- parse: MavlinkCodec.parse throughput on a recorded-like stream of telemetry frames.
- stub step: VehicleSim.step() (plant RK4 + failsafes + collision test) per second, i.e. the
  fastest speed-up the stub can keep at physics_dt_s = 0.01 before MAVLink work.
"""

from __future__ import annotations

import os
import platform
import random
import statistics
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "mavlink.md"


def _latency(samples: int = 60) -> list[float]:
    from drivers.mavlink_driver import DriverSettings, make_driver
    from drivers.mavlink_transport import open_server
    from drivers.mavlink_wire import MavlinkCodec

    server = open_server("tcpin:127.0.0.1:0")
    port = server.local_port
    vehicle = MavlinkCodec(1, 1)
    parsers: dict[object, MavlinkCodec] = {}
    arrivals: dict[int, float] = {}
    stop = threading.Event()

    def serve() -> None:
        next_heartbeat = 0.0
        while not stop.is_set():
            for peer, data in server.recv(0.002):
                parser = parsers.setdefault(peer, vehicle.parser())
                for message in parser.parse(data):
                    if message.get_type() == "MANUAL_CONTROL" and message.x not in arrivals:
                        arrivals[message.x] = time.perf_counter()
            if time.monotonic() >= next_heartbeat:
                next_heartbeat = time.monotonic() + 0.5
                server.send(vehicle.pack(vehicle.mav.heartbeat_encode(12, 3, 129, 19, 4)))

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    out = []
    rng = random.Random(1)
    try:
        settings = DriverSettings(connection=f"tcp:127.0.0.1:{port}", control_rate_hz=20.0)
        with make_driver(settings) as driver:
            driver.wait_heartbeat(5.0)
            for i in range(samples):
                value = (i % 90 + 10) / 100.0 * (1 if i % 2 else -1)
                x = round(1000 * value)
                arrivals.pop(x, None)
                sent = time.perf_counter()
                driver.submit_command(value, 0.0, 0.0, 0.0)
                deadline = sent + 1.0
                while x not in arrivals and time.perf_counter() < deadline:
                    time.sleep(0.0005)
                if x in arrivals:
                    out.append(arrivals[x] - sent)
                driver.submit_command(0.0, 0.0, 0.0, 0.0)
                time.sleep(rng.uniform(0.02, 0.08))  # not phase-locked to the control period
    finally:
        stop.set()
        thread.join(timeout=1.0)
        server.close()
    return out


def _parse_rate(runs: int = 5) -> list[float]:
    from drivers.mavlink_wire import MavlinkCodec

    sender = MavlinkCodec(1, 1)
    frames = []
    for i in range(2000):
        frames.append(sender.pack(sender.mav.attitude_encode(i, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)))
        frames.append(sender.pack(sender.mav.heartbeat_encode(12, 3, 129, 19, 4)))
    stream = b"".join(frames)
    rates = []
    for _ in range(runs):
        receiver = MavlinkCodec(255, 190)
        start = time.perf_counter()
        for offset in range(0, len(stream), 1024):
            receiver.parse(stream[offset : offset + 1024])
        rates.append(len(frames) / (time.perf_counter() - start))
    return rates


def _step_rate(runs: int = 5, steps: int = 2000) -> list[float]:
    from sim_stub.sim_settings import SimSettings
    from sim_stub.vehicle_sim import VehicleSim, load_plant_model

    plant = load_plant_model()
    rates = []
    for _ in range(runs):
        sim = VehicleSim(SimSettings(initial_state=(-5.0, 0, 0, 0, 0, 0, 0, 0)), plant)
        sim.arm(True)
        sim.on_manual_control(255, 1, 500, 0, 500, 0)
        start = time.perf_counter()
        for _ in range(steps):
            sim.step()
        rates.append(steps / (time.perf_counter() - start))
    return rates


def main() -> int:
    latency = _latency()
    parse = _parse_rate()
    step = _step_rate()
    ms = sorted(v * 1000 for v in latency)
    p95 = ms[int(0.95 * (len(ms) - 1))] if ms else float("nan")
    load = os.getloadavg()[0]
    lines = [
        "# MAVLink driver and stub benchmarks",
        "",
        f"- Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; 1-min load average "
        f"at the end {load:.1f}.",
        "- The machine was shared with other work (other engineers' tests and jobs) while "
        "measuring: treat the figures as pessimistic.",
        "",
        "| measurement | runs | median | min | max |",
        "|---|---|---|---|---|",
        f"| submit -> MANUAL_CONTROL parsed by a loopback TCP vehicle [ms] "
        f"| {len(ms)} | {statistics.median(ms):.1f} | {ms[0]:.1f} | {ms[-1]:.1f} (p95 {p95:.1f}) |",
        f"| MavlinkCodec.parse [frames/s] | {len(parse)} | {statistics.median(parse):,.0f} "
        f"| {min(parse):,.0f} | {max(parse):,.0f} |",
        f"| VehicleSim.step (plant RK4 + checks) [steps/s] | {len(step)} "
        f"| {statistics.median(step):,.0f} | {min(step):,.0f} | {max(step):,.0f} |",
        "",
        f"At physics_dt_s = 0.01 the step rate allows a speed-up of about "
        f"{statistics.median(step) * 0.01:.0f} before MAVLink I/O (the CLI caps it at 50).",
        "",
        "Reproduce: `.venv/bin/python -m benchmarks mavlink`.",
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
