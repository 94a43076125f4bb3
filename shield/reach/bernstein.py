"""Bernstein-polynomial over-approximations of ReLU, tanh and sigmoid with rigorous errors.

For N neurons at once, each with an input range [a, b], a fit of order d is a polynomial
`q(t) = sum_k coeffs[:, k] t^k` in the normalised variable `t = (y - center) * inv_radius`
(t in [-1, 1] up to rounding) and an error interval such that, for every real y in [a, b],

    act(y) - q((y - center) * inv_radius)  in  [err_lo, err_hi]          (exact arithmetic)

`q` is the Bernstein polynomial of the paper's eq. (Bern), `sum_i act(y_i) C(d,i) s^i (1-s)^(d-i)`
with nodes y_i = a + (b - a) i / d, written over t (the monomial coefficients in t are
well conditioned; in y they are not, for ranges far from 0). `variable="y"` converts to powers
of y (center 0, inv_radius 1) and adds the conversion's rounding to the error.

Error bounds, `error="sampled"`: the paper's eq. BernErr (max sampled |act - q| at m cell
centres plus a Lipschitz step), made rigorous with the true Lipschitz constant of act - q
(shield.reach.bernstein_error) - plain POLAR, the baseline mode of nn_reach. `error="tight"`
(default; every bound rigorous):

- ReLU: `h(t) = relu(y(t))` is convex and piecewise linear with its kink at t0 = -center *
  inv_radius. The Bernstein operator reproduces lines, preserves convexity and lies above a
  convex function, so `h - B_d h` lies in [-(B_d h)(t0), 0] on [-1, 1] (on each linear piece,
  B_d h - h is convex with values 0 at the ends of [-1, 1] and (B_d h)(t0) at the kink).
  (B_d h)(t0) is bounded by evaluating the non-negative Bernstein sum upward at both ends of
  an interval around t0 (convexity: the maximum is at an end).
- tanh, sigmoid: the error e(t) = h(t) - q(t) is sampled at the centres tau_j of m cells of
  half-width rho covering [-1, 1]; on each cell, by Taylor's theorem,
  `|e(t)| <= |e(tau_j)| + |e'(tau_j)| rho + sup|e''| rho^2 / 2` (or the Lipschitz step of
  BernErr where smaller), with `sup|e''| <= sup|act''| radius^2 + sum_k k (k - 1) |q_k|`
  (|tanh''| <= 4 / (3 sqrt 3), |sigmoid''| <= 1 / (6 sqrt 3)).
- Rounding: for ReLU the float node values and monomial coefficients differ from the exact
  Bernstein polynomial's; with A = |center| + radius every such term is at most a constant
  (from the basis matrix) times U A, added with a factor 2 to spare (`_relu_slop`). For
  tanh/sigmoid the samples are compared with the float polynomial itself, and the sample
  evaluation errors are bounded term by term (shield.reach.rounding). t slightly beyond
  [-1, 1] (the rounding of inv_radius) is covered by a Lipschitz step of 4 U.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import cache
from math import comb

import numpy as np

from shield.reach import rounding
from shield.reach.bernstein_error import (
    LIPSCHITZ,
    activation_values,
    sampled_error,
    smooth_error,
)
from shield.reach.rounding import ETA, U

__all__ = [
    "BernsteinFit",
    "bernstein_fit",
    "bernstein_relu",
    "bernstein_tanh",
    "bernstein_sigmoid",
    "evaluate_fit",
    "MAX_ORDER",
]

MAX_ORDER = 16
"""Highest supported order (the basis conversion matrix is exact up to here)."""

ERROR_BOUNDS = ("tight", "sampled")
"""`error="tight"`: ReLU by convexity, tanh/sigmoid by Taylor-bounded samples; "sampled": the
paper's eq. BernErr with the true Lipschitz constant (shield.reach.bernstein_error)."""


#: Slack on |t| <= 1: t = (y - c) * fl(1 / r) with |y - c| <= r is at most 1 + U.
_OVERHANG = 4.0 * U
#: Smallest normalising radius, relative to 1 + |center| (avoids inv_radius overflow).
_MIN_RADIUS = 2.0**-40


