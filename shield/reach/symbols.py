"""Keeping the symbolic remainder compact between steps (closed-loop engineer).

After every integration sub-step, each state model's interval remainder is re-centred and
turned into a new symbol (the symbolic remainder of POLAR-Express), so it is carried
linearly through later network layers and dynamics instead of being re-widened by interval
arithmetic. To keep the symbol count bounded, the columns that matter least for the set's
size (Girard's score ||g||_1 - ||g||_inf, per box) are first folded back into the interval
remainder; columns that are zero in every box are dropped. Models that share the symbols
(the control held over the period) get the same selection, and new symbols are appended after
every sharer's columns, so a symbol never changes meaning while it is in use.

Soundness: the state after a step only matters through the set of values it can take
(the future depends on the present state alone), so replacing `g . eps` by the interval
`[-sum |g|, sum |g|]` over-approximates that set.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach import rounding

__all__ = ["compact_symbols", "symbolize_remainder"]


def _make(tm: Any, data: np.ndarray, rem_lo: np.ndarray, rem_hi: np.ndarray) -> Any:
    from shield.reach.taylor_model import TaylorModel

    return TaylorModel._unsafe(data, tm.n_coeffs, rem_lo, rem_hi, tm.basis, tm.degree)


def symbolize_remainder(tm: Any, first_new: int | None = None) -> Any:
    """Models (*batch, n) -> the same set with each remainder turned into a new symbol.

    The remainder [lo, hi] becomes mid + rad * eps_new (mid added to the constant
    coefficient; rad covers the rounding of that addition). Model i of a row gets symbol
    first_new + i (default: S, right after tm's symbols; pass the symbol count of every
    model that shares the symbols, so the new eps are fresh for all of them); the new
    remainder is zero.
    """
    n = tm.shape[-1]
    start = tm.n_symbols if first_new is None else max(first_new, tm.n_symbols)
    mid = 0.5 * (tm.rem_lo + tm.rem_hi)
    data = np.concatenate([tm.data, np.zeros(tm.shape + (start - tm.n_symbols + n,))], axis=-1)
    constant = data[..., 0] + mid
    data[..., 0] = constant
    # rad >= max(hi - mid, mid - lo) exactly, plus the rounding of constant + mid
    rad = np.maximum(rounding.up(tm.rem_hi - mid), rounding.up(mid - tm.rem_lo))
    rad = rounding.add_up(rad, rounding.single_op_error(np.abs(constant), 1))
    index = np.arange(n)
    data[..., index, tm.n_coeffs + start + index] = rad
    zeros = np.zeros(tm.shape)
    return _make(tm, data, zeros, zeros.copy())


def _pad(tm: Any, n_symbols: int) -> np.ndarray:
    """(*batch, n_symbols) symbol block of tm, zero-padded (missing trailing = zero)."""
    block = np.zeros(tm.shape + (n_symbols,))
    block[..., : tm.n_symbols] = tm.symbols
    return block


def compact_symbols(tm: Any, max_symbols: int, *others: Any) -> Any:
    """Fold the least important symbols into the remainder so at most `max_symbols` stay.

    Per box (row of the batch), columns are ranked by ||g||_1 - ||g||_inf over the row's
    models; the best `max_symbols` are kept (moved to the front), the others' magnitudes
    are added to each model's remainder. Columns that are zero in every box are dropped.

    `others`: models (same rows, any number of models per row) that share the symbols
    (e.g. the control held over the period): the SAME selection and order is applied to
    them, so eps_j keeps one meaning in all. Returns tm, or (tm, *others) if others given.
    """
    models = (tm, *others)
    s = max(m.n_symbols for m in models)
    if s == 0:
        return models if others else tm
    blocks = [_pad(m, s) for m in models]
    magnitude = np.abs(np.concatenate(blocks, axis=-2))  # (*rows, all models, S)
    score = magnitude.sum(axis=-2) - magnitude.max(axis=-2)
    score = np.where(magnitude.max(axis=-2) > 0.0, score + 1e-300, -1.0)
    order = np.argsort(-score, axis=-1, kind="stable")  # (*rows, S)
    keep = min(max_symbols, s)
    sorted_all = np.take_along_axis(np.concatenate(blocks, axis=-2), order[..., None, :], axis=-1)
    nonzero_columns = np.any(sorted_all != 0.0, axis=tuple(range(sorted_all.ndim - 1)))
    used = int(np.max(np.nonzero(nonzero_columns)[0]) + 1) if np.any(nonzero_columns) else 0
    keep = min(keep, used)
    results = []
    for model, block in zip(models, blocks, strict=True):
        sorted_block = np.take_along_axis(block, order[..., None, :], axis=-1)
        folded = sorted_block[..., keep:]
        rem_lo, rem_hi = model.rem_lo, model.rem_hi
        if folded.shape[-1]:
            spread = rounding.abs_sum_up(folded)
            rem_lo = rounding.down(rem_lo - spread)
            rem_hi = rounding.up(rem_hi + spread)
        data = np.concatenate([model.coeffs, sorted_block[..., :keep]], axis=-1)
        results.append(_make(model, data, rem_lo, rem_hi))
    return tuple(results) if others else results[0]
