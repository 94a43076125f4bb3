"""The observation interval: a box over the docking state that holds the true state.

From the filter's last posterior (mean m, covariance P at time t_u) and the query time t:
- dt = t - t_u; mean m(t) = F(dt) m; covariance F P F' + Q(dt) (published as is).
- Per filter state i, half-width
      h_i = k sqrt((F P F')_ii) + a_i dt^2 / 2   (positions, yaw)
      h_i = k sqrt((F P F')_ii) + a_i dt         (rates)
  The first term bounds the error of the last posterior carried forward at constant velocity
  (F P F' without process noise); the second is the worst the vehicle's bounded acceleration
  a_i can add since then. While the marker is seen dt is ~0 and only the first term remains;
  while it is lost the box grows with dt, and past `timeout_s` it is flagged invalid.
- k: joint coverage c over the 8 filter states by Bonferroni, each two-sided at
  1 - (1 - c) / 8, k = Phi^-1(1 - (1 - c) / 16). Rates are also intersected with the
  vehicle's speed limits.
- Body velocities (contract: u, v, w, r): u = cos(psi) x' + sin(psi) y',
  v = -sin(psi) x' + cos(psi) y', w = z', r = psi'; their bounds come from interval arithmetic
  over the box of (psi, x', y'), so the body box holds the truth whenever the cage box does.
  The published mean and covariance of (u, v, w, r) are the first-order transform.
- psi's bounds are centred on the mean and are not wrapped (they may pass +-pi); compare a
  true yaw on the circle (Estimate.contains does).
- Bounds are widened by ROUNDING_SLACK * (1 + |bound|) so no rounding can shrink them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from perception.config import FilterSettings, IntervalSettings
from perception.filter import FilterSnapshot, process_noise, transition

__all__ = [
    "Estimate",
    "body_velocity_bounds",
    "bonferroni_k",
    "cos_interval",
    "invalid_estimate",
    "observation_interval",
    "sin_interval",
]

ROUNDING_SLACK = 1e-12
NO_ESTIMATE_AGE_S = 1.0e9
NO_ESTIMATE_HALF_WIDTH = 1.0e3


@dataclass(frozen=True)
class Estimate:
    """The published estimate in STATE_NAMES order (x, y, z, psi, u, v, w, r).

    mean (8,), covariance (8, 8), lower (8,), upper (8,); valid: the box may be used;
    age_s: seconds since the last fused detection (NO_ESTIMATE_AGE_S before the first);
    reason: why it is invalid ("" when valid). Every number is finite.
    """

    mean: np.ndarray
    covariance: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    valid: bool
    age_s: float
    reason: str = ""

    def contains(self, state: np.ndarray) -> np.ndarray:
        """Per-state containment of a true state (8,), yaw compared on the circle."""
        state = np.asarray(state, dtype=np.float64).copy()
        state[3] = self.mean[3] + math.remainder(state[3] - self.mean[3], 2.0 * math.pi)
        return (self.lower <= state) & (state <= self.upper)


@lru_cache(maxsize=16)
def bonferroni_k(coverage: float, n_states: int = 8) -> float:
    """k with P(|N(0,1)| <= k) = 1 - (1 - coverage) / n_states."""
    from scipy.stats import norm

    return float(norm.ppf(1.0 - (1.0 - coverage) / (2.0 * n_states)))


def cos_interval(lo: float, hi: float) -> tuple[float, float]:
    """Enclosure of cos over [lo, hi]."""
    if hi - lo >= 2.0 * math.pi:
        return -1.0, 1.0
    values = [math.cos(lo), math.cos(hi)]
    low, high = min(values), max(values)
    # cos has its maxima at 2 pi n and minima at pi + 2 pi n; a slack of 1e-12 rad counts
    # an extremum at the very edge as inside (rounding of the divisions must not lose it).
    two_pi, slack = 2.0 * math.pi, 1e-12
    if math.ceil((lo - slack) / two_pi) <= math.floor((hi + slack) / two_pi):
        high = 1.0
    if math.ceil((lo - math.pi - slack) / two_pi) <= math.floor((hi - math.pi + slack) / two_pi):
        low = -1.0
    return _outward(low, high)


def sin_interval(lo: float, hi: float) -> tuple[float, float]:
    """Enclosure of sin over [lo, hi] (sin x = cos(x - pi/2))."""
    return cos_interval(lo - 0.5 * math.pi, hi - 0.5 * math.pi)


def _outward(lo: float, hi: float) -> tuple[float, float]:
    # libm's cos is within 1 ulp, and the shift x - pi/2 in sin_interval moves the argument by
    # up to ~1 ulp of |x| (< 4e-15 for |x| < 16); 1e-14 absolute covers both for |x| < 16.
    # (Yaw bounds are a few radians at most; larger arguments get the trivial enclosure.)
    slack = 1e-14 if max(abs(lo), abs(hi)) < 16.0 else 2.0
    return max(lo - slack, -1.0), min(hi + slack, 1.0)


def _mul(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    products = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    return min(products), max(products)


def _add(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    return a[0] + b[0], a[1] + b[1]


def body_velocity_bounds(
    psi: tuple[float, float], x_rate: tuple[float, float], y_rate: tuple[float, float]
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Bounds of u = cos(psi) x' + sin(psi) y' and v = -sin(psi) x' + cos(psi) y' over a box
    (interval arithmetic; the caller pads for rounding)."""
    c = cos_interval(*psi)
    s = sin_interval(*psi)
    u_box = _add(_mul(c, x_rate), _mul(s, y_rate))
    v_box = _add(_mul((-s[1], -s[0]), x_rate), _mul(c, y_rate))
    return u_box, v_box


