"""Perception evaluated against the synthetic camera along simulated docking approaches.

`docking_trajectories` drives the BlueROV2 model (shield.plant.simulate) with a noisy
proportional approach controller from random starts 1.2-2.5 m in front of the opening;
`evaluate` renders every control instant, runs the pipeline and compares the estimate with
the truth: position / yaw errors and the empirical coverage of the observation interval
(per state and joint, over the frames whose estimate is valid).
With [sensors] gyro / dvl on, the autopilot's sensors are simulated too: per frame one gyro
and one DVL sample, each taken a uniform 0-0.1 s before the frame (10 Hz streams of unknown
phase), of the true state at that instant (the plant integrated from the previous control
instant) plus Gaussian noise of the spec std (gyro on r; DVL on the body velocity u, v, w,
then turned into NED as ArduSub reports it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from perception.bands import band_table, coverage_lower_bound
from perception.config import PerceptionSettings, SyntheticEffects

__all__ = ["EvaluationReport", "docking_trajectories", "evaluate", "random_start_states"]

STATE_NAMES = ("x", "y", "z", "psi", "u", "v", "w", "r")
NEAR_X_M = -1.0
DOCKED_X_M = 0.55  # body centre when docked: back wall 0.86 - half body length - margin


def random_start_states(n: int, rng: np.random.Generator) -> np.ndarray:
    """Starts (n, 8): 1.2-2.5 m in front of the opening, off-centre, yawed, slowly drifting."""
    states = np.zeros((n, 8))
    states[:, 0] = -rng.uniform(1.2, 2.5, n) - 0.2285  # body centre; nose 1.2-2.5 m out
    states[:, 1] = rng.uniform(-0.3, 0.3, n)
    states[:, 2] = rng.uniform(-0.2, 0.2, n)
    states[:, 3] = rng.uniform(-0.35, 0.35, n)
    states[:, 4:7] = rng.uniform(-0.05, 0.05, (n, 3))
    states[:, 7] = rng.uniform(-0.05, 0.05, n)
    return states


def perturbed_vehicle(params, mismatch: float):
    """The plant's VehicleParams with every effect moved against the filter's nominal model:
    thrust (axis_max) x (1 - mismatch), damping x (1 + mismatch), mass and inertia
    x (1 + mismatch / 2), net buoyancy + 20 * mismatch N. The truth of a model-mismatch run."""
    if mismatch == 0.0:
        return params
    scale = 1.0 + mismatch
    return dataclasses.replace(
        params,
        mass_kg=params.mass_kg * (1.0 + 0.5 * mismatch),
        inertia_zz=params.inertia_zz * (1.0 + 0.5 * mismatch),
        linear_damping=tuple(v * scale for v in params.linear_damping),
        quadratic_damping=tuple(v * scale for v in params.quadratic_damping),
        axis_max=tuple(v * (1.0 - mismatch) for v in params.axis_max),
        net_buoyancy_n=params.net_buoyancy_n + 20.0 * mismatch,
    )


def docking_trajectories(
    n_runs: int,
    steps: int,
    rng: np.random.Generator,
    dt: float,
    controller: str = "approach",
    mismatch: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """States (n_runs, steps + 1, 8) at the control instants of docking runs, and the
    commands (n_runs, steps, 4) held over each period.

    controller "approach": a noisy proportional approach (random gains and a slow command
    wobble, so the runs accelerate in every axis); "policy": the shipped TD3 actor
    (policy.actor.load_actor), acting on the true state. mismatch > 0 simulates the truth
    with `perturbed_vehicle` (the filter keeps the nominal model).
    """
    from shield.plant import load_vehicle

    simulate = _plant_simulate()
    gains = rng.uniform(0.6, 1.4, (n_runs, 1))
    wobble = rng.uniform(0.0, 0.3, (n_runs, 1))
    phase = rng.uniform(0.0, 2.0 * math.pi, (n_runs, 4))
    counter = {"k": 0}

    def approach(states: np.ndarray) -> np.ndarray:
        t = counter["k"] * dt
        counter["k"] += 1
        x, y, z, psi, u, v, w, r = states.T
        c, s = np.cos(psi), np.sin(psi)
        ex, ey = DOCKED_X_M - x, -y
        # The position error in the body frame: e_b = R_z(psi)^T e_c
        ebx, eby = c * ex + s * ey, -s * ex + c * ey
        g = gains[:, 0]
        command = np.stack(
            [
                g * (0.35 * ebx - 1.2 * u),
                g * (1.2 * eby - 1.5 * v),
                g * (1.5 * -z - 1.5 * w),
                g * (-1.5 * psi - 0.8 * r),
            ],
            axis=1,
        )
        command += wobble * np.sin(0.7 * t + phase)
        return np.clip(command, -1.0, 1.0)

    policy_fn = approach
    if controller == "policy":
        from policy.actor import load_actor

        policy_fn = load_actor().act
    elif controller != "approach":
        raise ValueError(f"controller {controller!r}: expected 'approach' or 'policy'")
    truth_vehicle = perturbed_vehicle(load_vehicle(), mismatch)
    result = simulate(random_start_states(n_runs, rng), policy_fn, steps, truth_vehicle, dt)
    return result.states, result.commands


def _plant_simulate():
    """PLANT's batched RK4 `simulate` (contract section 5), from its module."""
    import importlib

    for module in ("shield.plant.simulate", "shield.plant.rollout"):
        try:
            return importlib.import_module(module).simulate
        except (ImportError, AttributeError):
            continue
    raise ImportError("shield.plant's simulate() is not available")


