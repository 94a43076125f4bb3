"""Keeping the symbolic remainder compact between steps (closed-loop engineer).

After every integration sub-step, each state model's interval remainder is re-centred and
turned into a new symbol (the symbolic remainder of POLAR-Express), so it is carried
linearly through later network layers and dynamics instead of being re-widened by interval
arithmetic. To keep the symbol count bounded, the columns that matter least for the set's
size (Girard's score ||g||_1 - ||g||_inf, per box) are first folded back into the interval
remainder; columns that are zero in every box are dropped.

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


def symbolize_remainder(tm: Any) -> Any:
    """Models (*batch, n) -> the same set with each remainder turned into a new symbol.

    The remainder [lo, hi] becomes mid + rad * eps_new (mid added to the constant
    coefficient; rad covers the rounding of that addition). Model i of a row gets symbol
    S + i; the new remainder is zero.
    """
    n = tm.shape[-1]
    mid = 0.5 * (tm.rem_lo + tm.rem_hi)
    data = np.concatenate([tm.data, np.zeros(tm.shape + (n,))], axis=-1)
    constant = data[..., 0] + mid
    data[..., 0] = constant
    # rad >= max(hi - mid, mid - lo) exactly, plus the rounding of constant + mid
    rad = np.maximum(rounding.up(tm.rem_hi - mid), rounding.up(mid - tm.rem_lo))
    rad = rounding.add_up(rad, rounding.single_op_error(np.abs(constant), 1))
    index = np.arange(n)
    data[..., index, tm.n_coeffs + tm.n_symbols + index] = rad
    zeros = np.zeros(tm.shape)
    return _make(tm, data, zeros, zeros.copy())


def compact_symbols(tm: Any, max_symbols: int) -> Any:
    """Fold the least important symbols into the remainder so at most `max_symbols` stay.

    Per box (row of the batch), columns are ranked by ||g||_1 - ||g||_inf over the row's
    models; the best `max_symbols` are kept (moved to the front), the others' magnitudes
    are added to each model's remainder. Columns that are zero in every box are dropped.
    """
    s = tm.n_symbols
    symbols = tm.symbols
    if s == 0:
        return tm
    magnitude = np.abs(symbols)
    score = magnitude.sum(axis=-2) - magnitude.max(axis=-2)  # (*rows, S)
    score = np.where(magnitude.max(axis=-2) > 0.0, score + 1e-300, -1.0)
    order = np.argsort(-score, axis=-1, kind="stable")
    sorted_symbols = np.take_along_axis(symbols, order[..., None, :], axis=-1)
    keep = min(max_symbols, s)
    nonzero_columns = np.any(sorted_symbols != 0.0, axis=tuple(range(sorted_symbols.ndim - 1)))
    used = int(np.max(np.nonzero(nonzero_columns)[0]) + 1) if np.any(nonzero_columns) else 0
    keep = min(keep, used)
    folded = sorted_symbols[..., keep:]
    rem_lo, rem_hi = tm.rem_lo, tm.rem_hi
    if folded.shape[-1]:
        spread = rounding.abs_sum_up(folded)
        rem_lo = rounding.down(rem_lo - spread)
        rem_hi = rounding.up(rem_hi + spread)
    data = np.concatenate([tm.coeffs, sorted_symbols[..., :keep]], axis=-1)
    return _make(tm, data, rem_lo, rem_hi)
