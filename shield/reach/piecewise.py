"""Piecewise functions of Taylor models: signed_square (x |x|) and clip.

Where the model's range [a, b] lies on one smooth piece the result is exact Taylor-model
arithmetic (+-x^2, x itself, or a constant). Elsewhere the function f is enclosed by its
secant through (a, f(a)), (b, f(b)) plus an error interval: e(x) = f(x) - (s x + d) is
piecewise smooth, so its extremes over [a, b] are among the endpoints, the breakpoints and
the stationary points of each piece, which are evaluated (with a rounding allowance) exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.arithmetic import add_constant, neg, scale, where
from shield.reach.bounds import bound, is_finite
from shield.reach.products import square
from shield.reach.taylor_model import TaylorModel


def _secant_enclosure(
    tm: TaylorModel,
    lo: np.ndarray,
    hi: np.ndarray,
    f: Callable[[np.ndarray], np.ndarray],
    n_ops_f: int,
    candidates: Callable[[np.ndarray], list[np.ndarray]],
) -> TaylorModel:
    """s tm + d + [e_min, e_max] enclosing f(tm); f over floats has n_ops_f roundings."""
    f_lo, f_hi = f(lo), f(hi)
    width = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(width > 0.0, (f_hi - f_lo) / np.where(width > 0.0, width, 1.0), 0.0)
    d = f_lo - s * lo
    e_min = np.zeros(lo.shape)
    e_max = np.zeros(lo.shape)
    for x in [lo, hi, *candidates(s)]:
        x = np.clip(x, lo, hi)
        fx = f(x)
        sx = s * x
        # e = f(x) - s x - d, computed with n_ops_f + 3 roundings in all.
        e = fx - sx - d
        err = rounding.accumulated_error(np.abs(fx) + np.abs(sx) + np.abs(d), n_ops_f + 3, 1)
        e_min = np.minimum(e_min, rounding.add_down(e, -err))
        e_max = np.maximum(e_max, rounding.add_up(e, err))
    out = add_constant(scale(tm, s), d)
    rem_lo = rounding.add_down(out.rem_lo, e_min)
    rem_hi = rounding.add_up(out.rem_hi, e_max)
    out = TaylorModel._unsafe(out.data, out.n_coeffs, rem_lo, rem_hi, out.basis, out.degree)
    # f is monotone: [f(lo), f(hi)] is its range. Where the secant model's remainder alone is
    # wider than that, the constant interval is better (as for the elementary functions).
    f_lo_enc = rounding.add_down(f_lo, -rounding.accumulated_error(np.abs(f_lo), n_ops_f, 1))
    f_hi_enc = rounding.add_up(f_hi, rounding.accumulated_error(np.abs(f_hi), n_ops_f, 1))
    use_interval = (f_hi_enc - f_lo_enc) < (rem_hi - rem_lo)
    if use_interval.any():
        mid = 0.5 * (f_lo_enc + f_hi_enc)
        const = TaylorModel.constant(mid, tm.basis, tm.n_symbols)
        const = TaylorModel._unsafe(
            const.data,
            const.n_coeffs,
            np.minimum(rounding.add_down(f_lo_enc, -mid), 0.0),
            np.maximum(rounding.add_up(f_hi_enc, -mid), 0.0),
            tm.basis,
            0,
        )
        out = where(use_interval, const, out)
    return out


def _poison(tm: TaylorModel, bad: np.ndarray) -> TaylorModel:
    """The models where ``bad`` get remainder (-inf, +inf) (their bound is unusable)."""
    if not bad.any():
        return tm
    lo = np.where(bad, -np.inf, tm.rem_lo)
    hi = np.where(bad, np.inf, tm.rem_hi)
    return TaylorModel._unsafe(tm.data, tm.n_coeffs, lo, hi, tm.basis, tm.degree)


def signed_square(tm: TaylorModel) -> TaylorModel:
    """x |x| (e.g. quadratic drag): exact +-x^2 where the range does not straddle 0."""
    lo, hi = bound(tm)
    bad = ~is_finite(lo, hi)
    lo = np.where(bad, 0.0, lo)
    hi = np.where(bad, 0.0, hi)
    positive = lo >= 0.0
    negative = hi <= 0.0
    straddles = ~(positive | negative)
    sq = square(tm) if not straddles.all() else None
    if not straddles.any():
        out = where(positive, sq, neg(sq))
    else:
        lin = _secant_enclosure(
            tm,
            lo,
            hi,
            lambda x: x * np.abs(x),
            1,
            # stationary points of x^2 - s x (x >= 0) and -x^2 - s x (x <= 0), and the kink
            lambda s: [0.5 * s, -0.5 * s, np.zeros_like(s)],
        )
        out = lin if sq is None else where(straddles, lin, where(positive, sq, neg(sq)))
    return _poison(out, bad)


def clip(tm: TaylorModel, lower: Any, upper: Any) -> TaylorModel:
    """min(max(x, lower), upper) for scalars or per-model arrays lower <= upper.

    Identity where the range is provably inside, the constant where provably outside, the
    secant enclosure otherwise.
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("clip: bounds must be finite")
    if np.any(lower > upper):
        raise ValueError("clip: lower > upper")
    lo, hi = bound(tm)
    bad = ~is_finite(lo, hi)
    lo = np.where(bad, 0.0, lo)
    hi = np.where(bad, 0.0, hi)
    lower = np.broadcast_to(lower, lo.shape)
    upper = np.broadcast_to(upper, lo.shape)
    inside = (lo >= lower) & (hi <= upper)
    below = hi <= lower
    above = lo >= upper
    if inside.all():
        return _poison(tm, bad)
    const_lo = TaylorModel.constant(lower, tm.basis, tm.n_symbols)
    const_hi = TaylorModel.constant(upper, tm.basis, tm.n_symbols)
    out = where(inside, tm, where(below, const_lo, const_hi))
    mixed = ~(inside | below | above)
    if mixed.any():
        lin = _secant_enclosure(
            tm,
            lo,
            hi,
            lambda x: np.clip(x, lower, upper),
            0,
            lambda s: [lower, upper],
        )
        out = where(mixed, lin, out)
    return _poison(out, bad)
