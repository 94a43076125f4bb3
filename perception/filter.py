"""Kalman filter (filterpy) over the vehicle's pose and its cage-frame rates.

Filter state, shape (8,): s = (x, y, z, psi, x', y', z', psi') in the cage frame C. (The
docking state's body velocities u, v, w, r are derived from it in perception.interval.)
Process model, when the applied command is not known: constant velocity, piecewise-constant
white acceleration per axis,
    s_k+1 = F s_k + G a,  F = [[I, dt I], [0, I]],  a ~ N(0, diag(sigma_a^2)),
sigma_a = process_accel_std (per axis; a fraction of the vehicle's max acceleration). When it
is known ([filter] process_model = "vehicle_model"): the plant model itself (an extended
Kalman prediction, perception.process_model) with the smaller model-mismatch noise
model_accel_std.
Measurement: z = (x, y, z, psi) = H s + n, H = [I 0], n ~ N(0, R(range, viewing angle)).
Rate sensors (perception.sensors: gyro psi', DVL x', y', z') taken between two frames are
fused at their own sample times before the frame (predict to the sample, update, predict on);
they are not used to initialise the filter nor right after a gap.
Innovations are gated by a chi-square test (4 dof); a run of gated detections restarts the
filter from the newest measurement (the old estimate was wrong, not the new ones).
After a gap without measurements (the marker was lost for longer than `gap_s`) the prior is
the published interval itself read as k-sigma bounds (bounded-acceleration widening), with no
position-rate correlation, so a stale velocity cannot be "confirmed" by the first new
position. After `timeout_s` the filter restarts from the new measurement.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.config import FilterSettings
from perception.sensors import RateMeasurement

__all__ = ["DockingKalman", "FilterSnapshot", "transition", "process_noise", "wrap_angle"]

N_FILTER = 8
N_MEAS = 4
log = logging.getLogger(__name__)
_GATE_LOG_INTERVAL_S = 1.0  # at most one "sample gated" warning per this much sample time


def wrap_angle(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def transition(dt: float) -> np.ndarray:
    """F(dt), shape (8, 8): constant velocity."""
    f = np.eye(N_FILTER)
    f[:N_MEAS, N_MEAS:] = dt * np.eye(N_MEAS)
    return f


def process_noise(dt: float, accel_std: np.ndarray) -> np.ndarray:
    """Q(dt), shape (8, 8), for piecewise-constant white acceleration of std accel_std (4,).

    Per axis: Q = sigma^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].
    """
    q = np.zeros((N_FILTER, N_FILTER))
    var = np.asarray(accel_std, dtype=np.float64) ** 2
    idx = np.arange(N_MEAS)
    q[idx, idx] = var * dt**4 / 4.0
    q[idx, idx + N_MEAS] = var * dt**3 / 2.0
    q[idx + N_MEAS, idx] = var * dt**3 / 2.0
    q[idx + N_MEAS, idx + N_MEAS] = var * dt**2
    return q


@dataclass(frozen=True)
class FilterSnapshot:
    """The posterior after the last accepted measurement: mean (8,), covariance (8, 8), its
    time [s] (monotonic), and the number of measurements fused since (re)initialisation."""

    mean: np.ndarray
    covariance: np.ndarray
    stamp: float
    updates: int


class DockingKalman:
    """filterpy.kalman.KalmanFilter with the docking process model, gating and restart."""

    def __init__(
        self,
        settings: FilterSettings,
        *,
        timeout_s: float = math.inf,
        gap_s: float = math.inf,
        k: float = 3.0,
        step_s: float = 0.1,
        vehicle=None,
        rate_model_accel_std: Sequence[float] | None = None,
    ) -> None:
        """timeout_s: restart after this long without a measurement; gap_s: a longer pause
        is a lost-marker gap (worst-case prediction); k: the interval's sigma multiplier;
        step_s: longest prediction sub-step [s] (the frame period); vehicle: the plant's
        VehicleParams, for the vehicle-model prediction when the command is known;
        rate_model_accel_std (4,): the vehicle-model noise (x, y, z, yaw) of the axes whose
        rates a fused sensor measures (DVL: x, y, z; gyro: yaw) over the update that fuses
        it (validated separately, see configs/perception.toml [sensors])."""
        from filterpy.kalman import KalmanFilter
        from scipy.stats import chi2

        self.settings = settings
        self.timeout_s = timeout_s
        self.gap_s = gap_s
        self.step_s = step_s
        self.vehicle = vehicle
        self._model_accel_std = np.asarray(settings.model_accel_std, dtype=np.float64)
        self._rate_model_accel_std = (
            self._model_accel_std
            if rate_model_accel_std is None
            else np.asarray(rate_model_accel_std, dtype=np.float64)
        )
        # The noise of the current update's predictions (set per update from its samples).
        self._step_accel_std = self._model_accel_std
        self._kf = KalmanFilter(dim_x=N_FILTER, dim_z=N_MEAS)
        self._kf.H = np.hstack([np.eye(N_MEAS), np.zeros((N_MEAS, N_MEAS))])
        self._accel_std = np.asarray(settings.process_accel_std, dtype=np.float64)
        self._worst_accel_std = (
            np.array([*settings.max_accel_m_s2, settings.max_yaw_accel_rad_s2]) / k
        )
        self._gate = float(chi2.ppf(settings.gate_probability, N_MEAS))
        self._rate_gate = {m: float(chi2.ppf(settings.gate_probability, m)) for m in (1, 2, 3)}
        self.rate_updates = 0
        self.rate_rejections = 0
        self._gate_logged_at, self._gate_logged_count = -math.inf, 0
        self._rejections = 0
        self.snapshot: FilterSnapshot | None = None
        # The posterior carried past the last frame by rate samples alone (see extend).
        self.extended: FilterSnapshot | None = None

    @property
    def initialised(self) -> bool:
        return self.snapshot is not None

    def reset(self) -> None:
        """Forget the estimate (the next measurement initialises the filter)."""
        self.snapshot = None
        self.extended = None
        self._rejections = 0

    def _initialise(self, z: np.ndarray, r: np.ndarray, stamp: float) -> None:
        s = self.settings
        # Unknown rates: uniform over +-max, variance max^2 / 3.
        rate_var = np.array([s.max_speed_m_s] * 3 + [s.max_yaw_rate_rad_s]) ** 2 / 3.0
        self._kf.x = np.concatenate([z, np.zeros(N_MEAS)]).reshape(N_FILTER, 1)
        self._kf.P = np.diag(np.concatenate([np.diag(r), rate_var]))
        self._rejections = 0
        self.snapshot = FilterSnapshot(self._kf.x.ravel().copy(), self._kf.P.copy(), stamp, 1)
        self.extended = None

    def _predict_model(self, command: np.ndarray, h: float, substeps: int) -> None:
        """Extended-Kalman prediction through the vehicle model, `substeps` steps of h [s]."""
        from perception.process_model import model_jacobian, model_step

        kf = self._kf
        q = process_noise(h, self._step_accel_std)
        for _ in range(substeps):
            mean = kf.x.ravel()
            g = model_jacobian(mean, command, h, self.vehicle)
            # x = g(x, command) ;  P = G P G' + Q
            kf.x = model_step(mean, command, h, self.vehicle).reshape(N_FILTER, 1)
            kf.P = g @ kf.P @ g.T + q

    def _use_model_noise_for(self, samples: Sequence[RateMeasurement]) -> None:
        """Per axis, the rate-sensor model noise when a sample measures that axis's rate
        (filter indices 4..7 = axes x, y, z, yaw), else the camera-only one."""
        measured = np.zeros(N_MEAS, dtype=bool)
        for sample in samples:
            for index in sample.indices:
                measured[index - N_MEAS] = True
        self._step_accel_std = np.where(measured, self._rate_model_accel_std, self._model_accel_std)

    def _predict(self, dt: float, command: np.ndarray | None) -> None:
        """Predict kf.x, kf.P over dt [s] in sub-steps of at most step_s: the vehicle model
        when the command is given, else constant velocity."""
        if dt <= 0.0:
            return
        # Over one long step the piecewise-constant acceleration would tie velocity to
        # position rigidly (a dropped frame or two): sub-steps.
        substeps = max(1, math.ceil(dt / self.step_s - 1e-9))
        h = dt / substeps
        if command is not None:
            self._predict_model(command, h, substeps)
            return
        kf = self._kf
        kf.F = transition(h)
        kf.Q = process_noise(h, self._accel_std)
        for _ in range(substeps):
            # x = F x ;  P = F P F' + Q
            kf.predict()

    def _update_rates(self, sample: RateMeasurement) -> None:
        """Kalman update with a linear rate measurement z = s[indices] + n (gated: an outlier
        is logged and dropped)."""
        kf = self._kf
        idx = list(sample.indices)
        h = np.zeros((len(idx), N_FILTER))
        h[np.arange(len(idx)), idx] = 1.0
        r = np.diag(np.asarray(sample.sigma, dtype=np.float64) ** 2)
        innovation = np.asarray(sample.value, dtype=np.float64) - kf.x.ravel()[idx]
        # S = H P H' + R ;  d^2 = y' S^-1 y ;  K = P H' S^-1 ;  x += K y
        s_matrix = h @ kf.P @ h.T + r
        distance2 = float(innovation @ np.linalg.solve(s_matrix, innovation))
        if distance2 > self._rate_gate[len(idx)]:
            self.rate_rejections += 1
            # One line a second at most: after a collision (the vehicle stops dead) or a
            # mission change the samples disagree with the filter in bursts of dozens.
            if sample.stamp - self._gate_logged_at >= _GATE_LOG_INTERVAL_S:
                more = self.rate_rejections - self._gate_logged_count - 1
                since = f" (and {more} more since the last report)" if more else ""
                log.warning("%s sample gated: d^2 = %.1f%s", sample.source, distance2, since)
                self._gate_logged_at, self._gate_logged_count = sample.stamp, self.rate_rejections
            return
        gain = np.linalg.solve(s_matrix, h @ kf.P).T
        kf.x = kf.x + gain @ innovation.reshape(-1, 1)
        # Joseph form: P = (I - K H) P (I - K H)' + K R K'
        i_kh = np.eye(N_FILTER) - gain @ h
        kf.P = i_kh @ kf.P @ i_kh.T + gain @ r @ gain.T
        self.rate_updates += 1

    def extend(
        self, rates: Sequence[RateMeasurement], command: np.ndarray | None = None
    ) -> FilterSnapshot | None:
        """The last frame's posterior carried forward by the rate samples taken after it.

        From `snapshot` (time t_u), the samples with t_u < stamp <= t_u + step_s (one
        frame period, so one command: past it, with the marker lost, the positions need the
        worst-case widening of perception.interval, which the Gaussian prediction does not
        give under a model bias or a changed command) are fused in time order (vehicle-model
        prediction with `command`, else constant velocity); the result, at the newest
        sample's time, is kept in `extended` and returned (None when no sample qualifies).
        `snapshot` itself is left as it is: the next frame starts from it again and re-fuses
        the same samples, so nothing is counted twice and a frame arriving after a later
        sample is still in order.
        """
        if self.snapshot is None:
            return None
        start = self.snapshot.stamp
        usable = sorted(
            (item for item in rates if start < item.stamp <= start + self.step_s + 1e-9),
            key=lambda item: item.stamp,
        )
        if not usable:
            return None
        kf = self._kf
        kf.x = self.snapshot.mean.reshape(N_FILTER, 1).copy()
        kf.P = self.snapshot.covariance.copy()
        self._use_model_noise_for(usable)
        if command is not None and self.vehicle is not None:
            command = np.asarray(command, dtype=np.float64)
        else:
            command = None
        now = start
        for sample in usable:
            self._predict(sample.stamp - now, command)
            now = sample.stamp
            self._update_rates(sample)
        kf.x[3, 0] = wrap_angle(kf.x[3, 0])
        covariance = 0.5 * (kf.P + kf.P.T)
        self.extended = FilterSnapshot(kf.x.ravel().copy(), covariance, now, self.snapshot.updates)
        return self.extended

    def latest(self) -> FilterSnapshot | None:
        """The newest posterior: `extended` when it is past `snapshot`, else `snapshot`."""
        extended, snapshot = self.extended, self.snapshot
        if extended is not None and snapshot is not None and extended.stamp > snapshot.stamp:
            return extended
        return snapshot

    def _worst_case_prior(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Prior after a lost-marker gap of dt [s]: the published box as k-sigma bounds.

        Per axis, sigma_pos = sqrt((F P F')_pp) + a dt^2 / (2 k), sigma_rate =
        sqrt((F P F')_vv) + a dt / k (capped at the speed limit), no cross-covariance: a
        position seen after the gap says nothing certain about how the rate changed in it.
        """
        f = transition(dt)
        mean = f @ self.snapshot.mean
        carried = f @ self.snapshot.covariance @ f.T
        accel = self._worst_accel_std  # max acceleration / k
        limits = np.array([self.settings.max_speed_m_s] * 3 + [self.settings.max_yaw_rate_rad_s])
        std = np.sqrt(np.maximum(np.diag(carried), 0.0))
        std[:N_MEAS] += 0.5 * accel * dt**2
        std[N_MEAS:] = np.minimum(std[N_MEAS:] + accel * dt, limits)
        return mean.reshape(N_FILTER, 1), np.diag(std**2)

    def update(
        self,
        z: np.ndarray,
        sigma: np.ndarray,
        stamp: float,
        command: np.ndarray | None = None,
        rates: Sequence[RateMeasurement] = (),
        covariance: np.ndarray | None = None,
    ) -> str | None:
        """Fuse measurement z (4,) with std sigma (4,) taken at `stamp` [s].

        covariance (4, 4): the full measurement covariance (correlated errors) in place of
        diag(sigma^2), when given.

        command (4,): the command applied since the last update, if known (and a vehicle was
        given, and the last update is one frame period back): the prediction then runs the
        vehicle model (perception.process_model) with the smaller model-mismatch noise;
        otherwise constant velocity.
        rates: gyro / DVL samples (perception.sensors); those taken after the last update and
        at or before `stamp` are fused first, each at its own time (not after a gap).
        Returns None when fused (or used to initialise), else the reason it was gated out.
        """
        z = np.asarray(z, dtype=np.float64).reshape(N_MEAS).copy()
        r = np.diag(np.asarray(sigma, dtype=np.float64) ** 2)
        if covariance is not None:
            r = np.asarray(covariance, dtype=np.float64).reshape(N_MEAS, N_MEAS)
        if self.snapshot is None:
            self._initialise(z, r, stamp)
            return None
        dt = stamp - self.snapshot.stamp
        if not dt >= 0.0:
            return f"measurement time {stamp} is before the last update {self.snapshot.stamp}"
        if dt > self.timeout_s:
            self._initialise(z, r, stamp)
            return None
        kf = self._kf
        if dt > self.gap_s:
            kf.x, kf.P = self._worst_case_prior(dt)
        else:
            kf.x = self.snapshot.mean.reshape(N_FILTER, 1).copy()
            kf.P = self.snapshot.covariance.copy()
            # The model needs the command of every period it spans: only one period is known.
            one_period = 0.0 < dt <= 1.5 * self.step_s
            use_model = command is not None and self.vehicle is not None and one_period
            if use_model:
                command = np.asarray(command, dtype=np.float64)
            # Rate samples (gyro, DVL) taken since the last update, fused in time order at
            # their own times: predict to each, update, and on to the frame.
            now = self.snapshot.stamp
            usable = sorted(
                (item for item in rates if now < item.stamp <= stamp), key=lambda item: item.stamp
            )
            self._use_model_noise_for(usable)
            for sample in usable:
                self._predict(sample.stamp - now, command if use_model else None)
                now = sample.stamp
                self._update_rates(sample)
            self._predict(stamp - now, command if use_model else None)
        # Yaw innovation on the circle: bring z_psi within pi of the prediction.
        z[3] = kf.x[3, 0] + wrap_angle(z[3] - kf.x[3, 0])
        innovation = z - (kf.H @ kf.x).ravel()
        # S = H P H' + R ;  d^2 = y' S^-1 y
        s_matrix = kf.H @ kf.P @ kf.H.T + r
        distance2 = float(innovation @ np.linalg.solve(s_matrix, innovation))
        if distance2 > self._gate:
            self._rejections += 1
            if self._rejections >= self.settings.reinit_after_rejections:
                self._initialise(z, r, stamp)
                return None
            return f"innovation gated: d^2 = {distance2:.1f} > {self._gate:.1f}"
        self._rejections = 0
        kf.update(z.reshape(N_MEAS, 1), R=r)
        kf.x[3, 0] = wrap_angle(kf.x[3, 0])
        # Joseph form keeps P symmetric positive definite; symmetrise the rounding residue.
        covariance = 0.5 * (kf.P + kf.P.T)
        self.snapshot = FilterSnapshot(
            kf.x.ravel().copy(), covariance, stamp, self.snapshot.updates + 1
        )
        self.extended = None
        return None
