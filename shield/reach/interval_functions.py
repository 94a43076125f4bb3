"""Outward-rounded interval enclosures of elementary functions and of polynomials.

Each function takes elementwise interval endpoints ``lo <= hi`` (float arrays) and returns
``(lo, hi)`` enclosing the function's range over the interval. A thin interval [c, c] gives an
enclosure of the value at c. libm accuracy is taken from :mod:`shield.reach.rounding`.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction

import numpy as np

from shield.reach import rounding

_TWO_PI = 2.0 * np.pi
# Phase tests use a widened interval: float pi is not exact, and the reduction x / (2 pi)
# loses relative accuracy; widening can only add an extreme value (sound).
_PHASE_SLACK = 1e-9


def _contains_phase(lo: np.ndarray, hi: np.ndarray, phase: float) -> np.ndarray:
    """True where [lo, hi] (widened) may contain a point phase + 2 pi k."""
    slack = _PHASE_SLACK * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    k = np.ceil((lo - slack - phase) / _TWO_PI)
    found = np.zeros(np.shape(lo), dtype=bool)
    # k can be off by one where the reduction rounds across an integer: test k - 1 too.
    for j in (k - 1.0, k):
        point = j * _TWO_PI + phase
        found |= (point >= lo - 2.0 * slack) & (point <= hi + slack)
    return found


def _periodic_range(
    lo: np.ndarray, hi: np.ndarray, fn, max_phase: float, min_phase: float
) -> tuple[np.ndarray, np.ndarray]:
    a_lo, a_hi = rounding.libm_enclosure(fn(lo))
    b_lo, b_hi = rounding.libm_enclosure(fn(hi))
    out_lo = np.minimum(a_lo, b_lo)
    out_hi = np.maximum(a_hi, b_hi)
    wide = (hi - lo) >= _TWO_PI
    out_hi = np.where(wide | _contains_phase(lo, hi, max_phase), 1.0, out_hi)
    out_lo = np.where(wide | _contains_phase(lo, hi, min_phase), -1.0, out_lo)
    return np.maximum(out_lo, -1.0), np.minimum(out_hi, 1.0)


# Phases of the extremes: sin max, sin min, cos max, cos min.
_PHASES = np.array([0.5 * np.pi, -0.5 * np.pi, 0.0, np.pi])


def sin_cos_enclosures(
    c: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """sin(c), cos(c), sin over [lo, hi], cos over [lo, hi] (intervals), in one vectorised pass.

    Same enclosures as sin_point, cos_point, sin_range and cos_range.
    """
    points = np.stack([c, lo, hi])
    s_lo, s_hi = rounding.libm_enclosure(np.sin(points))
    c_lo, c_hi = rounding.libm_enclosure(np.cos(points))
    ndim = np.ndim(lo)
    phases = _PHASES.reshape((4,) + (1,) * ndim)
    slack = _PHASE_SLACK * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    k = np.ceil((lo - slack - phases) / _TWO_PI)
    # k can be off by one where the reduction rounds across an integer: test k - 1 too.
    p_hi = k * _TWO_PI + phases
    p_lo = p_hi - _TWO_PI
    low, high = lo - 2.0 * slack, hi + slack
    found = ((p_hi >= low) & (p_hi <= high)) | ((p_lo >= low) & (p_lo <= high))
    found |= (hi - lo) >= _TWO_PI
    sin_range_hi = np.where(found[0], 1.0, np.minimum(np.maximum(s_hi[1], s_hi[2]), 1.0))
    sin_range_lo = np.where(found[1], -1.0, np.maximum(np.minimum(s_lo[1], s_lo[2]), -1.0))
    cos_range_hi = np.where(found[2], 1.0, np.minimum(np.maximum(c_hi[1], c_hi[2]), 1.0))
    cos_range_lo = np.where(found[3], -1.0, np.maximum(np.minimum(c_lo[1], c_lo[2]), -1.0))
    sin_c = (np.maximum(s_lo[0], -1.0), np.minimum(s_hi[0], 1.0))
    cos_c = (np.maximum(c_lo[0], -1.0), np.minimum(c_hi[0], 1.0))
    return sin_c, cos_c, (sin_range_lo, sin_range_hi), (cos_range_lo, cos_range_hi)


def sin_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of sin over [lo, hi]."""
    return _periodic_range(lo, hi, np.sin, 0.5 * np.pi, -0.5 * np.pi)


