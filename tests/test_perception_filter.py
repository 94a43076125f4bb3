"""Kalman filter consistency, interval widening while the marker is lost, and the timeout."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.stats import chi2

from perception.config import load_perception
from perception.filter import DockingKalman
from perception.interval import observation_interval

SETTINGS = load_perception()


def test_filter_is_consistent_on_a_constant_velocity_truth() -> None:
    """Average NEES of the pose over many runs sits inside its chi-square band."""
    rng = np.random.default_rng(0)
    sigma = np.array([0.01, 0.02, 0.005, 0.01])
    runs, steps, dt = 40, 40, 0.1
    nees = []
    for _ in range(runs):
        kf = DockingKalman(SETTINGS.filter)
        position = np.array([-2.0, 0.1, 0.0, 0.1])
        rate = np.array([0.2, -0.02, 0.01, -0.01])
        for k in range(steps):
            truth = position + rate * k * dt
            assert kf.update(truth + sigma * rng.standard_normal(4), sigma, k * dt) is None
        error = kf.snapshot.mean[:4] - truth
        nees.append(error @ np.linalg.solve(kf.snapshot.covariance[:4, :4], error))
    mean_nees = float(np.mean(nees))
    # With white process noise sized from the max acceleration, and a truth that does not
    # accelerate, the filter may only be conservative (NEES below 4), never overconfident.
    upper = chi2.ppf(0.999, 4 * runs) / runs
    assert mean_nees < upper
    assert mean_nees > 0.2


def test_gate_drops_an_outlier_then_restarts_after_a_run_of_them() -> None:
    kf = DockingKalman(SETTINGS.filter)
    sigma = np.full(4, 0.01)
    for k in range(10):
        kf.update(np.array([-1.0, 0.0, 0.0, 0.0]), sigma, 0.1 * k)
    outlier = np.array([-1.0, 0.8, 0.0, 0.0])
    reasons = [kf.update(outlier, sigma, 1.0 + 0.1 * i) for i in range(3)]
    assert reasons[0] is not None and "gated" in reasons[0]
    assert reasons[1] is not None
    assert reasons[2] is None  # the third in a row restarts the filter there
    assert abs(kf.snapshot.mean[1] - 0.8) < 1e-9 and kf.snapshot.updates == 1


def test_interval_widens_while_lost_and_is_invalid_past_the_timeout() -> None:
    kf = DockingKalman(SETTINGS.filter)
    sigma = np.full(4, 0.01)
    for k in range(20):
        kf.update(np.array([-1.0 + 0.01 * k, 0.0, 0.0, 0.0]), sigma, 0.1 * k)
    last = kf.snapshot.stamp
    widths = []
    for age in (0.0, 0.2, 0.5, 1.0, SETTINGS.interval.timeout_s - 0.01):
        estimate = observation_interval(kf.snapshot, last + age, SETTINGS.filter, SETTINGS.interval)
        assert estimate.valid and abs(estimate.age_s - age) < 1e-12
        widths.append(estimate.upper - estimate.lower)
    widths = np.array(widths)
    assert np.all(np.diff(widths[:, :4], axis=0) > 0)
    # Rates grow too, until they reach the vehicle's speed limits.
    assert np.all(np.diff(widths[:, 4:], axis=0) >= 0)
    # At least the worst-case acceleration term a t^2 (both sides: a t^2 / 2 each).
    a = SETTINGS.filter.max_accel_m_s2[0]
    assert widths[3, 0] - widths[0, 0] >= a * 1.0**2 - 1e-9
    late = observation_interval(
        kf.snapshot, last + SETTINGS.interval.timeout_s + 0.01, SETTINGS.filter, SETTINGS.interval
    )
    assert not late.valid and "lost" in late.reason


def test_lost_interval_holds_a_worst_case_accelerating_truth() -> None:
    """A truth that accelerates at the limit after the last detection stays in the box."""
    settings = dataclasses.replace(SETTINGS.filter)
    kf = DockingKalman(settings)
    rng = np.random.default_rng(2)
    sigma = np.array([0.005, 0.005, 0.005, 0.005])
    rate = np.array([0.1, 0.0, 0.0, 0.0])
    for k in range(30):
        truth = np.array([-1.0, 0.0, 0.0, 0.0]) + rate * 0.1 * k
        kf.update(truth + sigma * rng.standard_normal(4), sigma, 0.1 * k)
    t0 = kf.snapshot.stamp
    accel = np.array([*settings.max_accel_m_s2, settings.max_yaw_accel_rad_s2])
    for sign in (-1.0, 1.0):
        for age in np.linspace(0.1, SETTINGS.interval.timeout_s, 8):
            position = truth + rate * age + sign * 0.5 * accel * age**2
            velocity = rate + sign * accel * age
            velocity[:3] = np.clip(velocity[:3], -settings.max_speed_m_s, settings.max_speed_m_s)
            limit = settings.max_yaw_rate_rad_s
            velocity[3] = np.clip(velocity[3], -limit, limit)
            state = np.concatenate([position, velocity])  # psi ~ 0: body = cage rates
            state[4:6] = velocity[:2]
            estimate = observation_interval(kf.snapshot, t0 + age, settings, SETTINGS.interval)
            assert estimate.contains(state).all(), (age, sign)


def test_after_a_gap_the_prior_is_worst_case_and_after_the_timeout_a_restart() -> None:
    k = 3.84
    kf = DockingKalman(SETTINGS.filter, timeout_s=1.5, gap_s=0.25, k=k)
    sigma = np.full(4, 0.01)
    for step in range(20):
        kf.update(np.array([-1.5 + 0.1 * step * 0.1, 0.0, 0.0, 0.0]), sigma, 0.1 * step)
    before = kf.snapshot
    # Reacquired after 1 s: the stale velocity must not be trusted more than the worst case.
    kf.update(np.array([-1.2, 0.0, 0.0, 0.0]), sigma, before.stamp + 1.0)
    a = SETTINGS.filter.max_accel_m_s2[0]
    assert np.sqrt(kf.snapshot.covariance[4, 4]) >= a * 1.0 / k
    # After the timeout the old estimate is dropped: a fresh start with rates unknown.
    kf.update(np.array([-1.0, 0.0, 0.0, 0.0]), sigma, kf.snapshot.stamp + 2.0)
    assert kf.snapshot.updates == 1
    assert kf.snapshot.covariance[4, 4] == SETTINGS.filter.max_speed_m_s**2 / 3.0


def test_vehicle_model_prediction_tracks_a_commanded_run_better_than_constant_velocity() -> None:
    from perception.evaluation import _plant_simulate
    from perception.process_model import to_cage_rates, to_docking
    from shield.plant import load_vehicle

    rng = np.random.default_rng(8)
    state = np.array([-2.0, 0.1, 0.0, 0.2, 0.3, 0.1, 0.0, 0.05])
    np.testing.assert_allclose(to_docking(to_cage_rates(state)), state, atol=1e-12)
    vehicle = load_vehicle()
    commands = np.clip(rng.normal(0.0, 0.7, (60, 4)), -1.0, 1.0)
    counter = {"k": 0}

    def policy(_states: np.ndarray) -> np.ndarray:
        counter["k"] += 1
        return commands[counter["k"] - 1][None, :]

    truth = _plant_simulate()(state[None, :], policy, 60, vehicle, 0.1).states[0]
    settings = dataclasses.replace(SETTINGS.filter, model_accel_std=(0.1, 0.1, 0.1, 0.2))
    model = DockingKalman(settings, step_s=0.1, vehicle=vehicle)
    plain = DockingKalman(settings, step_s=0.1)
    sigma = np.array([0.01, 0.02, 0.003, 0.01])
    errors = {"model": [], "plain": []}
    for k in range(61):
        z = truth[k, :4] + sigma * rng.standard_normal(4)
        command = commands[k - 1] if k > 0 else None
        assert model.update(z, sigma, 0.1 * k, command) is None
        assert plain.update(z, sigma, 0.1 * k) is None
        if k >= 20:
            true_rates = to_cage_rates(truth[k])[4:]
            for name, kf in (("model", model), ("plain", plain)):
                error = kf.snapshot.mean[4:] - true_rates
                errors[name].append(error)
                # Within 4 sigma of the filter's own rate covariance.
                assert np.all(np.abs(error) <= 4.0 * np.sqrt(np.diag(kf.snapshot.covariance)[4:]))
    rms = {name: np.sqrt(np.mean(np.square(v), axis=0)) for name, v in errors.items()}
    assert np.all(rms["model"] < rms["plain"])


def test_correlated_y_psi_errors_keep_the_filter_consistent() -> None:
    """Measurements whose y and psi errors move together (a planar target: e_y ~ -d e_psi):
    with the correlation in R the filter stays consistent (NEES in its band, where treating
    them as independent is far from it in the y-psi direction) and carries the correlation."""
    noise = SETTINGS.noise
    rho = noise.correlation_y_psi
    assert rho < -0.5
    sigma = np.array([0.01, 0.06, 0.005, 0.02])
    r = noise.covariance(sigma)
    chol = np.linalg.cholesky(r)
    rng = np.random.default_rng(5)
    runs, steps, dt = 40, 30, 0.1
    nees, nees_independent, cross = [], [], []
    for _ in range(runs):
        filters = {True: DockingKalman(SETTINGS.filter), False: DockingKalman(SETTINGS.filter)}
        position = np.array([-1.5, 0.05, 0.0, 0.05])
        for k in range(steps):
            z = position + chol @ rng.standard_normal(4)
            filters[True].update(z, sigma, k * dt, covariance=r)
            filters[False].update(z, sigma, k * dt)
        for correlated, kf in filters.items():
            error = kf.snapshot.mean[:4] - position
            value = error @ np.linalg.solve(kf.snapshot.covariance[:4, :4], error)
            (nees if correlated else nees_independent).append(value)
        p = filters[True].snapshot.covariance
        cross.append(p[1, 3] / np.sqrt(p[1, 1] * p[3, 3]))
    upper = chi2.ppf(0.999, 4 * runs) / runs
    assert 0.2 < float(np.mean(nees)) < upper
    assert float(np.mean(nees_independent)) > float(np.mean(nees))
    assert max(cross) < -0.5