@dataclass(frozen=True, eq=False)
class BernsteinFit:
    """Fits of one activation for N neurons (see the module docstring for the guarantee).

    coeffs: (N, order + 1) monomial coefficients of q in t (or in y when center is 0 and
    inv_radius is 1); center, inv_radius: (N,); err_lo <= 0 <= err_hi: (N,).
    """

    activation: str
    order: int
    coeffs: np.ndarray
    center: np.ndarray
    inv_radius: np.ndarray
    err_lo: np.ndarray
    err_hi: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Symmetric error bound max(-err_lo, err_hi), (N,)."""
        return np.maximum(-self.err_lo, self.err_hi)


@cache
def _bernstein_to_monomial(order: int) -> np.ndarray:
    """M (d+1, d+1): q_k = sum_i M[k, i] beta_i, b_i(t) = C(d,i) ((1+t)/2)^i ((1-t)/2)^(d-i).

    Entries are dyadic rationals with small numerators, exact in float64 for order <= 16.
    """
    d = order
    matrix = np.zeros((d + 1, d + 1))
    for i in range(d + 1):
        # coefficients of (1 + t)^i (1 - t)^(d - i), exact integers
        poly = [1]
        for factor in [(1, 1)] * i + [(1, -1)] * (d - i):
            new = [0] * (len(poly) + 1)
            for k, c in enumerate(poly):
                new[k] += c * factor[0]
                new[k + 1] += c * factor[1]
            poly = new
        for k, c in enumerate(poly):
            matrix[k, i] = float(Fraction(comb(d, i) * c, 2**d))
    matrix.setflags(write=False)
    return matrix


@cache
def _nodes(order: int) -> np.ndarray:
    """Bernstein nodes t_i = -1 + 2 i / d (float; their rounding is in the node error)."""
    nodes = np.linspace(-1.0, 1.0, order + 1)
    nodes.setflags(write=False)
    return nodes


@cache
def _powers(order: int) -> np.ndarray:
    """Exponents 0..order as floats (for Vandermonde rows)."""
    powers = np.arange(order + 1, dtype=np.float64)
    powers.setflags(write=False)
    return powers


def _polynomial_sums(coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper bounds of sum |q_k|, sum k |q_k| and sum k (k-1) |q_k| over |t| <= 1 + 4U."""
    order = coeffs.shape[1] - 1
    k = np.arange(order + 1, dtype=np.float64)
    weights = np.stack([np.ones_like(k), k, k * (k - 1.0)], axis=1)
    sums = np.abs(coeffs) @ weights
    # (1 + 4U)^k <= 1 + 8 k U for these k; the float sums of at most order+1 terms inflate too
    factor = (1.0 + 8.0 * (order + 1) * U) * (1.0 + rounding.gamma(order + 2))
    sums = rounding.up(sums * factor)
    return sums[:, 0], sums[:, 1], sums[:, 2]


def bernstein_fit(
    activation: str,
    a: np.ndarray,
    b: np.ndarray,
    order: int,
    *,
    variable: str = "t",
    n_cells: int = 32,
    error: str = "tight",
) -> BernsteinFit:
    """Bernstein fit of `activation` on [a, b] (arrays (N,)) of `order` with a rigorous error.

    variable "t": coefficients over t = (y - center) * inv_radius; "y": over y itself.
    n_cells: sampling cells m of the sampled error bounds (tanh/sigmoid always, ReLU with
        error="sampled").
    error: "tight" or "sampled" (the paper's BernErr, rigorous; see ERROR_BOUNDS).
    """
    if activation not in LIPSCHITZ:
        raise ValueError(f"no Bernstein fit for activation {activation!r}")
    if not 1 <= order <= MAX_ORDER:
        raise ValueError(f"Bernstein order {order} outside 1..{MAX_ORDER}")
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    b = np.asarray(b, dtype=np.float64).reshape(-1)
    if a.shape != b.shape or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("Bernstein fit needs finite a, b of one shape")
    if np.any(a > b):
        raise ValueError("Bernstein fit needs a <= b")
    if variable not in ("t", "y"):
        raise ValueError(f"variable must be 't' or 'y', got {variable!r}")
    if error not in ERROR_BOUNDS:
        raise ValueError(f"error must be one of {ERROR_BOUNDS}, got {error!r}")
    if not 1 <= int(n_cells) <= 4096:
        raise ValueError(f"n_cells {n_cells} outside 1..4096")
    return fit_unchecked(activation, a, b, order, variable, int(n_cells), error)