def sin_point(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of sin(x) at points x."""
    lo, hi = rounding.libm_enclosure(np.sin(x))
    return np.maximum(lo, -1.0), np.minimum(hi, 1.0)


def cos_point(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of cos(x) at points x."""
    lo, hi = rounding.libm_enclosure(np.cos(x))
    return np.maximum(lo, -1.0), np.minimum(hi, 1.0)


def cos_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of cos over [lo, hi]."""
    return _periodic_range(lo, hi, np.cos, 0.0, np.pi)


def _increasing(fn, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return rounding.libm_enclosure(fn(lo))[0], rounding.libm_enclosure(fn(hi))[1]


def exp_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of exp over [lo, hi] (may overflow to inf: callers check finiteness)."""
    out_lo, out_hi = _increasing(np.exp, lo, hi)
    return np.maximum(out_lo, 0.0), out_hi


def log_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of log over [lo, hi], lo > 0."""
    return _increasing(np.log, lo, hi)


def sqrt_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of sqrt over [lo, hi], lo >= 0."""
    out_lo, out_hi = _increasing(np.sqrt, lo, hi)
    return np.maximum(out_lo, 0.0), out_hi


def tanh_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of tanh over [lo, hi]."""
    out_lo, out_hi = _increasing(np.tanh, lo, hi)
    return np.maximum(out_lo, -1.0), np.minimum(out_hi, 1.0)


def sigmoid_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of 1 / (1 + exp(-x)) over [lo, hi], by interval arithmetic on exp."""
    e_lo, e_hi = exp_range(-hi, -lo)
    # sigmoid = 1 / (1 + e): decreasing in e.
    with np.errstate(over="ignore", divide="ignore"):
        out_lo = rounding.down(1.0 / rounding.add_up(1.0, e_hi))
        out_hi = rounding.up(1.0 / rounding.add_down(1.0, e_lo))
    return np.maximum(out_lo, 0.0), np.minimum(out_hi, 1.0)


def reciprocal_positive_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of 1/x over [lo, hi], lo > 0."""
    return rounding.down(1.0 / hi), rounding.up(1.0 / lo)


def divide_positive(
    a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """[a] / [b] for 0 < b_lo (a of any sign), outward rounded."""
    q = [a_lo / b_lo, a_lo / b_hi, a_hi / b_lo, a_hi / b_hi]
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    return rounding.down(lo), rounding.up(hi)


def constant_interval(value: Fraction | int | float) -> tuple[float, float]:
    """Float interval enclosing an exact rational constant."""
    exact = Fraction(value)
    f = float(exact)
    if Fraction(f) == exact:
        return f, f
    return float(rounding.down(f)), float(rounding.up(f))


def poly_interval(
    coeffs: Sequence[Fraction | int], lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Range enclosure of sum_j coeffs[j] x^j over x in [lo, hi] (naive interval form).

    ``coeffs`` are exact rationals (e.g. derivative polynomials of tanh).
    """
    out_lo = np.zeros(np.shape(lo))
    out_hi = np.zeros(np.shape(lo))
    for j, c in enumerate(coeffs):
        if c == 0:
            continue
        c_lo, c_hi = constant_interval(c)
        p_lo, p_hi = rounding.interval_power(lo, hi, j)
        t_lo, t_hi = rounding.interval_mul(c_lo, c_hi, p_lo, p_hi)
        out_lo = rounding.add_down(out_lo, t_lo)
        out_hi = rounding.add_up(out_hi, t_hi)
    return out_lo, out_hi
