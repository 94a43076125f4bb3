"""Tighter range bounds of Taylor models by splitting the domain (closed-loop engineer).

`bound` (shield.reach.bounds) evaluates each non-linear monomial over [-1, 1] on its own,
which loses the correlation between, e.g., z and z^2. Here the domain is bisected along up to
`max_split_vars` variables (2^k pieces); on each piece z = c + r w (c = +-1/2, r = 1/2,
w in [-1, 1]) the polynomial is re-expanded exactly in w by one matmul with a cached
substitution matrix (dyadic entries times binomials: exact in binary64), then bounded with
`poly_range`. The result is the hull over the pieces, plus symbols and remainder as in
`bound`. The re-expansion's rounding goes through shield.reach.rounding.
"""

from __future__ import annotations

import itertools
from functools import lru_cache
from math import comb
from typing import Any

import numpy as np

from shield.reach import rounding

__all__ = ["tight_bound"]


@lru_cache(maxsize=1024)
def _substitution(n_vars: int, order: int, split: tuple[int, ...], signs: tuple[int, ...]) -> Any:
    """(M, M) matrix T with coeffs(w) = coeffs(z) @ T for z_i = s_i/2 + w_i/2 (i in split).

    T[a, b] = prod_i U_i[a_i, b_i] with U[a, b] = C(a, b) s^(a-b) / 2^a for a split
    variable (binomial expansion of (s/2 + w/2)^a) and the identity otherwise.
    """
    from shield.reach.basis import MonomialBasis

    exponents = MonomialBasis.get(n_vars, order).exponents
    k = np.arange(order + 1)
    binomial = np.array([[comb(int(a), int(b)) for b in k] for a in k], dtype=np.float64)
    matrix = np.ones((exponents.shape[0], exponents.shape[0]))
    for var in range(n_vars):
        if var in split:
            sign = float(signs[split.index(var)])
            univariate = binomial * sign ** np.maximum(k[:, None] - k[None, :], 0)
            univariate = univariate / 2.0 ** k[:, None]
        else:
            univariate = np.eye(order + 1)
        matrix *= univariate[exponents[:, var][:, None], exponents[:, var][None, :]]
    matrix.setflags(write=False)
    return matrix


def _split_variables(tm: Any, max_split_vars: int) -> tuple[int, ...]:
    """The variables with the largest total linear coefficient (at most max_split_vars)."""
    n = tm.basis.n_vars
    if n <= max_split_vars:
        return tuple(range(n))
    weight = np.abs(tm.linear_part()).reshape(-1, n).sum(axis=0)
    return tuple(sorted(np.argsort(-weight)[:max_split_vars].tolist()))


def tight_bound(tm: Any, max_split_vars: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Sound range (lo, hi), each (*batch), at least as tight as `bound` (hull of the
    bounds over 2^k sub-boxes). Non-finite models give (-inf, +inf)."""
    from shield.reach.bounds import bound, poly_range

    base_lo, base_hi = bound(tm)
    if tm.degree <= 1 or max_split_vars < 1:
        return base_lo, base_hi
    coeffs = tm.full_coeffs()
    magnitude = np.abs(coeffs)
    split = _split_variables(tm, max_split_vars)
    poly_lo = np.full(tm.shape, np.inf)
    poly_hi = np.full(tm.shape, -np.inf)
    for signs in itertools.product((-1, 1), repeat=len(split)):
        matrix = _substitution(tm.basis.n_vars, tm.basis.order, split, signs)
        piece = coeffs @ matrix
        error = rounding.accumulated_error(
            (magnitude @ np.abs(matrix)).sum(axis=-1), matrix.shape[0], matrix.shape[0]
        )
        lo, hi = poly_range(piece, tm.basis)
        poly_lo = np.minimum(poly_lo, rounding.add_down(lo, -error))
        poly_hi = np.maximum(poly_hi, rounding.add_up(hi, error))
    lo, hi = poly_lo, poly_hi
    if tm.n_symbols:
        symbols = rounding.abs_sum_up(tm.symbols)
        lo, hi = rounding.add_down(lo, -symbols), rounding.add_up(hi, symbols)
    lo, hi = rounding.add_down(lo, tm.rem_lo), rounding.add_up(hi, tm.rem_hi)
    # never looser than the plain bound (both are sound)
    lo, hi = np.maximum(lo, base_lo), np.minimum(hi, base_hi)
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    return np.where(bad, -np.inf, lo), np.where(bad, np.inf, hi)
