"""Gyro and DVL fusion: coverage along commanded runs, refused samples, the node's wiring."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from perception.config import SensorSettings, load_effects, load_perception
from perception.filter import DockingKalman
from perception.interval import observation_interval
from perception.sensors import dvl_measurement, gyro_measurement, telemetry_samples

SETTINGS = load_perception()
SENSORS = SensorSettings(gyro=True, dvl=True)
POSE_SIGMA = np.array([0.005, 0.03, 0.002, 0.02])


def _commanded_run(rng: np.random.Generator, steps: int):
    """A plant-simulated run under random held commands: states (steps + 1, 8), commands."""
    from perception.evaluation import _plant_simulate
    from shield.plant import load_vehicle

    vehicle = load_vehicle()
    commands = np.clip(rng.normal(0.0, 0.6, (steps, 4)), -1.0, 1.0)
    state = np.array([-2.0, 0.1, 0.0, 0.2, 0.2, 0.0, 0.0, 0.0])
    counter = {"k": 0}

    def policy(_states: np.ndarray) -> np.ndarray:
        counter["k"] += 1
        return commands[counter["k"] - 1][None, :]

    truth = _plant_simulate()(state[None, :], policy, steps, vehicle, 0.1).states[0]
    return truth, commands, vehicle


def _box(kf: DockingKalman, snapshot, stamp: float):
    return observation_interval(snapshot, stamp, SETTINGS.filter, SETTINGS.interval)


def test_gyro_and_dvl_keep_the_truth_inside_a_much_narrower_box() -> None:
    """Along commanded runs (the plant's truth, sensors sampled between frames with their spec
    noise), the box holds the truth at every frame and every sample, and its u, v, w, r
    widths shrink several-fold against the camera alone."""
    from perception.evaluation import simulated_rate_samples

    rng = np.random.default_rng(31)
    misses = {"fused": 0, "camera": 0}
    widths = {"fused": [], "camera": [], "at_samples": []}
    checked = 0
    for _ in range(4):
        truth, commands, vehicle = _commanded_run(rng, 40)
        fused = DockingKalman(SETTINGS.filter, k=3.84, step_s=0.1, vehicle=vehicle)
        camera = DockingKalman(SETTINGS.filter, k=3.84, step_s=0.1, vehicle=vehicle)
        for k in range(41):
            z = truth[k, :4] + POSE_SIGMA * rng.standard_normal(4)
            command = commands[k - 1] if k > 0 else None
            samples = []
            if k > 0:
                samples = simulated_rate_samples(
                    truth[k - 1], commands[k - 1], 0.1 * k, 0.1, vehicle, SENSORS, rng
                )
            rates = [measured for measured, _ in samples]
            for i, (_, sample_truth) in enumerate(samples):
                extended = fused.extend(rates[: i + 1], command)
                if k > 5 and extended is not None:
                    box = _box(fused, extended, extended.stamp)
                    misses["fused"] += not box.contains(sample_truth).all()
                    widths["at_samples"].append(box.upper - box.lower)
                    checked += 1
            assert fused.update(z, POSE_SIGMA, 0.1 * k, command, rates) is None
            assert camera.update(z, POSE_SIGMA, 0.1 * k, command) is None
            if k > 5:
                for name, kf in (("fused", fused), ("camera", camera)):
                    box = _box(kf, kf.snapshot, 0.1 * k)
                    misses[name] += not box.contains(truth[k]).all()
                    widths[name].append(box.upper - box.lower)
        assert fused.rate_updates > 60
    assert checked > 200
    assert misses == {"fused": 0, "camera": 0}
    fused_w, camera_w, sample_w = (
        np.median(widths[n], axis=0) for n in ("fused", "camera", "at_samples")
    )
    # u, v, w, r (indices 4..7): the sensors' information, not differenced positions. At the
    # frames the lag since the last sample (model noise over it) still counts.
    assert np.all(fused_w[4:] < 0.75 * camera_w[4:])
    assert np.all(sample_w[4:] < 0.5 * camera_w[4:])
    assert np.all(sample_w[4:] < 0.2)


def test_stale_late_and_non_finite_samples_are_refused_with_a_reason() -> None:
    assert "stale" in gyro_measurement(0.1, 9.6, 10.0, SENSORS)
    assert "after the frame" in gyro_measurement(0.1, 10.05, 10.0, SENSORS)
    assert "not a finite" in gyro_measurement(math.nan, 9.95, 10.0, SENSORS)
    assert "not a finite" in gyro_measurement(0.1, math.inf, 10.0, SENSORS)
    assert "not finite" in dvl_measurement([0.1, math.nan, 0.0], 9.95, 10.0, SENSORS)
    assert "3 components" in dvl_measurement([0.1, 0.0], 9.95, 10.0, SENSORS)
    assert "disabled" in dvl_measurement([0.1, 0.0, 0.0], 9.95, 10.0, SensorSettings(gyro=True))
    good = dvl_measurement([0.3, -0.1, 0.05], 9.95, 10.0, SENSORS)
    np.testing.assert_allclose(good.value, [0.3, -0.1, 0.05])
    # A cage facing east (heading 90 deg): north velocity is the cage's -y', east its +x'.
    east = dataclasses.replace(SENSORS, cage_heading_rad=math.pi / 2)
    turned = dvl_measurement([1.0, 2.0, 0.0], 9.95, 10.0, east)
    np.testing.assert_allclose(turned.value, [2.0, -1.0, 0.0], atol=1e-12)


def test_the_filter_ignores_samples_before_its_last_update_and_after_the_frame() -> None:
    kf = DockingKalman(SETTINGS.filter, step_s=0.1)
    pose = np.array([-1.5, 0.0, 0.0, 0.0])
    kf.update(pose, POSE_SIGMA, 0.0)
    kf.update(pose, POSE_SIGMA, 0.1)
    before = kf.snapshot.covariance[7, 7]
    old = gyro_measurement(0.5, 0.05, 0.2, SENSORS)  # before the last update at 0.1
    late = gyro_measurement(0.5, 0.25, 0.25, SENSORS)  # after the frame at 0.2
    kf.update(pose, POSE_SIGMA, 0.2, rates=[old, late])
    assert kf.rate_updates == 0
    assert kf.snapshot.covariance[7, 7] > 0.5 * before  # no gyro information arrived
    fresh = gyro_measurement(0.02, 0.25, 0.3, SENSORS)
    kf.update(pose, POSE_SIGMA, 0.3, rates=[fresh])
    # Constant-velocity prediction (no command) over the 0.05 s since the sample blurs it.
    assert kf.rate_updates == 1 and kf.snapshot.covariance[7, 7] < 0.25 * before
    # At the sample's own time (extend) the gyro's variance remains.
    extended = kf.extend([gyro_measurement(0.02, 0.31, 0.31, SENSORS)])
    assert extended.stamp == 0.31 and extended.covariance[7, 7] < 2.0 * (1.5 * 0.01) ** 2
    assert kf.snapshot.stamp == 0.3  # the frame posterior is kept for the next frame


def test_stale_telemetry_is_dropped_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    from bus.messages import Telemetry
    from perception.node import RateBuffer

    old = Telemetry(
        stamp=10.0,
        seq=0,
        connected=True,
        armed=True,
        mode="MANUAL",
        yaw_rate_rad_s=0.2,
        attitude_age_s=0.5,
        velocity_ned=(0.1, 0.0, 0.0),
        velocity_age_s=0.02,
    )
    samples, refused = telemetry_samples(old, 10.01, SENSORS)
    assert [s.source for s in samples] == ["DVL"]
    assert len(refused) == 1 and "stale" in refused[0]
    buffer = RateBuffer(SENSORS)
    with caplog.at_level(logging.WARNING, logger="perception.node"):
        assert buffer.add(old, 10.01)
        assert not buffer.add(old, 10.02)  # the same samples again: nothing new
    assert buffer.accepted == 1 and buffer.refused == 2
    assert "stale" in caplog.text


def test_node_core_feeds_telemetry_yaw_rate_to_the_filter() -> None:
    """A Telemetry (through the bus codec) with a yaw rate, after a frame, gives a published
    estimate at the gyro's sample time whose r box is the gyro's, around its value."""
    from bus.codec import decode, encode
    from bus.messages import Frame, Telemetry
    from perception.node import NodeCore
    from sim_stub.camera import render

    settings = dataclasses.replace(SETTINGS, sensors=SENSORS)
    effects = dataclasses.replace(
        load_effects(), occlusion_probability=0.0, no_marker_probability=0.0
    )
    rng = np.random.default_rng(5)
    core = NodeCore(settings, now=0.0)
    state = np.array([-1.8, 0.05, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0])
    for k in range(3):
        image, _ = render(state, settings.camera, settings.marker, rng, effects)
        height, width = image.shape[:2]
        frame = Frame(
            stamp=0.1 * k, seq=k, width=width, height=height, encoding="bgr8", data=image.tobytes()
        )
        published = core.step(0.1 * k + 0.01, frame=frame)
        assert published and published[0][0].valid
    camera_r = published[0][0]
    assert camera_r.upper[7] - camera_r.lower[7] > 0.3
    telemetry = Telemetry(
        stamp=0.26,
        seq=0,
        connected=True,
        armed=True,
        mode="MANUAL",
        yaw_rate_rad_s=0.004,
        attitude_age_s=0.01,
    )
    received = decode(encode(telemetry), Telemetry)
    published = core.step(0.26, telemetry=received)
    assert len(published) == 1
    estimate, stamp = published[0]
    assert stamp == pytest.approx(0.25)
    assert core.pipeline.filter.rate_updates == 1 and core.counts["rate_samples"] == 1
    assert estimate.valid and estimate.age_s == pytest.approx(0.05)
    assert estimate.upper[7] - estimate.lower[7] < 0.15
    assert estimate.lower[7] < 0.004 < estimate.upper[7]


def test_sensors_table_is_validated_naming_the_key(tmp_path) -> None:
    from perception.config import CONFIG_DIR, ConfigError

    text = (CONFIG_DIR / "perception.toml").read_text()
    assert SETTINGS.sensors.gyro and SETTINGS.sensors.dvl  # the shipped configuration
    bad = tmp_path / "perception.toml"
    bad.write_text(text.replace("dvl = true ", 'dvl = "yes"'))
    with pytest.raises(ConfigError, match=r"sensors\.dvl must be true or false"):
        load_perception(bad)
    bad.write_text(text.replace("margin = 1.5 ", "margin = 0.5 "))
    with pytest.raises(ConfigError, match=r"sensors\.margin = 0.5 is outside"):
        load_perception(bad)


def test_stub_sends_gyro_and_dvl_with_their_noise_and_the_driver_forwards_them() -> None:
    from drivers.mavlink_wire import MavlinkCodec
    from drivers.node import telemetry_message
    from drivers.telemetry import TelemetrySnapshot, decode_message
    from sim_stub.ardusub_telemetry import TelemetryBuilder
    from sim_stub.sim_settings import SimSettings
    from sim_stub.vehicle_sim import VehicleSim, load_plant_model

    state = (-1.5, 0.0, 0.0, 0.4, 0.3, -0.1, 0.05, 0.2)
    settings = SimSettings(initial_state=state, noise_yaw_rate_rad_s=0.01, noise_velocity_m_s=0.01)
    sim = VehicleSim(settings, load_plant_model())
    builder = TelemetryBuilder(MavlinkCodec(1, 1).mav, sim, settings)
    rates = np.array([builder.attitude().yawspeed for _ in range(400)])
    velocities = np.array(
        [[m.vx, m.vy, m.vz] for m in (builder.local_position() for _ in range(400))]
    )
    assert abs(rates.mean() - 0.2) < 0.003 and 0.008 < rates.std() < 0.012
    c, s = math.cos(0.4), math.sin(0.4)
    ned = np.array([c * 0.3 + s * 0.1, s * 0.3 - c * 0.1, 0.05])
    np.testing.assert_allclose(velocities.mean(axis=0), ned, atol=0.003)
    assert np.all((velocities.std(axis=0) > 0.008) & (velocities.std(axis=0) < 0.012))
    snapshot = TelemetrySnapshot(
        attitude=decode_message(builder.attitude(), 5.0),
        local_position=decode_message(builder.local_position(), 5.05),
    )
    message = telemetry_message(snapshot, {}, now=5.1, seq=0)
    assert message.yaw_rate_rad_s == pytest.approx(0.2, abs=0.05)
    assert message.attitude_age_s == pytest.approx(0.1)
    np.testing.assert_allclose(message.velocity_ned, ned, atol=0.05)
    assert message.velocity_age_s == pytest.approx(0.05)
    samples, refused = telemetry_samples(message, 5.1, SENSORS)
    assert refused == [] and [s.source for s in samples] == ["gyro", "DVL"]
    assert samples[0].stamp == pytest.approx(5.0) and samples[1].stamp == pytest.approx(5.05)


def test_a_burst_of_gated_samples_logs_one_warning_a_second(
    caplog: pytest.LogCaptureFixture,
) -> None:
    kf = DockingKalman(SETTINGS.filter, step_s=0.1)
    pose = np.array([-1.5, 0.0, 0.0, 0.0])
    kf.update(pose, POSE_SIGMA, 0.0)
    kf.update(pose, POSE_SIGMA, 0.1)
    caplog.set_level(logging.WARNING, logger="perception.filter")
    for k in range(20):  # 2 s of frames, each with a wildly wrong gyro sample (5 rad/s)
        frame = 0.2 + 0.1 * k
        kf.update(
            pose, POSE_SIGMA, frame, rates=[gyro_measurement(5.0, frame - 0.01, frame, SENSORS)]
        )
    assert kf.rate_rejections == 20 and kf.rate_updates == 0  # every one dropped ...
    warnings = [r.getMessage() for r in caplog.records if "gated" in r.getMessage()]
    assert len(warnings) == 2  # ... but reported once a second
    assert "and 9 more since the last report" in warnings[1]
