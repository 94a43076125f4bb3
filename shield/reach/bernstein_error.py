"""Sampled error bounds of polynomial fits of ReLU, tanh and sigmoid (used by bernstein.py).

A fit is `q(t) = sum_k coeffs[:, k] t^k` over `t = (y - center) * inv_radius`, for N neurons,
each with input range [a, b] inside [center - radius, center + radius]. With
`h(t) = act(center + t / inv_radius)` and `e = h - q`, two sampled bounds of e on the fit's
domain |t| <= 1 + 2U (which holds the t of every y in [a, b]):

- `sampled_error`: the paper's eq. (BernErr), made rigorous. The paper takes
      eps = max_i |q(y_i) - act(y_i)| + (b - a) / m
  at the m cell centres y_i = a + (b - a)(i + 1/2)/m; its (b - a)/m term is a Lipschitz step
  with an assumed constant (the cell width times 1), not the error's own. Here the step is
  L * rho with rho = 1/m (+ rounding) the cells' half-width in t and L an upper bound of the
  TRUE Lipschitz constant of e, sup |h'(t) - q'(t)|: h'(t) ranges over radius * act'(D),
  D = the fit's domain in y (act' is monotone in |y| for tanh and sigmoid; for ReLU the
  slopes 0 and 1 that occur on D), q'(t) over q_1 +- sum_{k >= 2} k |q_k|, and L is the
  largest distance between the two ranges.
  The result is the symmetric interval [-eps, eps], as in the paper (I_sigma).
- `smooth_error` (tanh, sigmoid; tighter, asymmetric): per cell, by Taylor's theorem,
  `|e(t) - e(tau_j)| <= |e'(tau_j)| rho + sup|e''| rho^2 / 2`, or the Lipschitz step L rho
  where that is smaller, with `sup|e''| <= sup|act''| radius^2 + sum_k k (k - 1) |q_k|`.

Rounding: the sample positions y_j = fl(center + tau_j radius) are within `position_error`
of the exact ones (and radius is within 2U of 1 / inv_radius), the activation values within
the libm bound (shield.reach.rounding), the polynomial values within the dot-product bound;
all of it is added per neuron.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from shield.reach import rounding
from shield.reach.rounding import ETA, U

__all__ = ["activation_values", "sample_tables", "sampled_error", "smooth_error"]

#: sup |act'| (Lipschitz constant) and sup |act''| (upper bounds, rounded up).
LIPSCHITZ = {"relu": 1.0, "tanh": 1.0, "sigmoid": 0.25}
SECOND_DERIVATIVE = {"tanh": 0.7698004, "sigmoid": 0.0962251}
#: Bound of the libm error of tanh/sigmoid values (|values| <= 1), absolute.
_LIBM_VALUE_ERROR = {"relu": 0.0, "tanh": (rounding.LIBM_ULPS + 1) * 2.0**-52 + 2.0**-1021}
_LIBM_VALUE_ERROR["sigmoid"] = 0.5 * _LIBM_VALUE_ERROR["tanh"] + 2.0 * U + ETA


@cache
def sample_tables(order: int, n_cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell centres tau (m,), Vandermonde V (order+1, m) and its derivative V' (exact)."""
    tau = -1.0 + (2.0 * np.arange(n_cells) + 1.0) / n_cells
    k = np.arange(order + 1)
    vander = tau[None, :] ** k[:, None]
    deriv = np.zeros_like(vander)
    deriv[1:] = k[1:, None] * tau[None, :] ** (k[1:, None] - 1)
    for array in (tau, vander, deriv):
        array.setflags(write=False)
    return tau, vander, deriv


