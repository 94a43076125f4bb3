"""Range bounding of Taylor models (sound, outward rounded).

Polynomial part: linear-dominated interval evaluation over t in [-1, 1]^n. The constant and
linear part's range is exact (each linear monomial has its own variable); a monomial with
all-even exponents ranges over [0, 1], any other over [-1, 1]. Symbols add +-sum|s_j|, the
remainder adds [rem_lo, rem_hi].

Non-finite numbers: :func:`bound` never returns a bound that could look like a pass. Where a
model's numbers (or its bound) are not finite (overflow, NaN), that model's bound is
(-inf, +inf): every containment or separation test on it fails. :func:`is_finite` tells
callers which bounds are usable (a verdict must be "unknown" where it is False).
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.basis import MonomialBasis

if TYPE_CHECKING:
    from shield.reach.taylor_model import TaylorModel


def poly_range(coeffs: np.ndarray, basis: MonomialBasis) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of the polynomial part over [-1, 1]^n.

    Args:
        coeffs: (*batch, m) coefficients over the basis prefix of length m.
    Returns:
        (lo, hi), each (*batch), outward rounded (NaN propagates).
    """
    m = coeffs.shape[-1]
    c0 = coeffs[..., 0]
    if m == 1:
        return c0.copy(), c0.copy()
    rest = coeffs[..., 1:]
    even = basis.even_mask[1:m]
    absolute = np.abs(rest)
    if even.any():
        odd_f = (~even).astype(np.float64)
        even_f = even.astype(np.float64)
        odd_part = absolute @ odd_f
        pos_even = np.maximum(rest, 0.0) @ even_f
        neg_even = np.minimum(rest, 0.0) @ even_f
        hi = c0 + odd_part + pos_even
        lo = c0 - odd_part + neg_even
    else:
        odd_part = absolute.sum(axis=-1)
        hi = c0 + odd_part
        lo = c0 - odd_part
    # Each endpoint is a sum of m terms of magnitude |c_m|.
    err = rounding.accumulated_error(absolute.sum(axis=-1) + np.abs(c0), m, 1)
    return -rounding.add_up(-lo, err), rounding.add_up(hi, err)


def bound(tm: TaylorModel) -> tuple[np.ndarray, np.ndarray]:
    """Sound, outward-rounded range of every model: (lo, hi), each of shape (*batch).

    A model whose numbers are not finite gets (-inf, +inf); check with :func:`is_finite`.
    """
    data = tm.data
    c0 = data[..., 0]
    rest = data[..., 1:]
    absolute = np.abs(rest)
    if tm.degree >= 2:
        # Even monomials range over [0, 1]; odd monomials and symbols over [-1, 1]:
        # hi = c0 + sum_odd |c| + sum_even max(c, 0), with max(c, 0) = (c + |c|) / 2 (and
        # min(c, 0) = (c - |c|) / 2), so three passes over the data suffice.
        columns = _bound_columns(tm.basis, tm.n_coeffs, tm.n_symbols)
        sums = absolute @ columns  # (..., 3): sum_odd |c|, sum_even |c|, sum |c|
        even_signed = rest @ columns[:, 1]
        odd_part = sums[..., 0]
        hi = c0 + odd_part + 0.5 * (even_signed + sums[..., 1])
        lo = c0 - odd_part + 0.5 * (even_signed - sums[..., 1])
        magnitude = sums[..., 2]
    else:
        odd_part = absolute.sum(axis=-1)
        hi = c0 + odd_part
        lo = c0 - odd_part
        magnitude = odd_part
    # Each endpoint is a sum of at most 2 (M + S) + 2 terms of magnitude <= |c_m| (the
    # remainder included).
    n_terms = 2 * data.shape[-1] + 2
    magnitude = magnitude + np.abs(c0) + np.maximum(-tm.rem_lo, tm.rem_hi)
    err = rounding.accumulated_error(magnitude, n_terms, 1)
    lo = rounding.add_down(lo + tm.rem_lo, -err)
    hi = rounding.add_up(hi + tm.rem_hi, err)
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    if bad.any():
        lo = np.where(bad, -np.inf, lo)
        hi = np.where(bad, np.inf, hi)
    return lo, hi


@lru_cache(maxsize=256)
def _bound_columns(basis: MonomialBasis, n_coeffs: int, n_symbols: int) -> np.ndarray:
    """(n_coeffs - 1 + n_symbols, 3) 0/1 columns: odd monomials and symbols, even monomials,
    all."""
    even = basis.even_mask[1:n_coeffs]
    odd = np.concatenate([(~even).astype(np.float64), np.ones(n_symbols)])
    even_f = np.concatenate([even.astype(np.float64), np.zeros(n_symbols)])
    columns = np.stack([odd, even_f, np.ones_like(odd)], axis=1)
    columns.setflags(write=False)
    return columns


def is_finite(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Elementwise: True where the bound [lo, hi] is finite (usable for a verdict)."""
    return np.isfinite(lo) & np.isfinite(hi)


def bound_without_remainder(tm: TaylorModel) -> tuple[np.ndarray, np.ndarray]:
    """Range of the polynomial + symbol part only (outward rounded)."""
    lo, hi = poly_range(tm.coeffs, tm.basis)
    if tm.n_symbols:
        sym = rounding.abs_sum_up(tm.symbols)
        lo = rounding.add_down(lo, -sym)
        hi = rounding.add_up(hi, sym)
    return lo, hi