SENSOR_PERIOD_S = 0.1  # ArduSub's ATTITUDE / LOCAL_POSITION_NED streams at 10 Hz


def simulated_rate_samples(
    previous_state: np.ndarray,
    command: np.ndarray,
    frame_stamp: float,
    dt: float,
    vehicle,
    sensors,
    rng: np.random.Generator,
) -> list:
    """Gyro and DVL samples for the frame at frame_stamp [s], as (RateMeasurement, true state
    (8,) at its time) in time order: each of the true state a uniform 0..SENSOR_PERIOD_S
    before the frame (previous_state (8,) at frame_stamp - dt integrated under the held
    command (4,)), plus spec noise."""
    from perception.sensors import dvl_measurement, gyro_measurement

    rk4_period, ops = _plant_rk4()
    samples = []
    for kind, enabled in (("gyro", sensors.gyro), ("dvl", sensors.dvl)):
        if not enabled:
            continue
        lag = float(rng.uniform(0.0, min(SENSOR_PERIOD_S, dt)))
        truth = np.asarray(
            rk4_period(
                [float(v) for v in previous_state],
                [float(v) for v in command],
                vehicle,
                dt - lag,
                2,
                ops,
            )
        )
        stamp = frame_stamp - lag
        if kind == "gyro":
            measured = gyro_measurement(
                truth[7] + rng.normal(0.0, sensors.gyro_std_rad_s), stamp, frame_stamp, sensors
            )
        else:
            u, v, w = truth[4:7] + rng.normal(0.0, sensors.dvl_std_m_s, 3)
            c, s = math.cos(truth[3]), math.sin(truth[3])
            # Cage rates (x', y') = R_z(psi) (u, v); NED = R_z(h) (x', y')
            xr, yr = c * u - s * v, s * u + c * v
            ch, sh = math.cos(sensors.cage_heading_rad), math.sin(sensors.cage_heading_rad)
            ned = [ch * xr - sh * yr, sh * xr + ch * yr, w]
            measured = dvl_measurement(ned, stamp, frame_stamp, sensors)
        if not isinstance(measured, str):
            samples.append((measured, truth))
    return sorted(samples, key=lambda item: item[0].stamp)


def _plant_rk4():
    """The plant's RK4 over one period and its float ops (imported late: numpy-heavy)."""
    from shield.plant.simulate import MATH_OPS, rk4_period

    return rk4_period, MATH_OPS


@dataclass
class EvaluationReport:
    frames: int = 0
    detected: int = 0
    valid: int = 0
    position_errors: list[float] = field(default_factory=list)
    yaw_errors: list[float] = field(default_factory=list)
    measurement_position_errors: list[float] = field(default_factory=list)
    contained: list[np.ndarray] = field(default_factory=list)
    widths: list[np.ndarray] = field(default_factory=list)
    truth_x: list[float] = field(default_factory=list)
    nose_x: list[float] = field(default_factory=list)
    frame_nose_x: list[float] = field(default_factory=list)
    frame_valid: list[bool] = field(default_factory=list)
    sensor_nose_x: list[float] = field(default_factory=list)
    sensor_contained: list[np.ndarray] = field(default_factory=list)
    sensor_widths: list[np.ndarray] = field(default_factory=list)
    target: float = 0.0

    def as_json(self) -> dict:
        inside = np.array(self.contained) if self.contained else np.zeros((0, 8), dtype=bool)
        per_state = {
            name: (float(inside[:, i].mean()) if len(inside) else None)
            for i, name in enumerate(STATE_NAMES)
        }
        widths = np.array(self.widths) if self.widths else np.zeros((0, 8))
        near = np.array(self.truth_x) >= NEAR_X_M
        sensor_inside = (
            np.array(self.sensor_contained) if self.sensor_contained else np.zeros((0, 8), bool)
        )
        both = np.concatenate([inside, sensor_inside])
        sensor_widths = np.array(self.sensor_widths) if self.sensor_widths else np.zeros((0, 8))
        return {
            "frames": self.frames,
            "detected": self.detected,
            "valid": self.valid,
            "position_error_median_m": _median(self.position_errors),
            "yaw_error_median_deg": _median(np.degrees(self.yaw_errors)),
            "position_error_p99_m": _quantile(self.position_errors, 0.99),
            "measurement_position_error_median_m": _median(self.measurement_position_errors),
            "coverage": {
                "target": self.target,
                "joint": float(inside.all(axis=1).mean()) if len(inside) else None,
                "per_state": per_state,
            },
            "interval_width_median": _medians(widths),
            "interval_width_median_near": _medians(widths[near] if len(widths) else widths),
            "interval_width_median_far": _medians(widths[~near] if len(widths) else widths),
            "near_means": f"x >= {NEAR_X_M} m (nose within ~0.8 m of the opening)",
            "sensor_updates": {
                "means": "estimates published at gyro / DVL samples between frames",
                "estimates": len(sensor_inside),
                "joint_coverage": (
                    float(sensor_inside.all(axis=1).mean()) if len(sensor_inside) else None
                ),
                "per_state": {
                    name: (float(sensor_inside[:, i].mean()) if len(sensor_inside) else None)
                    for i, name in enumerate(STATE_NAMES)
                },
                "interval_width_median": _medians(sensor_widths),
            },
            "joint_coverage_all_estimates": (float(both.all(axis=1).mean()) if len(both) else None),
            "joint_coverage_lower_95": coverage_lower_bound(
                int(inside.all(axis=1).sum()), len(inside)
            ),
            "joint_coverage_all_estimates_lower_95": coverage_lower_bound(
                int(both.all(axis=1).sum()), len(both)
            ),
            "bands": band_table(
                np.array(self.frame_nose_x),
                np.array(self.frame_valid, dtype=bool),
                np.array(self.nose_x),
                inside,
                widths,
            ),
            "bands_at_sensor_samples": band_table(
                np.zeros(0),
                np.zeros(0, bool),
                np.array(self.sensor_nose_x),
                sensor_inside,
                sensor_widths,
            ),
        }


