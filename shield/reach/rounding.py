"""The one place where floating-point error enters Taylor-model remainders.

Model (IEEE 754 binary64, round to nearest, as numpy and BLAS compute):

* Every basic operation ``x op y`` (+, -, *, /) returns ``(x op y)(1 + d) + e`` with
  ``|d| <= U = 2**-53`` and ``|e| <= ETA / 2`` (``ETA = 2**-1074``, the smallest subnormal;
  ``e`` is non-zero only for products and quotients that underflow; sums are exact there).
* A sum or dot product of ``n`` terms, computed in ANY order (numpy's pairwise summation,
  BLAS blocking, FMA), is within ``gamma(n) * sum |x_i y_i| + n * ETA`` of the exact value,
  with ``gamma(n) = n U / (1 - n U)`` (Higham, Accuracy and Stability of Numerical
  Algorithms, 2nd ed., eq. 3.5). The magnitude sum is itself computed in floating point; the
  helpers below inflate it for that.
* A Taylor model's monomials and symbols range over [-1, 1], so an error ``e_m`` in
  coefficient ``m`` changes the model's value by at most ``|e_m|``: the total coefficient
  error of a model is added, symmetrically, to its interval remainder.
* Interval endpoints (remainders, bounds) are rounded outward one operation at a time with
  :func:`down` / :func:`up` (the next float towards -inf / +inf), which is sound for round to
  nearest because its error is below one ulp.
* numpy's libm functions (sin, cos, exp, log, tanh, ...) are not correctly rounded; we assume
  they are within ``LIBM_ULPS`` ulps of the true value (glibc documents at most 1-4 ulp for
  these) and widen every such value by :func:`libm_enclosure`.

Nothing outside this module rounds by hand: arithmetic, bounding and elementary functions call
these helpers.
"""

from __future__ import annotations

from functools import cache

import numpy as np

U = 2.0**-53
"""Unit roundoff of binary64, round to nearest."""

ETA = 2.0**-1074
"""Smallest positive subnormal: bound on the absolute error of an underflowing product."""

LIBM_ULPS = 4
"""Assumed accuracy of numpy's elementary functions, in ulps of the result."""

_POS_INF = np.inf
_NEG_INF = -np.inf
_LIBM_REL = LIBM_ULPS * 2.0**-52
# Absolute floor of the libm widening, for results that are (near) subnormal.
_LIBM_ABS = 2.0**-1022


@cache
def gamma(n: int) -> float:
    """Return an upper bound of ``gamma(n) = n U / (1 - n U)`` (itself rounded upward)."""
    if n <= 0:
        return 0.0
    nu = n * U
    if nu >= 0.5:
        raise ValueError(f"gamma({n}): too many terms for a meaningful rounding bound")
    return float(np.nextafter(nu / (1.0 - nu), _POS_INF))


def up(x: np.ndarray | float) -> np.ndarray:
    """Next float towards +inf: an upper bound of the exact result of ONE rounded operation."""
    return np.nextafter(x, _POS_INF)


def down(x: np.ndarray | float) -> np.ndarray:
    """Next float towards -inf: a lower bound of the exact result of ONE rounded operation."""
    return np.nextafter(x, _NEG_INF)


