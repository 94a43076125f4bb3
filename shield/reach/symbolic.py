"""The symbolic remainder (POLAR-Express style): remainders carried as linear symbols.

:func:`symbolize` re-centres each model's interval remainder (its midpoint goes into the
constant term) and turns its radius into a NEW symbol eps in [-1, 1], appended to the symbol
axis; the remainder becomes zero. Later affine layers then carry the symbol linearly and
exactly instead of widening an interval. Rows are all batch axes but the last (the model
axis): the models of one row get one new symbol each, and share the symbol axis.
Remainders that are only rounding allowances (tiny) stay interval remainders.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.taylor_model import TaylorModel


def symbolize(tm: TaylorModel, compact: bool = True, min_radius: float = 1e-12) -> TaylorModel:
    """Turn every model's remainder into a new symbol (see module docstring).

    Args:
        tm: models with batch shape (*rows, n_models) (or () for a single model).
        compact: skip new symbols that are zero in every row.
        min_radius: remainders with radius <= min_radius * (1 + |c0|) (rounding allowances)
            stay interval remainders: a symbol for them would only add columns.
    Returns:
        A model with S + (number of new symbols) symbols; symbolized models have zero
        remainder.
    """
    lo, hi = tm.rem_lo, tm.rem_hi
    mid = 0.5 * (lo + hi)
    c0 = tm.data[..., 0]
    keep = (hi - lo) <= 2.0 * min_radius * (1.0 + np.abs(c0))
    mid = np.where(keep, 0.0, mid)
    data = tm.data.copy()
    # c0' = c0 + mid (one rounding, error <= U |c0'| where mid != 0), then the radius covers
    # both [lo - mid, hi - mid] and that rounding error.
    data[..., 0] += mid
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    moved = mid != 0.0
    if moved.any():
        shift_err = rounding.single_op_error(np.abs(data[..., 0]), 1)
        rad = np.where(moved, rounding.add_up(rad, shift_err), rad)
    rad = np.where(keep, 0.0, rad)
    new_lo = np.where(keep, lo, 0.0)
    new_hi = np.where(keep, hi, 0.0)
    if tm.ndim == 0:
        used = np.array([rad != 0.0 or not compact])
        n_models = 1
    else:
        n_models = tm.shape[-1]
        used = (
            np.any(rad.reshape(-1, n_models) != 0.0, axis=0)
            if compact
            else np.ones(n_models, dtype=bool)
        )
    # Model i of a row gets the new symbol S + (its rank among the used models): a diagonal.
    width = data.shape[-1]
    out = np.zeros(tm.shape + (width + int(used.sum()),))
    out[..., :width] = data
    models = np.flatnonzero(used)
    if tm.ndim == 0:
        if models.size:
            out[width] = rad
    else:
        out[..., models, width + np.arange(models.size)] = rad[..., models]
    return TaylorModel._unsafe(out, tm.n_coeffs, new_lo, new_hi, tm.basis, tm.degree)


def absorb_symbols(tm: TaylorModel, columns: Any = None) -> TaylorModel:
    """Move symbols into the interval remainder (sound: |s . eps| <= sum |s|).

    Args:
        columns: indices of the symbols to absorb (None: all). The other symbols keep their
            relative order; note that this renumbers them, so only use it on the whole
            lineage of models that share the symbols.
    """
    n_sym = tm.n_symbols
    if columns is None:
        absorbed = tm.symbols
        kept = tm.symbols[..., :0]
    else:
        mask = np.zeros(n_sym, dtype=bool)
        mask[np.asarray(columns, dtype=np.intp)] = True
        absorbed = tm.symbols[..., mask]
        kept = tm.symbols[..., ~mask]
    mag = rounding.abs_sum_up(absorbed)
    data = np.concatenate([tm.coeffs, kept], axis=-1)
    lo = rounding.add_down(tm.rem_lo, -mag)
    hi = rounding.add_up(tm.rem_hi, mag)
    return TaylorModel._unsafe(data, tm.n_coeffs, lo, hi, tm.basis, tm.degree)


def drop_symbols(tm: TaylorModel) -> TaylorModel:
    """Absorb ALL symbols into the remainder (sound; the result has S = 0)."""
    return absorb_symbols(tm, None)


def shrink_symbols(tm: TaylorModel, max_symbols: int) -> TaylorModel:
    """Keep the ``max_symbols`` symbols of largest total magnitude, absorb the rest."""
    if tm.n_symbols <= max_symbols:
        return tm
    weight = np.abs(tm.symbols).reshape(-1, tm.n_symbols).sum(axis=0)
    order = np.argsort(-weight, kind="stable")
    return absorb_symbols(tm, np.sort(order[max_symbols:]))