def _medians(widths: np.ndarray) -> dict:
    return {
        name: (float(np.median(widths[:, i])) if len(widths) else None)
        for i, name in enumerate(STATE_NAMES)
    }


def _median(values) -> float | None:
    return float(np.median(values)) if len(values) else None


def _quantile(values, q: float) -> float | None:
    return float(np.quantile(values, q)) if len(values) else None


def evaluate(
    settings: PerceptionSettings,
    effects: SyntheticEffects,
    frames: int,
    seed: int,
    steps_per_run: int = 100,
    controller: str = "approach",
    mismatch: float = 0.0,
) -> EvaluationReport:
    """Render `frames` frames along docking runs and score the pipeline against the truth."""
    from perception.pipeline import Perception
    from shield.plant import load_vehicle
    from sim_stub.camera import render

    rng = np.random.default_rng(seed)
    sensor_rng = np.random.default_rng([seed, 1])
    truth_vehicle = perturbed_vehicle(load_vehicle(), mismatch)
    # The nose is half a body length ahead of the body-box centre.
    nose_offset = float(truth_vehicle.body_half_extents[0])
    dt = 1.0 / settings.camera.fps
    n_runs = max(1, math.ceil(frames / steps_per_run))
    trajectories, commands = docking_trajectories(
        n_runs, steps_per_run - 1, rng, dt, controller, mismatch
    )
    report = EvaluationReport(target=settings.interval.coverage)
    for run in range(n_runs):
        perception = Perception(settings)
        for k in range(steps_per_run):
            if report.frames >= frames:
                return report
            truth_state = trajectories[run, k]
            image, _ = render(truth_state, settings.camera, settings.marker, rng, effects)
            # The command held over the period that ended at this frame.
            command = commands[run, k - 1] if k > 0 else None
            samples = []
            if k > 0:
                samples = simulated_rate_samples(
                    trajectories[run, k - 1],
                    commands[run, k - 1],
                    k * dt,
                    dt,
                    truth_vehicle,
                    settings.sensors,
                    sensor_rng,
                )
            rates = [measured for measured, _ in samples]
            # Between frames the node publishes an estimate at each sample as it arrives.
            for i, (_, sample_truth) in enumerate(samples):
                extended = perception.extend(rates[: i + 1], command)
                if extended is not None and extended.valid:
                    report.sensor_contained.append(extended.contains(sample_truth))
                    report.sensor_widths.append(extended.upper - extended.lower)
                    report.sensor_nose_x.append(float(sample_truth[0]) + nose_offset)
            result = perception.process(image, k * dt, command, rates)
            report.frames += 1
            if result.measurement is not None:
                report.detected += 1
                report.measurement_position_errors.append(
                    float(np.linalg.norm(result.measurement.pose[:3] - truth_state[:3]))
                )
            estimate = result.estimate
            report.frame_nose_x.append(float(truth_state[0]) + nose_offset)
            report.frame_valid.append(bool(estimate.valid))
            if not estimate.valid:
                continue
            report.valid += 1
            report.position_errors.append(
                float(np.linalg.norm(estimate.mean[:3] - truth_state[:3]))
            )
            report.yaw_errors.append(
                abs(math.remainder(estimate.mean[3] - truth_state[3], 2 * math.pi))
            )
            report.contained.append(estimate.contains(truth_state))
            report.widths.append(estimate.upper - estimate.lower)
            report.truth_x.append(float(truth_state[0]))
            report.nose_x.append(float(truth_state[0]) + nose_offset)
    return report
