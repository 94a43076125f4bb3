"""The camera and perception nodes as processes over zenoh on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bus import keys
from bus.config import load_bus_config
from bus.messages import Frame, SimTruth, StateEstimate
from bus.pubsub import Publisher, Subscriber
from bus.session import open_session
from bus.testing import free_tcp_port, write_bus_config

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"


def start_node(name: str, config: Path, bus_path: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "shield.cli", "node", name, "--config", str(config)]
        + ["--bus", str(bus_path), "--log-level", "WARNING"],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def test_nodes_turn_sim_truth_into_a_valid_covering_estimate(tmp_path: Path) -> None:
    bus_path = write_bus_config(tmp_path, free_tcp_port(), connect_timeout_s=10)
    bus = load_bus_config(bus_path)
    truth_state = np.array([-1.4, 0.08, 0.04, 0.1, 0.0, 0.0, 0.0, 0.0])
    received: list = []
    with open_session(bus, "router", router=True), open_session(bus, "observer") as observer:
        Subscriber(
            observer,
            keys.key(bus.vehicle, keys.PERCEPTION_ESTIMATE),
            StateEstimate,
            received.append,
        )
        truth = Publisher(observer, keys.key(bus.vehicle, keys.SIM_TRUTH), SimTruth)
        frames = Publisher(observer, keys.key(bus.vehicle, keys.CAMERA_FRAME), Frame)
        camera = start_node("camera", CONFIGS / "camera.toml", bus_path)
        perception = start_node("perception", CONFIGS / "perception.toml", bus_path)
        try:
            deadline = time.monotonic() + 30.0
            while time.monotonic() < deadline:
                truth.put(
                    SimTruth(
                        stamp=time.monotonic(),
                        seq=truth.next_seq(),
                        state=truth_state.tolist(),
                        collided=False,
                        docked=False,
                    )
                )
                if sum(r.message.valid for r in received) >= 5:
                    break
                assert camera.poll() is None and perception.poll() is None
                time.sleep(0.1)
            valid = [r.message for r in received if r.message.valid]
            assert len(valid) >= 5, [r.message for r in received[-3:]]
            last = valid[-1]
            lower, upper = np.array(last.lower), np.array(last.upper)
            assert np.all(lower <= truth_state) and np.all(truth_state <= upper)
            assert abs(last.mean[0] - truth_state[0]) < 0.05
            # A frame of the wrong size: the node answers with an invalid estimate, lives on.
            count = len(received)
            frames.put(
                Frame(
                    stamp=time.monotonic(),
                    seq=10**6,
                    width=32,
                    height=16,
                    encoding="mono8",
                    data=bytes(512),
                )
            )
            frames.put_raw(b"\x00 not a frame")
            time.sleep(1.0)
            assert perception.poll() is None
            later = [r.message for r in received[count:]]
            assert any(not m.valid for m in later)
        finally:
            stop(camera)
            stop(perception)
    assert camera.returncode == 0, camera.stderr.read().decode()[-2000:]
    assert perception.returncode == 0, perception.stderr.read().decode()[-2000:]


def test_bad_node_configs_exit_2_naming_the_problem(tmp_path: Path, capsys) -> None:
    from shield.cli import main

    bad = tmp_path / "perception.toml"
    bad.write_text(
        (CONFIGS / "perception.toml").read_text().replace("coverage = 0.999", "coverage = 3")
    )
    (tmp_path / "camera.toml").write_text((CONFIGS / "camera.toml").read_text())
    (tmp_path / "cage.toml").write_text((CONFIGS / "cage.toml").read_text())
    assert main(["node", "perception", "--config", str(bad)]) == 2
    assert "interval.coverage" in capsys.readouterr().err
    camera = tmp_path / "camera.toml"
    camera.write_text(camera.read_text().replace('kind = "synthetic"', 'kind = "opencv"'))
    from drivers.camera import gstreamer_available

    if not gstreamer_available():  # with GStreamer the UDP source would open and wait
        assert main(["node", "camera", "--config", str(camera)]) == 2
        assert "GStreamer" in capsys.readouterr().err
