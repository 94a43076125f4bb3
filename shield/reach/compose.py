"""Composition of a univariate polynomial with a Taylor model (Horner, truncated, sound)."""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach.arithmetic import add_constant, scale
from shield.reach.bounds import poly_range
from shield.reach.products import multiply
from shield.reach.taylor_model import TaylorModel


def compose_univariate(poly_coeffs: Any, tm: TaylorModel) -> TaylorModel:
    """Return q(tm) for a per-model polynomial q(y) = sum_k poly_coeffs[..., k] y^k.

    Args:
        poly_coeffs: (*batch, d+1) coefficients in increasing powers of y, broadcastable
            against tm's batch shape (a (d+1,) array applies one polynomial to every model).
        tm: the argument.
    Returns:
        A model enclosing q(x) for every value x of tm. Horner's scheme in Taylor-model
        arithmetic (each product truncated and bounded), so every step is sound.
    """
    poly = np.asarray(poly_coeffs, dtype=np.float64)
    if poly.ndim < 1 or poly.shape[-1] < 1:
        raise ValueError("compose_univariate: poly_coeffs must have shape (*batch, d+1)")
    if not np.all(np.isfinite(poly)):
        raise ValueError("compose_univariate: non-finite polynomial coefficient")
    d = poly.shape[-1] - 1
    if d == 0:
        return add_constant(scale(tm, 0.0), poly[..., 0])
    # q = (((p_d y + p_{d-1}) y + p_{d-2}) y + ...) + p_0
    acc = add_constant(scale(tm, poly[..., d]), poly[..., d - 1])
    tm_range = poly_range(tm.coeffs, tm.basis) if d > 1 else None
    for k in range(d - 2, -1, -1):
        acc = add_constant(multiply(acc, tm, tm_range), poly[..., k])
    return acc
