"""The Taylor-expansion engine shared by the elementary functions (shield.reach.elementary).

For a model x with range [lo, hi] and constant term c (in [lo, hi]), h = x - c, k = order::

    f(x) = sum_{j<=k} f^(j)(c)/j! h^j  +  f^(k+1)(xi)/(k+1)! h^(k+1),   xi in [lo, hi]

The caller supplies interval enclosures of f^(j)(c) and of f^(k+1) over [lo, hi]; this module
turns them into a sound model: coefficient midpoints times the powers of h (one fused linear
combination; the powers are cached per model so sin and cos of one angle share them), the
coefficient radii times |h|^j and the Lagrange term into the remainder.
"""

from __future__ import annotations

import weakref
from functools import cache
from math import factorial

import numpy as np

from shield.reach import rounding
from shield.reach.arithmetic import align_all, where
from shield.reach.bounds import bound, is_finite, poly_range
from shield.reach.products import multiply
from shield.reach.taylor_model import TaylorModel

Interval = tuple[np.ndarray, np.ndarray]


class TaylorDomainError(ValueError):
    """An elementary function was applied outside its domain."""


class Prepared:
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


def expand(prep: Prepared, derivs_at_c: list[Interval], deriv_range: Interval) -> TaylorModel:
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
    d_lo = _stack_to([d[0] for d in derivs_at_c], tm.shape)
    d_hi = _stack_to([d[1] for d in derivs_at_c], tm.shape)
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


def _stack_to(arrays: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    """Stack arrays of (mostly) the given shape along a new first axis."""
    if all(np.shape(a) == shape for a in arrays):
        return np.stack(arrays)
    return np.stack([np.broadcast_to(a, shape) for a in arrays])


@cache
def _factorials(order: int) -> np.ndarray:
    out = np.array([float(factorial(j)) for j in range(order + 1)])
    out.setflags(write=False)
    return out


def finish(prep: Prepared, result: TaylorModel, f_range: Interval) -> TaylorModel:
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


def neg_interval(interval: Interval) -> Interval:
    return -interval[1], -interval[0]