def invalid_estimate(reason: str, age_s: float = NO_ESTIMATE_AGE_S) -> Estimate:
    """A finite, clearly unusable estimate (valid False) for when there is nothing to say."""
    h = NO_ESTIMATE_HALF_WIDTH
    return Estimate(
        mean=np.zeros(8),
        covariance=np.eye(8) * h**2,
        lower=np.full(8, -h),
        upper=np.full(8, h),
        valid=False,
        age_s=float(min(age_s, NO_ESTIMATE_AGE_S)),
        reason=reason,
    )


def observation_interval(
    snapshot: FilterSnapshot | None,
    stamp: float,
    filter_settings: FilterSettings,
    interval_settings: IntervalSettings,
    detection_stamp: float | None = None,
) -> Estimate:
    """The estimate and its box at time `stamp` [s] from the last posterior (see module doc).

    detection_stamp: time [s] of the last fused detection when the posterior is newer (it
    was carried on by rate sensors, DockingKalman.extend); age_s and the timeout count from
    it. None: the posterior's own time.
    """
    if snapshot is None:
        return invalid_estimate("no marker detected yet")
    dt = stamp - snapshot.stamp
    if not (math.isfinite(dt) and dt >= 0.0):
        return invalid_estimate(f"query time {stamp} is before the last update", 0.0)
    age = dt if detection_stamp is None else stamp - detection_stamp
    k = bonferroni_k(interval_settings.coverage)
    f = transition(dt)
    accel = np.array([*filter_settings.max_accel_m_s2, filter_settings.max_yaw_accel_rad_s2])
    # m(t) = F m ;  P0(t) = F P F'
    mean = f @ snapshot.mean
    carried = f @ snapshot.covariance @ f.T
    published = carried + process_noise(dt, np.asarray(filter_settings.process_accel_std))
    half = k * np.sqrt(np.maximum(np.diag(carried), 0.0))
    half[:4] += 0.5 * accel * dt**2
    half[4:] += accel * dt
    lo = mean - half
    hi = mean + half
    # The vehicle cannot exceed its speed limits: intersect the rate bounds with them.
    limits = np.array([filter_settings.max_speed_m_s] * 3 + [filter_settings.max_yaw_rate_rad_s])
    lo[4:] = np.minimum(np.maximum(lo[4:], -limits), limits)
    hi[4:] = np.maximum(np.minimum(hi[4:], limits), -limits)

    u_box, v_box = body_velocity_bounds((lo[3], hi[3]), (lo[4], hi[4]), (lo[5], hi[5]))

    psi = mean[3]
    cp, sp = math.cos(psi), math.sin(psi)
    xdm, ydm = mean[4], mean[5]
    body_mean = np.array([*mean[:4], cp * xdm + sp * ydm, -sp * xdm + cp * ydm, mean[6], mean[7]])
    # Jacobian of (x, y, z, psi, u, v, w, r) with respect to the filter state.
    jac = np.eye(8)
    jac[4, 3], jac[4, 4], jac[4, 5] = -sp * xdm + cp * ydm, cp, sp
    jac[5, 3], jac[5, 4], jac[5, 5] = -cp * xdm - sp * ydm, -sp, cp
    covariance = jac @ published @ jac.T
    covariance = 0.5 * (covariance + covariance.T)

    lower = np.array([lo[0], lo[1], lo[2], lo[3], u_box[0], v_box[0], lo[6], lo[7]])
    upper = np.array([hi[0], hi[1], hi[2], hi[3], u_box[1], v_box[1], hi[6], hi[7]])
    # Each bound went through a handful of roundings (< 1e-15 relative each) on operands of
    # at most a few units, so 1e-12 * (1 + |bound|) covers them with room to spare.
    lower = lower - ROUNDING_SLACK * (1.0 + np.abs(lower))
    upper = upper + ROUNDING_SLACK * (1.0 + np.abs(upper))
    valid = age <= interval_settings.timeout_s
    reason = (
        "" if valid else f"marker lost for {age:.2f} s > timeout {interval_settings.timeout_s} s"
    )
    return Estimate(body_mean, covariance, lower, upper, valid, float(max(age, 0.0)), reason)
