"""Elementary functions of Taylor models, with rigorous remainders.

For a model x with range [lo, hi] (from :func:`bound`) and constant term c (which lies in
[lo, hi]), with h = x - c and k = the basis order::

    f(x) = sum_{j<=k} f^(j)(c)/j! h^j  +  f^(k+1)(xi)/(k+1)! h^(k+1),   xi in [lo, hi]

Here each function encloses its derivatives in intervals (libm accuracy and rounding from
:mod:`shield.reach.rounding`); :mod:`shield.reach.taylor_expansion` turns them into the model:
the coefficient midpoints times the powers of h, their radii times |h|^j and the Lagrange
term (the enclosure of f^(k+1) over [lo, hi] times the range of h^(k+1)) in the remainder.
Where the plain interval range of f over [lo, hi] is narrower than that model's remainder,
the model is replaced by the constant interval (so sin of a wide model is never wider than [-1, 1]).

Models whose range is not finite yield models with remainder (-inf, +inf) (so their bound is
unusable, see :mod:`shield.reach.bounds`). A domain violation (log / sqrt of a range reaching
<= 0, reciprocal of a range containing 0) raises :class:`TaylorDomainError`.

signed_square and clip are in :mod:`shield.reach.piecewise` and re-exported here.
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from functools import cache
from math import factorial

import numpy as np

from shield.reach import interval_functions as ivf
from shield.reach import rounding
from shield.reach.arithmetic import scale
from shield.reach.bounds import is_finite
from shield.reach.piecewise import clip, signed_square
from shield.reach.products import square, tm_mul
from shield.reach.taylor_expansion import (
    Interval,
    Prepared,
    TaylorDomainError,
    expand,
    finish,
    neg_interval,
)
from shield.reach.taylor_model import TaylorModel

__all__ = [
    "TaylorDomainError",
    "clip",
    "cos",
    "exp",
    "log",
    "power",
    "reciprocal",
    "signed_square",
    "sigmoid",
    "sin",
    "sqrt",
    "tanh",
]

# --------------------------------------------------------------------------- periodic


def _sin_cos(tm: TaylorModel, phase: int) -> TaylorModel:
    """sin (phase 0) or cos (phase 1): f^(j) = sin(x + (j + phase) pi / 2)."""
    prep = Prepared(tm)
    order = tm.basis.order
    s_c, c_c, s_r, c_r = ivf.sin_cos_enclosures(prep.c, prep.lo, prep.hi)
    cycle_at_c = [s_c, c_c, neg_interval(s_c), neg_interval(c_c)]
    cycle_range = [s_r, c_r, neg_interval(s_r), neg_interval(c_r)]
    derivs = [cycle_at_c[(j + phase) % 4] for j in range(order + 1)]
    result = expand(prep, derivs, cycle_range[(order + 1 + phase) % 4])
    return finish(prep, result, cycle_range[phase])


def sin(tm: TaylorModel) -> TaylorModel:
    """sin(x) [rad]."""
    return _sin_cos(tm, 0)


def cos(tm: TaylorModel) -> TaylorModel:
    """cos(x) [rad]."""
    return _sin_cos(tm, 1)


# --------------------------------------------------------------------------- exp / log


def exp(tm: TaylorModel) -> TaylorModel:
    """exp(x); overflowing models get an unusable (infinite) remainder."""
    prep = Prepared(tm)
    order = tm.basis.order
    with np.errstate(over="ignore", invalid="ignore"):
        e_c = ivf.exp_range(prep.c, prep.c)
        e_r = ivf.exp_range(prep.lo, prep.hi)
        overflow = ~is_finite(*e_r)
        if overflow.any():
            prep.bad = prep.bad | overflow
            e_c = (np.where(overflow, 0.0, e_c[0]), np.where(overflow, 0.0, e_c[1]))
            e_r = (np.where(overflow, 0.0, e_r[0]), np.where(overflow, 0.0, e_r[1]))
    result = expand(prep, [e_c] * (order + 1), e_r)
    return finish(prep, result, e_r)


def _inverse_power_derivs(prep: Prepared, order: int, shift: int) -> tuple[list, Interval]:
    """Enclosures of (-1)^j m_j / x^(j + shift) at c (j = 0..order) and over [lo, hi]
    for j = order + 1, where m_j are the integer factors of the derivatives.

    shift = 0: log (j >= 1, m_j = (j-1)!); shift = 1: reciprocal (m_j = j!).
    """
    derivs: list[Interval] = []
    for j in range(order + 2):
        if shift == 0 and j == 0:
            derivs.append((prep.c, prep.c))  # placeholder: the caller encloses log(c)
            continue
        power = j + shift
        mult = float(factorial(j - 1)) if shift == 0 else float(factorial(j))
        at = (prep.c, prep.c) if j <= order else (prep.lo, prep.hi)
        p_lo, p_hi = rounding.interval_power(at[0], at[1], power)
        # m / x^p over positive x
        q_lo, q_hi = ivf.divide_positive(mult, mult, p_lo, p_hi)
        sign = (-1) ** (j + 1) if shift == 0 else (-1) ** j
        derivs.append((q_lo, q_hi) if sign > 0 else (-q_hi, -q_lo))
    return derivs[: order + 1], derivs[order + 1]


def log(tm: TaylorModel) -> TaylorModel:
    """Natural logarithm; the range must be > 0."""
    prep = Prepared(tm)
    prep.check_domain("log", prep.lo > 0.0, "reaches <= 0")
    order = tm.basis.order
    derivs, d_range = _inverse_power_derivs(prep, order, 0)
    derivs[0] = ivf.log_range(prep.c, prep.c)
    result = expand(prep, derivs, d_range)
    return finish(prep, result, ivf.log_range(prep.lo, prep.hi))


def _reciprocal_positive(prep: Prepared) -> TaylorModel:
    derivs, d_range = _inverse_power_derivs(prep, prep.tm.basis.order, 1)
    result = expand(prep, derivs, d_range)
    return finish(prep, result, ivf.reciprocal_positive_range(prep.lo, prep.hi))


def reciprocal(tm: TaylorModel) -> TaylorModel:
    """1 / x; the range must not contain 0 (negative ranges via 1/x = -1/(-x))."""
    prep = Prepared(tm)
    positive = prep.lo > 0.0
    negative = prep.hi < 0.0
    prep.check_domain("reciprocal", positive | negative, "contains 0")
    sign = np.where(negative, -1.0, 1.0)
    flipped = Prepared(scale(prep.tm, sign))
    flipped.bad = flipped.bad | prep.bad
    return scale(_reciprocal_positive(flipped), sign)


def sqrt(tm: TaylorModel) -> TaylorModel:
    """Square root; the range must be > 0 (the derivatives are unbounded at 0)."""
    prep = Prepared(tm)
    prep.check_domain("sqrt", prep.lo > 0.0, "reaches <= 0")
    order = tm.basis.order
    derivs = []
    for j in range(order + 2):
        # f^(j)(x) = j! binom(1/2, j) sqrt(x) / x^j
        factor = Fraction(factorial(j)) * _binom_half(j)
        f_lo, f_hi = ivf.constant_interval(factor)
        at = (prep.c, prep.c) if j <= order else (prep.lo, prep.hi)
        s_lo, s_hi = ivf.sqrt_range(*at)
        p_lo, p_hi = rounding.interval_power(at[0], at[1], j)
        q_lo, q_hi = ivf.divide_positive(s_lo, s_hi, p_lo, p_hi)
        derivs.append(rounding.interval_mul(f_lo, f_hi, q_lo, q_hi))
    result = expand(prep, derivs[: order + 1], derivs[order + 1])
    return finish(prep, result, ivf.sqrt_range(prep.lo, prep.hi))


@cache
def _binom_half(j: int) -> Fraction:
    """Generalised binomial coefficient C(1/2, j)."""
    out = Fraction(1)
    for i in range(j):
        out *= (Fraction(1, 2) - i) / (i + 1)
    return out


# --------------------------------------------------------------------------- tanh / sigmoid


@cache
def _derivative_polys(kind: str, count: int) -> tuple[tuple[Fraction, ...], ...]:
    """P_0..P_{count-1} with f^(j)(x) = P_j(f(x)), from f' = D(f).

    tanh: D(T) = 1 - T^2; sigmoid: D(s) = s - s^2.
    """
    d = {"tanh": (1, 0, -1), "sigmoid": (0, 1, -1)}[kind]
    polys = [(Fraction(0), Fraction(1))]
    for _ in range(count - 1):
        p = polys[-1]
        dp = [Fraction(i) * p[i] for i in range(1, len(p))]
        out = [Fraction(0)] * (len(dp) + len(d) - 1)
        for i, a in enumerate(dp):
            for k, b in enumerate(d):
                out[i + k] += a * b
        polys.append(tuple(out))
    return tuple(polys)


def _logistic_like(
    tm: TaylorModel, kind: str, value_range: Callable[[np.ndarray, np.ndarray], Interval]
) -> TaylorModel:
    prep = Prepared(tm)
    order = tm.basis.order
    polys = _derivative_polys(kind, order + 2)
    v_c = value_range(prep.c, prep.c)
    v_r = value_range(prep.lo, prep.hi)
    derivs = [ivf.poly_interval(polys[j], *v_c) for j in range(order + 1)]
    d_range = ivf.poly_interval(polys[order + 1], *v_r)
    result = expand(prep, derivs, d_range)
    return finish(prep, result, v_r)


def tanh(tm: TaylorModel) -> TaylorModel:
    """Hyperbolic tangent."""
    return _logistic_like(tm, "tanh", ivf.tanh_range)


def sigmoid(tm: TaylorModel) -> TaylorModel:
    """Logistic sigmoid 1 / (1 + exp(-x))."""
    return _logistic_like(tm, "sigmoid", ivf.sigmoid_range)


# --------------------------------------------------------------------------- powers


def power(tm: TaylorModel, k: int) -> TaylorModel:
    """x**k for an integer k >= 0 (binary powering with truncated products)."""
    if int(k) != k or k < 0:
        raise ValueError(f"power: exponent must be an integer >= 0, got {k!r}")
    k = int(k)
    if k == 0:
        return TaylorModel.constant(np.ones(tm.shape), tm.basis, tm.n_symbols)
    result: TaylorModel | None = None
    base = tm
    while True:
        if k & 1:
            result = base if result is None else tm_mul(result, base)
        k >>= 1
        if not k:
            return result
        base = square(base)
