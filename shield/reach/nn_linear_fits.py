"""The order-1 activation fits of the fused fast paths (`nn_linear_fast.fast_output_bounds`
and `nn_linear_propagate`), on the (columns, boxes, neurons) layout of `nn_linear_fast`'s
docstring, which states their bounds and roundings: the ReLU's three cases (eq. 6, the
chord's error re-centred at mu / 2), tanh / sigmoid by `nn_linear_chord.chord_fit`, and the
fresh symbols for the fit errors.
"""

from __future__ import annotations

import math

import numpy as np

from shield.reach import rounding
from shield.reach.nn_linear_chord import chord_fit
from shield.reach.nn_linear_plan import error_coefficients

__all__ = ["fresh_symbols", "relu_fit", "smooth_fit"]

#: numpy's ufunc methods, called directly (ndarray.sum goes through a Python wrapper)
_add_reduce = np.add.reduce
_abs = np.absolute
_multiply = np.multiply
_add = np.add
_divide = np.divide
_greater = np.greater
_empty = np.empty
_maximum = np.maximum


def relu_fit(
    G: np.ndarray, rad: np.ndarray, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """ReLU of the models (eq. 6, order-1 chords), G (C, R, N) rewritten in place to
    lam G + mu / 2 (fitted neurons; lam 1 active, 0 inactive); rad (R, N) the radius q of the
    pre-activation models, bounds = (-lo, hi) (2, R, N).

    Returns (T, fitted): T (5, R, N) the rows b - a, mu = -lam a, s = sum |g'|, r' = lam r
    (rounded to nearest; its rounding is in the error), e (the fitted neurons' error radius:
    the true one is at most e + error_floor(C)); fitted (R, N) bool. None: a non-finite bound.
    """
    neg_lo, hi = bounds
    C = G.shape[0]
    # rows of T (5, R, N): b - a, mu = -lam a, s = sum |g'|, r' = lam r, e (the error); the
    # error and v are each ONE product of a constant vector with T
    T = _empty((5,) + rad.shape)
    span = T[0]
    mu = T[1]
    sub_abs = T[2]
    _add(hi, neg_lo, span)
    # any inf or nan in lo or hi makes the sum of the spans non-finite
    if not math.isfinite(_add_reduce(span, None)):
        return None
    # eq. 6: lo >= 0 active (slope 1), hi <= 0 inactive (slope 0), else the chord
    keep = neg_lo <= 0.0
    positive = hi > 0.0
    fitted = _greater(positive, keep)
    lam = keep.astype(np.float64)
    _divide(hi, span, out=lam, where=fitted)
    # the new constant is mu / 2 (exact but for underflow, one more ETA below)
    _multiply(lam, neg_lo, mu)
    _multiply(G, lam, G)
    G[0] += mu * (fitted * 0.5)
    _add_reduce(_abs(G), 0, None, sub_abs)
    # the carried radius lam r, rounded to nearest (exact for slopes 0 and 1); its rounding
    # joins the error, which is sound wherever that error goes
    _multiply(lam, rad, T[3])
    # error radius, per fitted neuron: mu (1/2 + 4 U) + 8 U (b - a) + U (1 + 2 gamma(C + 6))
    # (sum |g'| + |c'| + |shift| + lam r) <= the unscaled error_coefficients(C) . T[:4]
    # (|c'| <= s, |shift| = mu / 2); their scaling makes the float dot product an upper
    # bound of the exact one; the ETAs (error_floor) join the next map's radius
    total = error_coefficients(C) @ T[:4].reshape(4, -1)
    _multiply(total.reshape(rad.shape), fitted, T[4])
    return T, fitted


def smooth_fit(
    name: str, G: np.ndarray, rad: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_cells: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """tanh / sigmoid: every neuron a line with the tight sampled error (`chord_fit`), G
    (C, R, N) rewritten in place to lam G + shift; rad (R, N) the radius q, [lo, hi] the
    bounds of the pre-activation models.

    Returns (lam, s, e, r'), each (R, N): s = sum |g'| (floats), e an upper bound of the fit
    and rounding error radius, r' = up(|lam| q). None: a non-finite bound.
    """
    if not math.isfinite(_add_reduce(hi - lo, None)):
        return None
    C = G.shape[0]
    shape = lo.shape
    lam, mu, err_lo, err_hi = chord_fit(name, lo.reshape(-1), hi.reshape(-1), n_cells)
    lam, mu = lam.reshape(shape), mu.reshape(shape)
    err_lo, err_hi = err_lo.reshape(shape), err_hi.reshape(shape)
    centre = 0.5 * (err_lo + err_hi)
    half = _maximum(rounding.up(err_hi - centre), rounding.up(centre - err_lo))
    shift = mu + centre
    _multiply(G, lam, out=G)
    G[0] += shift
    sub_abs = _add_reduce(_abs(G), axis=0)
    op_error = rounding.single_op_error(sub_abs + _abs(G[0]) + _abs(shift), C + 3)
    error = rounding.add_up(half, op_error)
    carried = rounding.mul_up(_abs(lam), rad)
    return lam, sub_abs, error, carried


def fresh_symbols(
    fitted: np.ndarray | None, error: np.ndarray, cap: int | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """(owner (S, R), value (S, R)): each fitted neuron's error a new symbol, consecutive
    within a box (padding: value 0); None if a box has more than `cap`."""
    R, N = error.shape
    if fitted is None:
        if cap is not None and cap < N:
            return None
        owner = np.broadcast_to(np.arange(N)[:, None], (N, R))
        return owner, np.ascontiguousarray(error.T)
    if R == 1:
        owner = fitted[0].nonzero()[0]
        if cap is not None and owner.size > cap:
            return None
        return owner[:, None], error[0, owner][:, None]
    counts = _add_reduce(fitted, axis=1, dtype=np.intp)
    n_new = int(counts.max())
    if cap is not None and n_new > cap:
        return None
    rows, cols = fitted.nonzero()
    rank = np.arange(rows.size) - (np.cumsum(counts) - counts)[rows]
    owner = np.zeros((n_new, R), dtype=np.intp)
    value = np.zeros((n_new, R))
    owner[rank, rows] = cols
    value[rank, rows] = error[rows, cols]
    return owner, value