def fit_unchecked(
    activation: str,
    a: np.ndarray,
    b: np.ndarray,
    order: int,
    variable: str,
    n_cells: int = 32,
    error: str = "tight",
) -> BernsteinFit:
    """`bernstein_fit` without argument checks: a, b finite (N,) with a <= b (hot path)."""
    if activation == "relu" and error == "tight":
        return _relu_fit(a, b, order, variable)
    center = 0.5 * a + 0.5 * b
    radius = rounding.up(np.maximum(b - center, center - a))
    radius = np.maximum(radius, _MIN_RADIUS * (1.0 + np.abs(center)))
    inv_radius = 1.0 / radius

    node_y = center[:, None] + _nodes(order)[None, :] * radius[:, None]
    # the node values' errors do not matter here: the error is measured against the float
    # polynomial itself
    beta = activation_values(activation, node_y)[0]
    coeffs = beta @ _bernstein_to_monomial(order).T
    if error == "sampled":
        # the paper's I_sigma = [-eps, eps]; eps covers |t| <= 1 + 2U (no overhang term)
        eps = sampled_error(activation, coeffs, center, radius, n_cells)
        fit = BernsteinFit(activation, order, coeffs, center, inv_radius, -eps, eps)
        if variable == "y":
            return _to_powers_of_y(fit, a, b, _polynomial_sums(coeffs)[0])
        return fit
    sum_abs, sum_first, sum_second = _polynomial_sums(coeffs)
    # t beyond [-1, 1] by at most 4U: e moves by at most (L r + sup|q'|) 4U
    lipschitz = LIPSCHITZ[activation]
    overhang = rounding.up((lipschitz * radius * (1.0 + 8.0 * U) + sum_first) * _OVERHANG)
    lower, upper = smooth_error(activation, coeffs, center, radius, n_cells, sum_second)
    # the samples compare act with the float polynomial itself: no coefficient error
    err_lo, err_hi = rounding.add_down(lower, -overhang), rounding.add_up(upper, overhang)

    fit = BernsteinFit(activation, order, coeffs, center, inv_radius, err_lo, err_hi)
    if variable == "y":
        return _to_powers_of_y(fit, a, b, sum_abs)
    return fit


@cache
def _relu_slop(order: int) -> tuple[float, float, float]:
    """Constants K_lo, K_hi, K_y: relu fit rounding slop <= K U (|c| + r) (see _relu_fit)."""
    matrix = np.abs(_bernstein_to_monomial(order))
    row_sums = matrix.sum(axis=1)  # over i, per power k
    k = np.arange(order + 1)
    # beta_i <= |c| + r = A, so sum_k |q_k| <= m1 A, sum_k k |q_k| <= m1d A (+ tiny rounding)
    m1 = float(row_sums.sum()) * 1.01
    m1d = float((k * row_sums).sum()) * 1.01
    m1y = float((3.0**k * row_sums).sum()) * 1.01
    d = order
    delta = 8.0 + 2.0 * (d + 3) * m1  # node errors + coefficient rounding
    overhang = 4.0 * (1.01 + m1d)  # t beyond [-1, 1] by 4U
    evaluation = (2 * d + 5) * m1  # float q(tau)
    k_hi = 2.0 * (delta + overhang)
    k_lo = 2.0 * (2.0 * delta + 4.0 + overhang + evaluation)
    k_y = 2.0 * (3 * d + 4) * m1y  # y conversion for |c| <= r
    return k_lo, k_hi, k_y


def _relu_fit(a: np.ndarray, b: np.ndarray, order: int, variable: str) -> BernsteinFit:
    """Lean ReLU fit (hot path). Errors as in the module docstring with an a-priori slop:

    With A = |c| + r, every node value is <= A, so the coefficient magnitudes are bounded by
    constants times A (the Bernstein-to-monomial matrix's row sums), and every rounding term
    of the generic path (node positions 8 U A, coefficient rounding, the 4U overhang, the
    float evaluation of q at the kink, the kink's 2U position error) is at most a constant
    times U A: `_relu_slop` adds them up with a factor 2 to spare.
    """
    center = 0.5 * a + 0.5 * b
    radius = rounding.up(np.maximum(b - center, center - a))
    radius = np.maximum(radius, _MIN_RADIUS * (1.0 + np.abs(center)))
    inv_radius = 1.0 / radius
    beta = np.maximum(center[:, None] + _nodes(order)[None, :] * radius[:, None], 0.0)
    coeffs = beta @ _bernstein_to_monomial(order).T
    k_lo, k_hi, k_y = _relu_slop(order)
    scale_a = rounding.up(np.abs(center) + radius) * U
    # h - B_d h in [-(B_d h)(t0), 0]; (B_d h)(t0) <= q(tau) + slop, 0 when the kink is outside
    kink = -center * inv_radius
    inside = np.abs(kink) <= 1.0 + 4.0 * U
    if order == 1:
        value = coeffs[:, 0] + coeffs[:, 1] * np.clip(kink, -1.0, 1.0)
    else:
        value = np.einsum("nk,nk->n", coeffs, np.clip(kink, -1.0, 1.0)[:, None] ** _powers(order))
    tiny = 64.0 * (order + 2) ** 2 * ETA
    err_lo = -rounding.up(np.where(inside, np.maximum(value, 0.0), 0.0) + k_lo * scale_a + tiny)
    err_hi = rounding.up(k_hi * scale_a + tiny)
    fit = BernsteinFit("relu", order, coeffs, center, inv_radius, err_lo, err_hi)
    if variable == "t":
        return fit
    straddling = np.all(np.abs(center) <= radius)
    if not straddling:
        sum_abs = _polynomial_sums(coeffs)[0]
        return _to_powers_of_y(fit, a, b, sum_abs)
    # |c| <= r: s |y| + |e| <= 3 (1 + 4U), so the conversion error is <= k_y U A
    poly = _horner_to_y(coeffs, center, inv_radius)
    conversion = k_y * scale_a + tiny
    zeros = np.zeros_like(center)
    return BernsteinFit(
        "relu",
        order,
        poly,
        zeros,
        zeros + 1.0,
        rounding.down(err_lo - conversion),
        rounding.up(err_hi + conversion),
    )


