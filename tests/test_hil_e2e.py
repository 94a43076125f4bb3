"""End to end, hardware in the loop: `rovshield demo --vehicle` against a separate vehicle process.

Our stub plays ArduSub SITL: `rovshield sim` in its own process on a free loopback port, with
the vehicle far from the stub's own cage and turned, so that the virtual cage is a real
transform of the vehicle's NED pose. The demo starts no stub; its camera renders from the
telemetry. Checked: the virtual-cage states on sim/truth are one rigid motion of the stub's
own pose (so frames come from the reported pose), perception's estimate tracks them, the
commands move the stub's vehicle, and the mission ends with an outcome in the log.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from shield.recorder.flightlog import read_flight_logs
from sim_stub.process import free_port

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
# The stub's vehicle: 10 m behind and 3 m beside its own cage, turned 0.4 rad (stub frame = NED).
STUB_START = (-10.0, 3.0, 0.0, 0.4, 0.0, 0.0, 0.0, 0.0)
SEED = 24  # its drawn start (-1.97, -0.13, 0.04, 0.01) has the marker in view


class StatusTrace:
    """Polls the stub's status file: (monotonic time, state (8,), applied command (4,)).

    A status is read up to 0.15 s after the stub wrote it; its simulated time runs with the
    wall clock (speed-up 1), so its monotonic time is sim time + the smallest seen lag."""

    def __init__(self, path: Path) -> None:
        self.path, self.rows, self._stop = path, [], threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while not self._stop.is_set():
            try:
                status = json.loads(self.path.read_text())
                row = (status["sim_time_s"], status["state"], status["applied_command"])
                self.rows.append((time.monotonic(), *row))
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)

    def stop(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._stop.set()
        self._thread.join(timeout=2.0)
        read_at, sim_times, states, commands = (np.array(c) for c in zip(*self.rows, strict=True))
        times = sim_times + np.min(read_at - sim_times)
        return times, states, commands


def decoded(readouts, suffix: str) -> list[dict]:
    return [json.loads(m.data) for r in readouts for m in r.messages if m.topic.endswith(suffix)]


@pytest.mark.timeout(170)
def test_demo_with_vehicle_flies_the_stub_through_its_reported_pose(tmp_path) -> None:
    port, status = free_port("tcp"), tmp_path / "stub-status.json"
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    start_arg = "--initial-state=" + ",".join(str(v) for v in STUB_START)
    stub_command = [sys.executable, "-m", "shield.cli", "sim", "--mavlink"]
    stub_command += [f"tcpin:127.0.0.1:{port}", start_arg, "--status-file", str(status)]
    stub = subprocess.Popen(
        stub_command, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 30.0
        while not status.exists():
            assert stub.poll() is None, stub.stderr.read().decode()
            assert time.monotonic() < deadline, "the stub wrote no status in 30 s"
            time.sleep(0.05)
        trace = StatusTrace(status)
        demo = subprocess.run(
            [sys.executable, "-m", "shield.cli", "demo", "--vehicle", f"tcp:127.0.0.1:{port}"]
            + ["--missions", "1", "--seed", str(SEED), "--no-shield", "--mission-timeout", "12"]
            + ["--json", "--out", str(tmp_path / "demo")],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=150,
        )
        times, stub_states, stub_commands = trace.stop()
    finally:
        stub.terminate()
        stub.wait(timeout=10)
    assert demo.returncode == 0, demo.stderr[-3000:]
    summary = json.loads(demo.stdout)
    assert summary["mode"] == "hil" and summary["vehicle"] == f"tcp:127.0.0.1:{port}"
    run = summary["no_shield"]
    assert run["hil"] is True and run["missions"] == 1 and "shield" not in summary
    outcomes = {"docked": run["docked"], "collision": run["collisions"], "timeout": run["timeouts"]}
    assert sum(outcomes.values()) == 1
    assert "hardware in the loop" in Path(summary["report"]).read_text()

    logs = read_flight_logs(run["log"])
    events = decoded(logs, "/mission")
    assert [e["event"] for e in events] == ["start", "end"]
    start, end = events
    assert outcomes[end["outcome"]] == 1  # the logged end is the reported outcome
    truth = [t for t in decoded(logs, "/sim/truth") if t["mission_id"] == start["mission_id"]]
    assert len(truth) > 50
    virtual = np.array([t["state"] for t in truth])
    stamps = np.array([t["stamp"] for t in truth])
    # The cage was placed so that the vehicle's reported pose was the drawn one.
    np.testing.assert_allclose(virtual[0, :4], start["initial_state"][:4], atol=1e-6)

    # One rigid motion maps the stub's own pose onto every virtual-cage state of the mission.
    inside = (stamps > times[0]) & (stamps < times[-1])
    assert inside.sum() > 50
    stub_at = np.column_stack(
        [np.interp(stamps[inside], times, stub_states[:, i]) for i in range(4)]
    )
    turn = stub_at[:, 3] - virtual[inside, 3]
    heading = math.atan2(np.mean(np.sin(turn)), np.mean(np.cos(turn)))
    assert np.max(np.abs(np.angle(np.exp(1j * (turn - heading))))) < 0.02  # measured ~0.002
    c, s = math.cos(heading), math.sin(heading)
    rotated = virtual[inside, :2] @ np.array([[c, s], [-s, c]])  # rows: R(h) [x, y]
    offsets = stub_at[:, :2] - rotated
    depth_offsets = stub_at[:, 2] - virtual[inside, 2]
    assert np.max(np.linalg.norm(offsets - offsets.mean(axis=0), axis=1)) < 0.03  # ~0.003
    assert np.ptp(depth_offsets) < 0.03

    # Commands reach the stub: it was driven, and it moved (in the virtual cage too).
    assert np.max(np.abs(stub_commands)) > 0.2
    assert np.ptp(virtual[:, 0]) > 0.3

    # Perception, seeing only frames rendered from the reported pose, tracks it.
    estimates = [e for e in decoded(logs, "/perception/estimate") if e["valid"]]
    errors = []
    for e in estimates:
        i = int(np.argmin(np.abs(stamps - e["stamp"])))
        if abs(stamps[i] - e["stamp"]) < 1e-6:  # an estimate at a frame's pose sample
            errors.append(np.abs(np.array(e["mean"][:4]) - virtual[i, :4]))
    assert len(errors) >= 20
    median = np.median(np.array(errors), axis=0)
    # Measured medians ~0.007 m, 0.013 m, 0.001 m, 0.005 rad.
    assert median[0] < 0.05 and median[1] < 0.08 and median[2] < 0.02 and median[3] < 0.05
