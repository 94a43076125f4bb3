"""Order-1 Bernstein fits of tanh / sigmoid in powers of y, in few numpy calls (hot path).

`bernstein.fit_unchecked(name, a, b, 1, "y", m, "tight")` specialised to order 1, what the
fused paths (`nn_linear_fast`, `nn_linear_propagate`) fit every tanh / sigmoid neuron with:
the same line and the same error bound terms (bernstein.py and bernstein_error.py's
docstrings derive them), written for order 1 so that the generic machinery (Vandermonde
products, stacked polynomial sums, einsum, the Horner loop) disappears. Order 1 in t:

    c = a / 2 + b / 2,  r = max(up(max(b - c, c - a)), 2^-40 (1 + |c|)),  s = fl(1 / r)
    q(t) = q0 + q1 t,  q0 = beta0 / 2 + beta1 / 2,  q1 = beta1 / 2 - beta0 / 2,
    beta_i = act(c -+ r)   (float values: the error is measured against the float q itself)

then the Taylor-bounded cells of `bernstein_error.smooth_error` on the m cell centres tau_j
(sum_k k |q_k| = |q1| (1 + 16 U)(1 + gamma(3)) rounded up,
sum k (k-1) |q_k| = 0, whose upward rounding `bernstein._polynomial_sums` makes ETA: kept, so
that the bounds agree), the 4 U overhang of t, and the conversion to y:
lam = fl(q1 s), mu = fl(fl(q1 e) + q0) with e = fl(-c s), its error gamma(6) (|q0| + |q1| reach)
(1 + gamma(6)) + 36 ETA (`bernstein._to_powers_of_y` at order 1). The line is bit for bit
the generic one; the error bound equals it up to the order of the float evaluation of q(tau).
Every rounding goes through `shield.reach.rounding`; tests compare with
`fit_unchecked` (tests/test_reach_nn2_propagate.py).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from shield.reach import rounding
from shield.reach.bernstein import _MIN_RADIUS, _OVERHANG
from shield.reach.bernstein_error import (
    LIPSCHITZ,
    SECOND_DERIVATIVE,
    activation_values,
    sample_tables,
)
from shield.reach.rounding import ETA, U

__all__ = ["chord_fit"]

_up = rounding.up
_abs = np.absolute
_maximum = np.maximum
_minimum = np.minimum
_tanh = np.tanh


@cache
def _constants(n_cells: int) -> tuple[np.ndarray, float, float, float]:
    """(tau (m,), rho, up(rho^2), the polynomial sums' factor) for m cells."""
    tau = sample_tables(1, n_cells)[0]
    rho = 1.0 / n_cells + 8.0 * U
    sums_factor = (1.0 + 16.0 * U) * (1.0 + rounding.gamma(3))
    return tau, rho, float(_up(rho * rho)), sums_factor


def _values(name: str, y: np.ndarray) -> np.ndarray:
    """act(y) in float (`bernstein_error._values`)."""
    if name == "tanh":
        return _tanh(y)
    return 0.5 + 0.5 * _tanh(0.5 * y)


def _slope_values(name: str, values: np.ndarray) -> np.ndarray:
    """act' from act's values: tanh' = 1 - tanh^2, sigmoid' = s (1 - s)."""
    if name == "tanh":
        return 1.0 - values * values
    return values * (1.0 - values)


def chord_fit(
    name: str, a: np.ndarray, b: np.ndarray, n_cells: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lam, mu, err_lo, err_hi), each (N,): act(y) - (lam y + mu) in [err_lo, err_hi] for
    every real y in [a, b] (a, b finite (N,), a <= b); name "tanh" or "sigmoid"."""
    tau, rho, rho_squared, sums_factor = _constants(n_cells)
    lipschitz = LIPSCHITZ[name]
    center = 0.5 * a + 0.5 * b
    radius = _up(_maximum(b - center, center - a))
    radius = _maximum(radius, _MIN_RADIUS * (1.0 + _abs(center)))
    inv_radius = 1.0 / radius
    beta_lo = _values(name, center - radius)
    beta_hi = _values(name, center + radius)
    # q0, q1: the Bernstein-to-monomial products by 1/2 are exact (but for underflow, which
    # does not matter: the error is measured against this float q)
    q0 = 0.5 * beta_lo + 0.5 * beta_hi
    q1 = 0.5 * beta_hi - 0.5 * beta_lo
    abs_q0, abs_q1 = _abs(q0), _abs(q1)
    # _polynomial_sums: sum k |q_k| (order 1), upward
    sum_first = _up(abs_q1 * sums_factor)
    # t beyond [-1, 1] by at most 4U: e moves by at most (L r + sup|q'|) 4U
    overhang = _up((lipschitz * radius * (1.0 + 8.0 * U) + sum_first) * _OVERHANG)
    lower, upper = _cells(name, q0, q1, abs_q0, abs_q1, center, radius, tau, rho, rho_squared)
    err_lo = rounding.add_down(lower, -overhang)
    err_hi = rounding.add_up(upper, overhang)
    # powers of y: q(s y + e) = q1 s y + (q1 e + q0), e = -c s (Horner at order 1)
    shift = -center * inv_radius
    lam = q1 * inv_radius
    mu = q1 * shift + q0
    reach = _up(inv_radius * _maximum(_abs(a), _abs(b)) * (1.0 + 4.0 * U) + _abs(shift))
    magnitude = _up((abs_q0 + abs_q1 * reach) * (1.0 + rounding.gamma(6)))
    conversion = rounding.add_up(_up(magnitude * rounding.gamma(6)), 36.0 * ETA)
    return lam, mu, rounding.add_down(err_lo, -conversion), rounding.add_up(err_hi, conversion)


def _cells(name, q0, q1, abs_q0, abs_q1, center, radius, tau, rho, rho_squared):
    """`bernstein_error.smooth_error` at order 1: (lower, upper) (N,) of e = h - q on
    |t| <= 1 + 2U from the m cells (Taylor step or Lipschitz step, whichever is smaller)."""
    lipschitz = LIPSCHITZ[name]
    position_error = _up(8.0 * U * (_abs(center) + radius))
    column = np.newaxis
    # the samples' libm error (per sample, as smooth_error) plus the positions' error
    values, value_error = activation_values(name, center[:, column] + tau * radius[:, column])
    value_error = value_error + (lipschitz * position_error)[:, column]
    slope = _slope_values(name, values)
    slope_error = (2.0 if name == "tanh" else 1.0) * value_error + 4.0 * U
    # q(tau) = q0 + q1 tau: a dot product of two terms, |q0| + |q1| |tau| its magnitude
    poly = q0[:, column] + q1[:, column] * tau
    abs_tau = _abs(tau)
    poly_error = rounding.accumulated_error(abs_q0[:, column] + abs_q1[:, column] * abs_tau, 2, 1)
    poly_slope_error = rounding.accumulated_error(abs_q1, 2, 1)
    error = values - poly
    # e'(tau) = act'(y) r - q1 (1 / inv_radius = r (1 +- 2U): in the 4U slope term)
    error_slope = _abs(slope * radius[:, column] - q1[:, column])
    pad = _up((value_error + poly_error + _abs(error) * (4.0 * U)) * (1.0 + 4.0 * U))
    reach = _up(
        _up(
            (error_slope + (slope_error + (4.0 * U) * _abs(slope)) * radius[:, column])
            * (1.0 + 8.0 * U)
            + poly_slope_error[:, column]
        )
        * rho
    )
    # sup|e''| <= sup|act''| r^2 + sum k (k - 1) |q_k| (ETA: the generic path's up(0))
    second = _up(SECOND_DERIVATIVE[name] * radius * radius * (1.0 + 8.0 * U) + ETA)
    curvature = _up(0.5 * second * rho_squared)
    step = _up(_lipschitz(name, q1, center, radius, position_error) * rho * (1.0 + 2.0 * U))
    taylor_step = rounding.add_up(reach, curvature[:, column])
    spread = rounding.add_up(pad, _minimum(taylor_step, step[:, column]))
    # e on cell j within e(tau_j) +- spread: ends (-lower, upper) by ONE upward rounding,
    # down(e - w) = -up(w - e) (negation is exact)
    ends = np.empty((2,) + error.shape)
    np.subtract(spread, error, out=ends[0])
    np.add(error, spread, out=ends[1])
    neg_lower, upper = np.maximum.reduce(_up(ends), axis=2)
    return _minimum(-neg_lower, 0.0), _maximum(upper, 0.0)


def _lipschitz(name, q1, center, radius, position_error):
    """`bernstein_error.lipschitz_bound` at order 1: sup |h'(t) - q1| over |t| <= 1 + 2U,
    h' = r act'(y) with act' (even, decreasing in |y|) ranging over [its smaller end value,
    its value at the point nearest 0] of the fit's domain, padded for rounding."""
    reach = radius * (1.0 + 4.0 * U)
    lo = rounding.down(center - reach)
    hi = _up(center + reach)
    pad = SECOND_DERIVATIVE[name] * position_error + 1e-15
    # act' at both ends and at the point of [lo, hi] nearest 0 (lo <= hi)
    ends = np.empty((3,) + lo.shape)
    ends[0], ends[1] = lo, hi
    _minimum(_maximum(lo, 0.0), hi, out=ends[2])
    slopes = _slope_values(name, _values(name, ends))
    slope_lo = _maximum(rounding.down(_minimum(slopes[0], slopes[1]) - pad), 0.0)
    slope_hi = _minimum(_up(slopes[2] + pad), LIPSCHITZ[name])
    h_lo = rounding.down(slope_lo * radius * (1.0 - 4.0 * U))
    h_hi = _up(slope_hi * radius * (1.0 + 4.0 * U))
    return _maximum(_maximum(_up(h_hi - q1), _up(q1 - h_lo)), 0.0)
