"""Point evaluation of Taylor models (for tests and counterexample checks)."""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach.taylor_model import TaylorModel


def monomial_values(tm: TaylorModel, t: Any) -> np.ndarray:
    """(..., n_coeffs) values of tm's monomials at points t (..., n_vars) in [-1, 1]^n."""
    t = np.asarray(t, dtype=np.float64)
    exps = tm.basis.exponents[: tm.n_coeffs]
    return np.prod(t[..., None, :] ** exps, axis=-1)


def evaluate(tm: TaylorModel, t: Any, eps: Any = None) -> np.ndarray:
    """Value of polynomial + symbol part at domain points t and symbol values eps.

    The remainder is excluded: the true value lies in ``result + [rem_lo, rem_hi]``.
    Plain floating point (not outward rounded).

    Args:
        t: (..., n_vars) points, broadcastable against the batch shape (e.g. (*rows, 1, n)
            for one point per row shared by all models of the row).
        eps: (..., S) symbol values in [-1, 1] broadcastable the same way, or None (zeros).
    Returns:
        (broadcast batch shape) float array.
    """
    values = (tm.coeffs * monomial_values(tm, t)).sum(axis=-1)
    if eps is not None and tm.n_symbols:
        values = values + (tm.symbols * np.asarray(eps, dtype=np.float64)).sum(axis=-1)
    return values