def add_up(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Upper bound of the exact ``a + b``."""
    return np.nextafter(np.add(a, b), _POS_INF)


def add_down(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Lower bound of the exact ``a + b``."""
    return np.nextafter(np.add(a, b), _NEG_INF)


def sub_up(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Tight upper bound of the exact ``a - b``: fl(a - b), moved up one float only when
    the rounding error (computed exactly by Knuth's TwoSum) is positive."""
    s = np.subtract(a, b)
    # TwoSum of a and -b: err = (a + (-b)) - s exactly (no overflow assumed).
    b_virtual = s - a
    a_virtual = s - b_virtual
    err = (a - a_virtual) + (-b - b_virtual)
    return np.where(err > 0.0, np.nextafter(s, _POS_INF), s)


def mul_up(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Upper bound of the exact ``a * b`` (also covers underflow: the next float is >= ETA)."""
    return np.nextafter(np.multiply(a, b), _POS_INF)


def mul_down(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Lower bound of the exact ``a * b``."""
    return np.nextafter(np.multiply(a, b), _NEG_INF)


def sum_up(*terms: np.ndarray | float) -> np.ndarray:
    """Upper bound of the exact sum of the terms (outward rounding after every addition)."""
    total = terms[0]
    for term in terms[1:]:
        total = np.nextafter(np.add(total, term), _POS_INF)
    return np.asarray(total, dtype=np.float64)


def accumulated_error(abs_total: np.ndarray | float, n_terms: int, n_summed: int) -> np.ndarray:
    """Bound the total rounding error of a set of computed coefficients.

    Each coefficient was computed as a sum / dot product of at most ``n_terms`` products
    (``n_terms = 1`` for a single product or sum of two numbers), and ``abs_total`` is the
    floating-point sum, over at most ``n_summed`` coefficients, of the sums of the magnitudes
    of their terms (e.g. ``|W| @ |x|`` summed over the coefficients of a model).

    Returns an upper bound of ``sum_m |fl(c_m) - c_m|`` (the error of the model's value).
    """
    # Exact magnitude total <= abs_total / (1 - gamma(n_terms + n_summed)); the bound is
    # gamma(n_terms) times that, plus one underflow per product.
    factor = gamma(n_terms + 1) * (1.0 + 2.0 * gamma(n_terms + n_summed + 2))
    underflow = float(n_terms + 1) * float(n_summed + 1) * ETA
    return np.nextafter(
        np.nextafter(np.multiply(abs_total, factor), _POS_INF) + underflow, _POS_INF
    )


def single_op_error(abs_results_total: np.ndarray | float, n_summed: int) -> np.ndarray:
    """Bound the error of coefficients each produced by ONE rounded operation.

    ``abs_results_total`` is the floating-point sum of the magnitudes of the computed results
    (at most ``n_summed`` of them). Each result is within ``U |fl(c)| + ETA/2`` of the exact one.
    """
    factor = U * (1.0 + 2.0 * gamma(n_summed + 2))
    underflow = float(n_summed + 1) * ETA
    return np.nextafter(
        np.nextafter(np.multiply(abs_results_total, factor), _POS_INF) + underflow, _POS_INF
    )


def libm_enclosure(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclose the true value of an elementary function from numpy's approximation.

    Widens by ``LIBM_ULPS`` ulps (relative) plus a tiny absolute floor; see the module
    docstring for the accuracy assumption.
    """
    widen = np.abs(values) * _LIBM_REL + _LIBM_ABS
    return down(values - widen), up(values + widen)


def interval_mul(
    a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded product of intervals [a_lo, a_hi] * [b_lo, b_hi] (elementwise)."""
    p1 = a_lo * b_lo
    p2 = a_lo * b_hi
    p3 = a_hi * b_lo
    p4 = a_hi * b_hi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return down(lo), up(hi)


def interval_scale(
    scale: np.ndarray | float, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded ``scale * [lo, hi]`` for a (per-element) float scale."""
    a = np.multiply(scale, lo)
    b = np.multiply(scale, hi)
    return down(np.minimum(a, b)), up(np.maximum(a, b))


def interval_power(lo: np.ndarray, hi: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded range of ``x**k`` over x in [lo, hi] (integer k >= 0)."""
    if k == 0:
        one = np.ones_like(np.asarray(lo, dtype=np.float64))
        return one, one.copy()
    # x**k is computed with at most k-1 roundings (repeated squaring uses fewer).
    a = np.power(lo, k)
    b = np.power(hi, k)
    rel = gamma(k + 1)
    a_lo, a_hi = down(a - np.abs(a) * rel - ETA), up(a + np.abs(a) * rel + ETA)
    b_lo, b_hi = down(b - np.abs(b) * rel - ETA), up(b + np.abs(b) * rel + ETA)
    p_lo = np.minimum(a_lo, b_lo)
    p_hi = np.maximum(a_hi, b_hi)
    if k % 2 == 0:
        straddles = (lo < 0) & (hi > 0)
        p_lo = np.where(straddles, 0.0, np.maximum(p_lo, 0.0))
    return p_lo, p_hi


@cache
def _inflation_factor(n_ops: int) -> float:
    """A float F >= (1 + gamma(n_ops + 2)) (1 + 4 U): inflate_nonneg's one multiplier."""
    one_plus_gamma = float(np.nextafter(1.0 + gamma(n_ops + 2), _POS_INF))
    return float(np.nextafter(one_plus_gamma * (1.0 + 4.0 * U), _POS_INF))


def inflate_nonneg(
    values: np.ndarray | float, n_ops: int, n_underflow: int | None = None
) -> np.ndarray:
    """Upper bound of the exact value of a non-negative quantity computed in floating point.

    ``values`` was computed from exact non-negative inputs (or upper bounds of them) by sums
    and products with at most ``n_ops`` roundings along any path; then its relative error is
    at most ``gamma(n_ops)``, plus one underflow (ETA) per product (``n_underflow``, default
    ``n_ops + 1``).

    One multiply and one add, rounded to nearest, with no explicit outward steps: with
    k = n_underflow, F >= (1 + g)(1 + 4U) (g = gamma(n_ops + 2)) and v >= 0,
    p = fl(v F) >= v F (1 - U) - ETA/2 (relative error, or half an ETA on underflow) and
    fl(p + (k + 1) ETA) >= (p + (k + 1) ETA)(1 - U) (sums of non-negatives are exact when
    subnormal), so the result is >= v (1 + g)(1 + 4U)(1 - U)^2 + (k ETA + ETA/2)(1 - U)
    >= v (1 + g) + k ETA, since (1 + 4U)(1 - U)^2 >= 1 and ETA/2 (1 - U) >= k ETA U.
    """
    floor = float(((n_ops + 1) if n_underflow is None else n_underflow) + 1) * ETA
    return np.multiply(values, _inflation_factor(n_ops)) + floor


def abs_sum_up(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Upper bound of ``sum |x|`` along ``axis``."""
    x = np.asarray(x)
    return inflate_nonneg(np.abs(x).sum(axis=axis), x.shape[axis] if x.ndim else 1)