def _horner_to_y(coeffs: np.ndarray, center: np.ndarray, inv_radius: np.ndarray) -> np.ndarray:
    """Coefficients in y of q(s y + e), e = -c s, by Horner on coefficient arrays."""
    order = coeffs.shape[1] - 1
    s = inv_radius
    e = -center * s
    poly = np.zeros_like(coeffs)
    poly[:, 0] = coeffs[:, order]
    for k in range(order - 1, -1, -1):
        shifted = poly * e[:, None]
        shifted[:, 1:] += poly[:, :-1] * s[:, None]
        shifted[:, 0] += coeffs[:, k]
        poly = shifted
    return poly


def _to_powers_of_y(
    fit: BernsteinFit, a: np.ndarray, b: np.ndarray, sum_abs: np.ndarray
) -> BernsteinFit:
    """Rewrite q(s y + e) (e = -c s) in powers of y; add the conversion's rounding to the error.

    Horner on coefficient arrays: P <- P (s y + e) + q_k. Each computed coefficient of y^j is
    sum_k q_k C(k, j) s^j e^(k-j) (1 + theta), |theta| <= gamma(3d + 3), so for |y| <= y_max
    the value error is at most gamma(3d + 3) sum_k |q_k| (s y_max + |e|)^k.
    """
    order = fit.order
    s = fit.inv_radius
    e = -fit.center * s
    poly = _horner_to_y(fit.coeffs, fit.center, s)
    reach = rounding.up(s * np.maximum(np.abs(a), np.abs(b)) * (1.0 + 4.0 * U) + np.abs(e))
    magnitude = np.einsum("nk,nk->n", np.abs(fit.coeffs), reach[:, None] ** _powers(order))
    magnitude = rounding.up(magnitude * (1.0 + rounding.gamma(2 * order + 4)))
    conversion = rounding.add_up(
        rounding.up(magnitude * rounding.gamma(3 * order + 3)), (order + 2) ** 2 * 4.0 * ETA
    )
    zeros = np.zeros_like(s)
    return BernsteinFit(
        fit.activation,
        order,
        poly,
        zeros,
        zeros + 1.0,
        rounding.add_down(fit.err_lo, -conversion),
        rounding.add_up(fit.err_hi, conversion),
    )


def evaluate_fit(fit: BernsteinFit, y: np.ndarray) -> np.ndarray:
    """q((y - center) * inv_radius) in float for y (N, P) (for tests and plots)."""
    t = (np.asarray(y, dtype=np.float64) - fit.center[:, None]) * fit.inv_radius[:, None]
    result = np.zeros_like(t)
    for k in range(fit.order, -1, -1):
        result = result * t + fit.coeffs[:, k : k + 1]
    return result


def bernstein_relu(a: np.ndarray, b: np.ndarray, order: int, **options: object) -> BernsteinFit:
    """`bernstein_fit("relu", a, b, order, ...)`."""
    return bernstein_fit("relu", a, b, order, **options)  # type: ignore[arg-type]


def bernstein_tanh(a: np.ndarray, b: np.ndarray, order: int, **options: object) -> BernsteinFit:
    """`bernstein_fit("tanh", a, b, order, ...)`."""
    return bernstein_fit("tanh", a, b, order, **options)  # type: ignore[arg-type]


def bernstein_sigmoid(a: np.ndarray, b: np.ndarray, order: int, **options: object) -> BernsteinFit:
    """`bernstein_fit("sigmoid", a, b, order, ...)`."""
    return bernstein_fit("sigmoid", a, b, order, **options)  # type: ignore[arg-type]
