"""The HIL virtual cage: reported pose <-> docking state, placement, judgement, configs."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import Telemetry
from shield.demo.hil import (
    HilSettings,
    HilWorld,
    ReportedPose,
    VirtualCage,
    body_velocities,
    load_hil_settings,
    reported_pose,
)
from shield.plant import load_cage

finite = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
speed = st.floats(-1.0, 1.0, allow_nan=False)


def pose(north=0.0, east=0.0, down=0.0, yaw=0.0, velocity=(0.0, 0.0, 0.0), yaw_rate=0.0):
    return ReportedPose((north, east, down), yaw, velocity, yaw_rate, 100.0)


def angle_difference(a: float, b: float) -> float:
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


@settings(max_examples=300, deadline=None)
@given(finite, finite, finite, angle, st.tuples(speed, speed, speed), speed, st.data())
def test_placed_cage_puts_the_reported_pose_at_the_drawn_pose(n, e, d, yaw, vel, rate, data):
    drawn = data.draw(
        st.tuples(st.floats(-2.5, -0.9), st.floats(-0.7, 0.7), st.floats(-0.25, 0.25), angle)
    )
    here = pose(n, e, d, yaw, vel, rate)
    state = VirtualCage.place(here, drawn).docking_state(here)
    np.testing.assert_allclose(state[:3], drawn[:3], atol=1e-9)
    assert angle_difference(state[3], drawn[3]) < 1e-9
    # The body velocities do not depend on the cage, and keep the speed.
    np.testing.assert_allclose(state[4:], body_velocities(here), atol=0)
    assert math.hypot(state[4], state[5]) == pytest.approx(math.hypot(vel[0], vel[1]), abs=1e-12)
    assert state[6] == vel[2] and state[7] == rate


@settings(max_examples=200, deadline=None)
@given(finite, finite, angle, angle, st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), angle)
def test_the_cage_frame_is_a_rigid_motion_of_ned(n, e, yaw, heading, dn, de, turn):
    cage = VirtualCage((1.0, -2.0, 0.5), heading)
    a, b = pose(n, e, 1.0, yaw), pose(n + dn, e + de, 1.5, yaw + turn)
    sa, sb = cage.docking_state(a), cage.docking_state(b)
    # Distances and relative yaw are kept; depth differences are unchanged.
    assert math.hypot(*(sb[:2] - sa[:2])) == pytest.approx(math.hypot(dn, de), abs=1e-9)
    assert angle_difference(sb[3] - sa[3], turn) < 1e-9
    assert sb[2] - sa[2] == pytest.approx(0.5, abs=1e-12)


def test_known_orientation_cage_facing_east() -> None:
    # Cage x axis east: a vehicle 1 m north of the origin is 1 m to port (y = -1), facing
    # east it has psi = 0, and moving east at 0.3 m/s it surges at 0.3 m/s.
    cage = VirtualCage((0.0, 0.0, 2.0), math.pi / 2)
    state = cage.docking_state(pose(1.0, -1.5, 2.25, math.pi / 2, (0.0, 0.3, 0.1), 0.05))
    np.testing.assert_allclose(state, [-1.5, -1.0, 0.25, 0.0, 0.3, 0.0, 0.1, 0.05], atol=1e-12)


def telemetry(**fields) -> Telemetry:
    values = dict(
        stamp=50.0,
        seq=1,
        connected=True,
        armed=True,
        mode="MANUAL",
        roll=0.0,
        pitch=0.0,
        yaw=0.5,
        pose=(3.0, 4.0, 1.0, 0.5),
        velocity_ned=(0.1, 0.2, 0.0),
        velocity_age_s=0.04,
        yaw_rate_rad_s=0.01,
        attitude_age_s=0.02,
    )
    values.update(fields)
    return Telemetry(**values)


def test_reported_pose_takes_the_older_sample_time_and_the_body_offset() -> None:
    got = reported_pose(telemetry(), HilSettings(body_centre_offset_m=(0.2, -0.1, 0.05)))
    assert isinstance(got, ReportedPose)
    assert got.sample_stamp == pytest.approx(50.0 - 0.04)
    c, s = math.cos(0.5), math.sin(0.5)
    expected = (3.0 + 0.2 * c + 0.1 * s, 4.0 + 0.2 * s - 0.1 * c, 1.05)
    np.testing.assert_allclose(got.position_ned, expected, atol=1e-12)


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"pose": None}, "no pose"),
        ({"velocity_ned": None, "velocity_age_s": None}, "no velocity"),
        ({"yaw_rate_rad_s": None, "attitude_age_s": None}, "no yaw rate"),
        ({"roll": 0.6}, "tilted"),
    ],
)
def test_reported_pose_refuses_what_it_cannot_render(fields, words) -> None:
    reason = reported_pose(telemetry(**fields), HilSettings())
    assert isinstance(reason, str) and words in reason


def test_world_judges_docked_and_collided_in_the_virtual_cage() -> None:
    cage = load_cage()
    world = HilWorld(HilSettings(), cage)
    here = pose(10.0, -4.0, 3.0, 1.0)
    first = world.observe(here)  # no mission yet: the default pose
    np.testing.assert_allclose(first.state[:4], HilSettings().default_pose, atol=1e-9)
    assert not first.collided and not first.docked and first.mission_id == ""
    inside = (cage.dock_goal[0], 0.0, 0.0, 0.0)
    world.start_mission("m1", (*inside, 0.0, 0.0, 0.0, 0.0), here)
    sample = world.observe(here)
    assert sample.docked and not sample.collided and sample.mission_id == "m1"
    # 0.25 m further along the cage's x axis (the vehicle's heading) the nose is in the back
    # wall (0.86..0.88 m).
    further = pose(10.0 + 0.25 * math.cos(1.0), -4.0 + 0.25 * math.sin(1.0), 3.0, 1.0)
    assert world.observe(further).collided
    assert world.observe(further).state[0] == pytest.approx(cage.dock_goal[0] + 0.25)


def test_hil_config_errors_name_file_and_key(tmp_path) -> None:
    text = Path(__file__).resolve().parents[1] / "configs" / "hil.toml"
    data = text.read_text().replace("max_age_s = 0.5", "max_age_s = 9.0")
    bad = tmp_path / "hil.toml"
    bad.write_text(data)
    with pytest.raises(ValueError, match=r"hil\.toml.*pose\.max_age_s"):
        load_hil_settings(bad)
    assert (
        load_hil_settings().telemetry_rate_hz
        == tomllib.loads(text.read_text())["link"]["telemetry_rate_hz"]
    )


def feed_and_world(period: float = 0.1):
    from shield.demo.hil import TelemetryFeed

    world = HilWorld(HilSettings(), load_cage())
    return TelemetryFeed(world, period), world


def test_feed_places_the_cage_once_per_mission_and_publishes_each_sample_once() -> None:
    feed, world = feed_and_world()
    drawn = (-2.0, 0.3, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0)
    feed.start("m1", drawn)
    first = feed.step(50.01, telemetry())
    assert first.sample is not None and first.render and first.sample.mission_id == "m1"
    np.testing.assert_allclose(first.sample.state[:3], drawn[:3], atol=1e-9)
    assert feed.step(50.02, telemetry()).sample is None  # the same pose sample again
    # The vehicle moved 0.5 m north; the demo repeats the start: the cage must stay put.
    feed.start("m1", drawn)
    moved = feed.step(50.06, telemetry(stamp=50.05, pose=(3.5, 4.0, 1.0, 0.5)))
    assert moved.sample is not None and feed.cages_placed == 1
    shift = moved.sample.state[:2] - first.sample.state[:2]
    assert np.linalg.norm(shift) == pytest.approx(0.5, abs=1e-9)
    assert not moved.render  # 0.05 s after the last frame: the frame rate caps rendering
    # A new mission re-places the cage at the current pose, even with no new sample.
    feed.start("m2", drawn)
    again = feed.step(50.07, telemetry(stamp=50.05, pose=(3.5, 4.0, 1.0, 0.5)))
    assert again.sample is not None and again.sample.mission_id == "m2"
    np.testing.assert_allclose(again.sample.state[:3], drawn[:3], atol=1e-9)
    assert world.mission_id == "m2" and feed.cages_placed == 2


def test_feed_keeps_a_start_pending_while_the_pose_is_stale_or_missing() -> None:
    feed, world = feed_and_world()
    feed.start("m1", (-2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert feed.step(50.0, None).status == "warn"
    stale = feed.step(51.0, telemetry())  # sample at 49.96, 1.04 s old > max_age_s 0.5
    assert stale.sample is None and stale.status == "warn" and "old" in stale.detail
    assert feed.step(50.1, telemetry(pose=None)).status == "warn"
    assert world.virtual_cage is None
    placed = feed.step(50.1, telemetry())
    assert placed.sample is not None and placed.sample.mission_id == "m1"


def test_camera_pose_source_is_validated(tmp_path) -> None:
    from drivers.camera_node import load_pose_source

    shipped = Path(__file__).resolve().parents[1] / "configs" / "camera.toml"
    assert load_pose_source(shipped) == ("sim_truth", shipped.parent / "hil.toml")
    bad = tmp_path / "camera.toml"
    bad.write_text(shipped.read_text().replace('pose_source = "sim_truth"', 'pose_source = "x"'))
    with pytest.raises(ValueError, match=r"camera\.toml: synthetic\.pose_source = 'x'"):
        load_pose_source(bad)
