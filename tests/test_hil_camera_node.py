"""The camera node process: frames carry their pose's time, for both pose sources."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from bus import keys
from bus.messages import Frame, MissionEvent, SimTruth, Telemetry
from bus.pubsub import Publisher, Subscriber
from bus.session import open_session
from bus.testing import running_nodes
from shield.demo.launch import set_toml_value

pytestmark = pytest.mark.integration

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def camera_config(folder: Path, pose_source: str) -> Path:
    text = set_toml_value(
        (CONFIGS / "camera.toml").read_text(), "synthetic", "pose_source", f'"{pose_source}"'
    )
    text = set_toml_value(text, "synthetic", "hil_config", f'"{CONFIGS / "hil.toml"}"')
    path = folder / "camera.toml"
    path.write_text(text)
    return path


def test_sim_truth_frames_are_stamped_with_the_truth_time(tmp_path) -> None:
    config = camera_config(tmp_path, "sim_truth")
    with running_nodes(tmp_path, [("router", None), ("camera", config)]) as nodes:
        frames: list[Frame] = []
        with open_session(nodes.bus, "observer") as session:
            Subscriber(
                session,
                keys.key(nodes.bus.vehicle, keys.CAMERA_FRAME),
                Frame,
                lambda r: frames.append(r.message),
            )
            truth = Publisher(session, keys.key(nodes.bus.vehicle, keys.SIM_TRUTH), SimTruth)
            stamps = []
            for _ in range(30):
                stamps.append(time.monotonic() - 0.05)  # a state 50 ms old
                state = (-1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                truth.put(
                    SimTruth(
                        stamp=stamps[-1],
                        seq=truth.next_seq(),
                        state=state,
                        collided=False,
                        docked=False,
                    )
                )
                time.sleep(0.1)
            time.sleep(0.3)
    assert len(frames) >= 10
    # Every frame is of one truth sample and carries its time, never the later render time.
    assert all(any(abs(f.stamp - s) < 1e-9 for s in stamps) for f in frames)
    assert len({f.stamp for f in frames}) == len(frames)


def test_telemetry_frames_follow_the_reported_pose_in_the_placed_cage(tmp_path) -> None:
    config = camera_config(tmp_path, "telemetry")
    with running_nodes(tmp_path, [("router", None), ("camera", config)]) as nodes:
        frames: list[Frame] = []
        truths: list[SimTruth] = []
        vehicle = nodes.bus.vehicle
        with open_session(nodes.bus, "observer") as session:
            Subscriber(
                session,
                keys.key(vehicle, keys.CAMERA_FRAME),
                Frame,
                lambda r: frames.append(r.message),
            )
            Subscriber(
                session,
                keys.key(vehicle, keys.SIM_TRUTH),
                SimTruth,
                lambda r: truths.append(r.message),
            )
            telemetry = Publisher(session, keys.key(vehicle, keys.DRIVER_TELEMETRY), Telemetry)
            missions = Publisher(session, keys.key(vehicle, keys.MISSION), MissionEvent)
            drawn = (-2.0, 0.2, 0.1, -0.3, 0.0, 0.0, 0.0, 0.0)
            for i in range(40):
                if i in (10, 20):  # the start, then the demo's repeat of it
                    missions.put(
                        MissionEvent(
                            stamp=time.monotonic(),
                            seq=missions.next_seq(),
                            event="start",
                            mission_id="m1",
                            initial_state=drawn,
                        )
                    )
                telemetry.put(
                    Telemetry(
                        stamp=time.monotonic(),
                        seq=telemetry.next_seq(),
                        connected=True,
                        armed=True,
                        mode="MANUAL",
                        roll=0.0,
                        pitch=0.0,
                        yaw=1.2,
                        pose=(5.0 + 0.02 * i, -3.0, 2.0, 1.2),  # 0.2 m/s north
                        velocity_ned=(0.2, 0.0, 0.0),
                        velocity_age_s=0.03,
                        yaw_rate_rad_s=0.0,
                        attitude_age_s=0.01,
                    )
                )
                time.sleep(0.1)
            time.sleep(0.3)
    mission = [t for t in truths if t.mission_id == "m1"]
    assert len(mission) >= 15 and len(truths) > len(mission)  # before the start: default cage
    np.testing.assert_allclose(mission[0].state[:4], drawn[:4], atol=1e-9)
    # The repeated start did not move the cage back: the distance from the first mission
    # state only grows (0.02 m a sample), to about 0.6 m.
    track = np.array([t.state[:2] for t in mission])
    distance = np.linalg.norm(track - track[0], axis=1)
    assert np.all(np.diff(distance) > 0.0) and distance[-1] > 0.25
    truth_stamps = {t.stamp for t in truths}
    assert len(frames) >= 15 and all(f.stamp in truth_stamps for f in frames)