def activation_values(name: str, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """act(y) in float and a bound of its evaluation error (same shapes)."""
    if name == "relu":
        return np.maximum(y, 0.0), np.zeros_like(y)
    if name == "tanh":
        values = np.tanh(y)
        lo, hi = rounding.libm_enclosure(values)
        return values, np.maximum(values - lo, hi - values)
    # sigmoid(y) = 1/2 + tanh(y/2)/2: the tanh error halves, plus two roundings
    half = np.tanh(0.5 * y)
    lo, hi = rounding.libm_enclosure(half)
    values = 0.5 + 0.5 * half
    return values, 0.5 * np.maximum(half - lo, hi - half) + 2.0 * U + ETA


def _values(name: str, y: np.ndarray) -> np.ndarray:
    """act(y) in float (its error bound is `_LIBM_VALUE_ERROR`)."""
    if name == "relu":
        return np.maximum(y, 0.0)
    if name == "tanh":
        return np.tanh(y)
    return 0.5 + 0.5 * np.tanh(0.5 * y)


def _slope(name: str, y: np.ndarray) -> np.ndarray:
    """act'(y) in float (tanh' = 1 - tanh^2, sigmoid' = s (1 - s))."""
    if name == "tanh":
        value = np.tanh(y)
        return 1.0 - value * value
    value = 0.5 + 0.5 * np.tanh(0.5 * y)
    return value * (1.0 - value)


def _slope_range(
    name: str, center: np.ndarray, radius: np.ndarray, position_error: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sound [lo, hi] of act'(y), (N,) each, over the fit's whole domain: y within
    `position_error` of [c - r (1 + 4U), c + r (1 + 4U)] (t of [-1 - 2U, 1 + 2U]; the cells
    and the segments from a cell centre to any t of [a, b] lie there)."""
    reach = radius * (1.0 + 4.0 * U)
    a = rounding.down(center - reach)
    b = rounding.up(center + reach)
    if name == "relu":
        # slope 0 where y < 0, 1 where y > 0
        lo = np.where(a - position_error < 0.0, 0.0, 1.0)
        hi = np.where(b + position_error > 0.0, 1.0, 0.0)
        return lo, hi
    # tanh', sigmoid' are even and decrease in |y|: largest at the point of [a, b] nearest 0,
    # smallest at an end; float evaluation within a few U (pad 1e-15 absolute covers it) and
    # the widening moves them by at most sup|act''| position_error
    pad = SECOND_DERIVATIVE[name] * position_error + 1e-15
    peak = _slope(name, np.clip(0.0, a, b))
    ends = np.minimum(_slope(name, a), _slope(name, b))
    return np.maximum(rounding.down(ends - pad), 0.0), np.minimum(
        rounding.up(peak + pad), LIPSCHITZ[name]
    )


def lipschitz_bound(
    name: str,
    coeffs: np.ndarray,
    center: np.ndarray,
    radius: np.ndarray,
    position_error: np.ndarray,
) -> np.ndarray:
    """Upper bound (N,) of sup |h'(t) - q'(t)| over |t| <= 1 + 2U."""
    order = coeffs.shape[1] - 1
    slope_lo, slope_hi = _slope_range(name, center, radius, position_error)
    # h'(t) = act'(y) / inv_radius, 1 / inv_radius = radius (1 +- 2U)
    h_lo = rounding.down(slope_lo * radius * (1.0 - 4.0 * U))
    h_hi = rounding.up(slope_hi * radius * (1.0 + 4.0 * U))
    # q'(t) = q_1 + sum_{k >= 2} k q_k t^(k-1), |t^(k-1)| <= 1 + 8 k U
    if order >= 2:
        k = np.arange(2, order + 1, dtype=np.float64)
        rest = rounding.up(
            (np.abs(coeffs[:, 2:]) @ k)
            * ((1.0 + 8.0 * (order + 1) * U) * (1.0 + rounding.gamma(order + 2)))
        )
        q_lo = rounding.down(coeffs[:, 1] - rest)
        q_hi = rounding.up(coeffs[:, 1] + rest)
    else:
        q_lo = q_hi = coeffs[:, 1]
    # max |x - z| over x in [h_lo, h_hi], z in [q_lo, q_hi]
    return np.maximum(np.maximum(rounding.up(h_hi - q_lo), rounding.up(q_hi - h_lo)), 0.0)


def _position_error(center: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """|fl(c + tau r) - (c + tau / inv_radius)| for |tau| <= 1: 8 U (|c| + r)."""
    return rounding.up(8.0 * U * (np.abs(center) + radius))


def sampled_error(
    name: str,
    coeffs: np.ndarray,
    center: np.ndarray,
    radius: np.ndarray,
    n_cells: int,
) -> np.ndarray:
    """The paper's BernErr eps (N,) with the true Lipschitz constant (module docstring):
    |e(t)| <= eps for |t| <= 1 + 2U."""
    order = coeffs.shape[1] - 1
    tau, vander, _ = sample_tables(order, n_cells)
    position_error = _position_error(center, radius)
    # the sampling: act and q at the m cell centres, the largest |difference|
    values = _values(name, center[:, None] + tau[None, :] * radius[:, None])
    sampled = np.abs(values - coeffs @ vander).max(axis=1)
    # per neuron: libm error, the positions' error (act is L-Lipschitz), the float q(tau)
    # (|tau| <= 1, so each term is at most |q_k|), the subtraction
    sum_abs = np.abs(coeffs).sum(axis=1)
    pad = rounding.sum_up(
        _LIBM_VALUE_ERROR[name],
        LIPSCHITZ[name] * position_error * (1.0 + 4.0 * U),
        rounding.accumulated_error(sum_abs, order + 2, 1),
    )
    lipschitz = lipschitz_bound(name, coeffs, center, radius, position_error)
    # every |t| <= 1 + 2U lies within rho of a cell centre (with tau's rounding)
    rho = 1.0 / n_cells + 8.0 * U
    step = rounding.up(lipschitz * rho * (1.0 + 2.0 * U))
    return rounding.sum_up(rounding.up(sampled * (1.0 + 2.0 * U)), pad, step)


def smooth_error(
    name: str,
    coeffs: np.ndarray,
    center: np.ndarray,
    radius: np.ndarray,
    n_cells: int,
    sum_second: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lower, upper) of e on |t| <= 1 + 2U for tanh/sigmoid (Taylor-bounded cells)."""
    order = coeffs.shape[1] - 1
    tau, vander, deriv = sample_tables(order, n_cells)
    position_error = _position_error(center, radius)
    lipschitz = LIPSCHITZ[name]
    sample_y = center[:, None] + tau[None, :] * radius[:, None]
    values, value_error = activation_values(name, sample_y)
    value_error = value_error + (lipschitz * position_error)[:, None]
    if name == "tanh":
        slope = 1.0 - values * values  # tanh' = 1 - tanh^2
        slope_error = 2.0 * value_error + 4.0 * U
    else:
        slope = values * (1.0 - values)  # sigmoid' = s (1 - s)
        slope_error = value_error + 4.0 * U
    poly = coeffs @ vander
    poly_slope = coeffs @ deriv
    abs_coeffs = np.abs(coeffs)
    poly_error = rounding.accumulated_error(abs_coeffs @ np.abs(vander), order + 1, 1)
    poly_slope_error = rounding.accumulated_error(abs_coeffs @ np.abs(deriv), order + 1, 1)
    error = values - poly
    # e'(tau) = act'(y) / inv_radius - q'(tau); 1 / inv_radius = radius (1 +- 2U)
    error_slope = np.abs(slope * radius[:, None] - poly_slope)
    pad = rounding.up((value_error + poly_error + np.abs(error) * 4.0 * U) * (1.0 + 4.0 * U))
    rho = 1.0 / n_cells + 8.0 * U
    reach = rounding.up(
        rounding.up(
            (error_slope + (slope_error + 4.0 * U * np.abs(slope)) * radius[:, None])
            * (1.0 + 8.0 * U)
            + poly_slope_error
        )
        * rho
    )
    second = rounding.up(SECOND_DERIVATIVE[name] * radius * radius * (1.0 + 8.0 * U) + sum_second)
    curvature = rounding.up(0.5 * second * rounding.up(rho * rho))
    # the Lipschitz step where it is smaller than the Taylor step (both are sound)
    step = rounding.up(
        lipschitz_bound(name, coeffs, center, radius, position_error) * rho * (1.0 + 2.0 * U)
    )
    taylor_step = rounding.add_up(reach, curvature[:, None])
    # on cell j: e(t) in e(tau_j) +- (pad + min(Taylor step, Lipschitz step))
    spread = rounding.add_up(pad, np.minimum(taylor_step, step[:, None]))
    upper = np.max(rounding.add_up(error, spread), axis=1)
    lower = np.min(rounding.add_down(error, -spread), axis=1)
    return np.minimum(lower, 0.0), np.maximum(upper, 0.0)
