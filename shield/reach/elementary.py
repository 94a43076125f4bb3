"""Elementary functions of Taylor models, with rigorous remainders.

For a model x with range [lo, hi] (from :func:`bound`) and constant term c (which lies in
[lo, hi]), with h = x - c and k = the basis order::

    f(x) = sum_{j<=k} f^(j)(c)/j! h^j  +  f^(k+1)(xi)/(k+1)! h^(k+1),   xi in [lo, hi]

The Taylor coefficients are enclosed in intervals (libm accuracy and rounding from
:mod:`shield.reach.rounding`); their midpoints are composed with h by Horner's scheme in
Taylor-model arithmetic; their radii times |h|^j and the Lagrange term (an interval
enclosure of f^(k+1) over [lo, hi] times the range of h^(k+1)) go into the remainder.
Where the plain interval range of f over [lo, hi] is narrower than that model's remainder,
the model is replaced by the constant interval (so sin of a wide model is never wider than [-1, 1]).

Models whose range is not finite yield models with remainder (-inf, +inf) (so their bound is
unusable, see :mod:`shield.reach.bounds`). A domain violation (log / sqrt of a range reaching
<= 0, reciprocal of a range containing 0) raises :class:`TaylorDomainError`.

signed_square and clip are in :mod:`shield.reach.piecewise` and re-exported here.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from fractions import Fraction
from functools import cache
from math import factorial

import numpy as np

from shield.reach import interval_functions as ivf
from shield.reach import rounding
from shield.reach.arithmetic import align_all, scale, where
from shield.reach.bounds import bound, is_finite, poly_range
from shield.reach.piecewise import clip, signed_square
from shield.reach.products import multiply, square, tm_mul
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

Interval = tuple[np.ndarray, np.ndarray]


class TaylorDomainError(ValueError):
    """An elementary function was applied outside its domain."""


# --------------------------------------------------------------------------- engine


class _Prepared:
    """A model with non-finite models replaced by zeros, and its range and centre."""

    def __init__(self, tm: TaylorModel) -> None:
        lo, hi = bound(tm)
        self.bad = ~is_finite(lo, hi)
        if self.bad.any():
            zero = TaylorModel.constant(np.zeros(tm.shape), tm.basis, tm.n_symbols)
            tm = where(self.bad, zero, tm)
            lo = np.where(self.bad, 0.0, lo)
            hi = np.where(self.bad, 0.0, hi)
        self.tm = tm
        self.lo = lo
        self.hi = hi
        self.c = tm.coeffs[..., 0].copy()

    def check_domain(self, name: str, ok: np.ndarray, what: str) -> None:
        bad = ~ok & ~self.bad
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0]) if bad.ndim else ()
            lo = np.asarray(self.lo)[idx] if idx else self.lo
            hi = np.asarray(self.hi)[idx] if idx else self.hi
            raise TaylorDomainError(
                f"{name}: the model's range [{float(lo)!r}, {float(hi)!r}] at batch index "
                f"{idx} {what}"
            )


# Powers h, h^2, ..., h^k of centred models, per input model (sin and cos of one angle, as the
# plant computes them, share them). Keyed by id and checked by a weak reference; models are
# immutable by convention, so the powers stay valid while the model lives.
_POWER_CACHE: dict[tuple[int, ...], tuple[weakref.ref, _Powers]] = {}
_POWER_CACHE_SIZE = 64


class _Powers:
    """h^1..h^k of one model, aligned and stacked for a fused linear combination.

    data (k, *batch, width), rem_lo / rem_hi (k, *batch), magnitude (k, *batch) = sum of
    |data| per model, and the layout (n_coeffs, degree) of the highest power.
    """

    def __init__(self, powers: list[TaylorModel]) -> None:
        aligned = align_all(powers)
        self.order = len(powers)
        self.data = np.stack([m.data for m in aligned])
        self.rem_lo = np.stack([m.rem_lo for m in aligned])
        self.rem_hi = np.stack([m.rem_hi for m in aligned])
        self.magnitude = np.abs(self.data).sum(axis=-1)
        self.n_coeffs = aligned[0].n_coeffs
        self.degree = aligned[0].degree
        self.basis = aligned[0].basis


def _centred_powers(tm: TaylorModel, order: int) -> _Powers:
    """h, h^2, ..., h^order for h = tm - c (c = tm's constant term)."""
    # The key includes the identities of the arrays, so re-assigning them misses the cache.
    key = (id(tm), id(tm.data), id(tm.rem_lo), id(tm.rem_hi), order)
    entry = _POWER_CACHE.get(key)
    if entry is not None and entry[0]() is tm:
        return entry[1]
    # h = x - c: the same model with the constant term removed (exact).
    data = tm.data.copy()
    data[..., 0] = 0.0
    h = TaylorModel._unsafe(data, tm.n_coeffs, tm.rem_lo, tm.rem_hi, tm.basis, tm.degree)
    h_range = poly_range(h.coeffs, h.basis) if h.degree >= 2 else None
    powers = [h]
    for _ in range(order - 1):
        powers.append(multiply(powers[-1], h, h_range))
    stacked = _Powers(powers)
    if len(_POWER_CACHE) >= _POWER_CACHE_SIZE:
        _POWER_CACHE.clear()
    _POWER_CACHE[key] = (weakref.ref(tm), stacked)
    return stacked


def _linear_combination(constant: np.ndarray, weights: np.ndarray, powers: _Powers) -> TaylorModel:
    """constant + sum_j weights[j] * h^(j+1) (weights (k, *batch)), one fused, sound step."""
    # c = sum_j w_j d_j (+ constant for c0): a dot product of k + 1 terms per coefficient.
    data = np.einsum("k...,k...w->...w", weights, powers.data)
    data[..., 0] += constant
    abs_w = np.abs(weights)
    magnitude = np.einsum("k...,k...->...", abs_w, powers.magnitude) + np.abs(constant)
    # Remainders: sum_j w_j [lo_j, hi_j].
    p1 = weights * powers.rem_lo
    p2 = weights * powers.rem_hi
    r_lo = np.minimum(p1, p2).sum(axis=0)
    r_hi = np.maximum(p1, p2).sum(axis=0)
    rem_magnitude = np.maximum(np.abs(p1), np.abs(p2)).sum(axis=0)
    err = rounding.accumulated_error(
        magnitude + rem_magnitude, powers.order + 1, powers.data.shape[-1] + 1
    )
    lo = np.minimum(rounding.add_down(r_lo, -err), 0.0)
    hi = np.maximum(rounding.add_up(r_hi, err), 0.0)
    return TaylorModel._unsafe(data, powers.n_coeffs, lo, hi, powers.basis, powers.degree)


def _expand(prep: _Prepared, derivs_at_c: list[Interval], deriv_range: Interval) -> TaylorModel:
    """Taylor expansion at c with Lagrange remainder (see module docstring).

    derivs_at_c: enclosures of f^(j)(c) for j = 0..order; deriv_range: enclosure of
    f^(order+1) over [lo, hi].
    """
    tm = prep.tm
    order = tm.basis.order
    h_lo = rounding.add_down(prep.lo, -prep.c)
    h_hi = rounding.add_up(prep.hi, -prep.c)
    h_max = np.maximum(-h_lo, h_hi)

    # a_j = f^(j)(c) / j!, enclosed; all j at once: arrays (order + 1, *batch).
    d_lo = np.stack([np.broadcast_to(d[0], tm.shape) for d in derivs_at_c])
    d_hi = np.stack([np.broadcast_to(d[1], tm.shape) for d in derivs_at_c])
    facts = _factorials(order).reshape((order + 1,) + (1,) * tm.ndim)
    a_lo = rounding.down(d_lo / facts)
    a_hi = rounding.up(d_hi / facts)
    mids = 0.5 * (a_lo + a_hi)
    rads = np.maximum(rounding.up(a_hi - mids), rounding.up(mids - a_lo))
    # Coefficient uncertainty: sum_j rad_j |h|^j, with |h|^j <= h_max^j (j roundings).
    h_pows = np.power(h_max, np.arange(order + 1).reshape(facts.shape))
    coeff_err = rounding.inflate_nonneg((rads * h_pows).sum(axis=0), 2 * order + 4)
    # sum_j a_j h^j with the powers of h (shared with other functions of the same model)
    result = _linear_combination(mids[0], mids[1:], _centred_powers(tm, order))

    # Lagrange term f^(k+1)(xi) / (k+1)! h^(k+1).
    fact = float(factorial(order + 1))
    l_lo = rounding.down(deriv_range[0] / fact)
    l_hi = rounding.up(deriv_range[1] / fact)
    p_lo, p_hi = rounding.interval_power(h_lo, h_hi, order + 1)
    r_lo, r_hi = rounding.interval_mul(l_lo, l_hi, p_lo, p_hi)
    lo = -rounding.sum_up(-result.rem_lo, -r_lo, coeff_err)
    hi = rounding.sum_up(result.rem_hi, r_hi, coeff_err)
    return TaylorModel._unsafe(
        result.data,
        result.n_coeffs,
        np.minimum(lo, 0.0),
        np.maximum(hi, 0.0),
        tm.basis,
        result.degree,
    )


@cache
def _factorials(order: int) -> np.ndarray:
    out = np.array([float(factorial(j)) for j in range(order + 1)])
    out.setflags(write=False)
    return out


def _finish(prep: _Prepared, result: TaylorModel, f_range: Interval) -> TaylorModel:
    """Prefer the constant interval where it is narrower; poison non-finite models."""
    f_lo, f_hi = f_range
    # The model keeps the dependency on the domain variables, so it is better unless its
    # remainder alone is already wider than the whole interval range of f.
    use_interval = (f_hi - f_lo) < (result.rem_hi - result.rem_lo)
    poison = prep.bad | ~is_finite(f_lo, f_hi) & use_interval
    if use_interval.any() or poison.any():
        with np.errstate(invalid="ignore", over="ignore"):
            mid = np.where(np.isfinite(f_lo + f_hi), 0.5 * (f_lo + f_hi), 0.0)
            mid = np.where(np.isfinite(mid), mid, 0.0)
        const = TaylorModel.constant(mid, result.basis, result.n_symbols)
        const.rem_lo = np.minimum(rounding.add_down(f_lo, -mid), 0.0)
        const.rem_hi = np.maximum(rounding.add_up(f_hi, -mid), 0.0)
        result = where(use_interval, const, result)
        if poison.any():
            result.rem_lo = np.where(poison, -np.inf, result.rem_lo)
            result.rem_hi = np.where(poison, np.inf, result.rem_hi)
    return result


def _neg(interval: Interval) -> Interval:
    return -interval[1], -interval[0]


# --------------------------------------------------------------------------- periodic


def _sin_cos(tm: TaylorModel, phase: int) -> TaylorModel:
    """sin (phase 0) or cos (phase 1): f^(j) = sin(x + (j + phase) pi / 2)."""
    prep = _Prepared(tm)
    order = tm.basis.order
    s_c = ivf.sin_point(prep.c)
    c_c = ivf.cos_point(prep.c)
    cycle_at_c = [s_c, c_c, _neg(s_c), _neg(c_c)]
    s_r = ivf.sin_range(prep.lo, prep.hi)
    c_r = ivf.cos_range(prep.lo, prep.hi)
    cycle_range = [s_r, c_r, _neg(s_r), _neg(c_r)]
    derivs = [cycle_at_c[(j + phase) % 4] for j in range(order + 1)]
    result = _expand(prep, derivs, cycle_range[(order + 1 + phase) % 4])
    return _finish(prep, result, cycle_range[phase])


def sin(tm: TaylorModel) -> TaylorModel:
    """sin(x) [rad]."""
    return _sin_cos(tm, 0)


def cos(tm: TaylorModel) -> TaylorModel:
    """cos(x) [rad]."""
    return _sin_cos(tm, 1)


# --------------------------------------------------------------------------- exp / log


def exp(tm: TaylorModel) -> TaylorModel:
    """exp(x); overflowing models get an unusable (infinite) remainder."""
    prep = _Prepared(tm)
    order = tm.basis.order
    with np.errstate(over="ignore", invalid="ignore"):
        e_c = ivf.exp_range(prep.c, prep.c)
        e_r = ivf.exp_range(prep.lo, prep.hi)
        overflow = ~is_finite(*e_r)
        if overflow.any():
            prep.bad = prep.bad | overflow
            e_c = (np.where(overflow, 0.0, e_c[0]), np.where(overflow, 0.0, e_c[1]))
            e_r = (np.where(overflow, 0.0, e_r[0]), np.where(overflow, 0.0, e_r[1]))
    result = _expand(prep, [e_c] * (order + 1), e_r)
    return _finish(prep, result, e_r)


def _inverse_power_derivs(prep: _Prepared, order: int, shift: int) -> tuple[list, Interval]:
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
    prep = _Prepared(tm)
    prep.check_domain("log", prep.lo > 0.0, "reaches <= 0")
    order = tm.basis.order
    derivs, d_range = _inverse_power_derivs(prep, order, 0)
    derivs[0] = ivf.log_range(prep.c, prep.c)
    result = _expand(prep, derivs, d_range)
    return _finish(prep, result, ivf.log_range(prep.lo, prep.hi))


def _reciprocal_positive(prep: _Prepared) -> TaylorModel:
    derivs, d_range = _inverse_power_derivs(prep, prep.tm.basis.order, 1)
    result = _expand(prep, derivs, d_range)
    return _finish(prep, result, ivf.reciprocal_positive_range(prep.lo, prep.hi))


def reciprocal(tm: TaylorModel) -> TaylorModel:
    """1 / x; the range must not contain 0 (negative ranges via 1/x = -1/(-x))."""
    prep = _Prepared(tm)
    positive = prep.lo > 0.0
    negative = prep.hi < 0.0
    prep.check_domain("reciprocal", positive | negative, "contains 0")
    sign = np.where(negative, -1.0, 1.0)
    flipped = _Prepared(scale(prep.tm, sign))
    flipped.bad = flipped.bad | prep.bad
    return scale(_reciprocal_positive(flipped), sign)


def sqrt(tm: TaylorModel) -> TaylorModel:
    """Square root; the range must be > 0 (the derivatives are unbounded at 0)."""
    prep = _Prepared(tm)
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
    result = _expand(prep, derivs[: order + 1], derivs[order + 1])
    return _finish(prep, result, ivf.sqrt_range(prep.lo, prep.hi))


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
    prep = _Prepared(tm)
    order = tm.basis.order
    polys = _derivative_polys(kind, order + 2)
    v_c = value_range(prep.c, prep.c)
    v_r = value_range(prep.lo, prep.hi)
    derivs = [ivf.poly_interval(polys[j], *v_c) for j in range(order + 1)]
    d_range = ivf.poly_interval(polys[order + 1], *v_r)
    result = _expand(prep, derivs, d_range)
    return _finish(prep, result, v_r)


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
