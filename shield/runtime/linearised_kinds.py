"""The linearised node kinds of a traced level, numpy path (compiled_levels.Level.evaluate).

Each returns the per-node scalars (value, slope, value error, slope error, rest) of
f(m) + f'(m) (x - m) + R over an argument of centre m and radius rho ((k, B) arrays), with
exactly the bounds of shield.reach.affine_form's sin_cos / signed_square / absolute;
compiled_levels assembles every kind's remainder in one expression (see its docstring).
level_kernels.level_kernel computes the same expressions in its compiled loop.
Split from compiled_levels.py (module size).
"""

from __future__ import annotations

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import _clip, _libm_error

__all__ = ["LINEARISED"]


def _trig(level, m: np.ndarray, rho: np.ndarray):
    """sin or cos (level.is_cos) linearised: |f''| <= 1, so |R| <= rho^2 / 2 (and <= 2;
    min keeps the relative rounding bound of the enclosing expression)."""
    both = np.empty((2,) + m.shape)
    s, c = np.sin(m, out=both[0]), np.cos(m, out=both[1])
    errors = _libm_error(both)
    is_cos = level.is_cos
    value = np.where(is_cos, c, s)
    slope = np.where(is_cos, -s, c)
    value_err = np.where(is_cos, errors[1], errors[0])
    slope_err = np.where(is_cos, errors[0], errors[1])
    rest = np.minimum(0.5 * (rho * rho), 2.0)
    return value, slope, value_err, slope_err, rest


def _signed_square(level, m: np.ndarray, rho: np.ndarray):
    """x|x| (affine_form.signed_square): slope 2|m|, R in [0, rho^2] or |R| <= rho^2."""
    rho2 = rounding.mul_up(rho, rho)
    same_sign = np.abs(m) >= rho
    half = rounding.mul_up(0.5, rho2)  # enters the centre: an upper bound of rho^2 / 2
    value = m * np.abs(m) + np.where(same_sign, np.sign(m) * half, 0.0)
    value_err = rounding.single_op_error(np.abs(m * m) + half, 2)
    rest = np.where(same_sign, half, rho2)
    return value, 2.0 * np.abs(m), value_err, 0.0, rest


def _absolute(level, m: np.ndarray, rho: np.ndarray):
    """|x| (affine_form.absolute): +-x without a sign change, else the min-range form."""
    lo, hi = rounding.add_down(m, -rho), rounding.add_up(m, rho)
    positive, negative = lo >= 0.0, hi <= 0.0
    straddles = ~(positive | negative)
    safe_rho = np.where(straddles, rho, 1.0)
    alpha = np.where(straddles, _clip(m / safe_rho, -1.0, 1.0), np.where(positive, 1.0, -1.0))
    # |x| - alpha x is convex on [lo, hi], 0 at x = 0, largest at an end point: top (where
    # it straddles: -lo, hi, 1 +- alpha >= 0), halved; half enters the centre
    top = np.where(straddles, np.maximum(-lo * (1.0 + alpha), hi * (1.0 - alpha)), 0.0)
    half = rounding.inflate_nonneg(0.5 * top, 3)
    scaled = alpha * m
    value = scaled + half
    value_err = rounding.single_op_error(np.abs(scaled) + half, 2)
    return value, alpha, value_err, 0.0, np.where(straddles, half, 0.0)


LINEARISED = {"trig": _trig, "ss": _signed_square, "abs": _absolute}
