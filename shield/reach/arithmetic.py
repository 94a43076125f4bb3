"""Taylor-model arithmetic: sums, scaling, affine maps, per-model selection, layout.

Every function is sound: the exact result of the operation on any values of the operands lies
in the returned model. Rounding errors of coefficient computations enter the remainders
through :mod:`shield.reach.rounding` only. Products are in :mod:`shield.reach.products`.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from shield.reach import rounding

if TYPE_CHECKING:
    from shield.reach.taylor_model import TaylorModel


def tm_class() -> type[TaylorModel]:
    """The TaylorModel class (imported lazily: taylor_model imports this module)."""
    from shield.reach.taylor_model import TaylorModel

    return TaylorModel


# --------------------------------------------------------------------------- layout


def relayout(tm: TaylorModel, degree: int, n_symbols: int) -> np.ndarray:
    """Return tm's data padded with zeros to ``degree`` and ``n_symbols`` (>= the current)."""
    if degree == tm.degree and n_symbols == tm.n_symbols:
        return tm.data
    n_coeffs = tm.basis.prefix_size(degree)
    out = np.zeros(tm.shape + (n_coeffs + n_symbols,))
    out[..., : tm.n_coeffs] = tm.coeffs
    out[..., n_coeffs : n_coeffs + tm.n_symbols] = tm.symbols
    return out


def pad_symbols(tm: TaylorModel, n_symbols: int) -> np.ndarray:
    """tm's data with the symbol block padded to ``n_symbols`` columns."""
    return relayout(tm, tm.degree, n_symbols)


def check_same_basis(a: TaylorModel, b: TaylorModel) -> None:
    """Raise ValueError unless a and b share one monomial basis."""
    if a.basis is not b.basis and a.basis != b.basis:
        raise ValueError(
            f"Taylor models over different bases: (n_vars={a.basis.n_vars}, "
            f"order={a.basis.order}) vs (n_vars={b.basis.n_vars}, order={b.basis.order})"
        )


def align_all(models: Sequence[TaylorModel]) -> list[TaylorModel]:
    """Bring models to a common degree and symbol count (for stacking / selection)."""
    if not models:
        raise ValueError("need at least one Taylor model")
    first = models[0]
    for m in models[1:]:
        check_same_basis(first, m)
    degree = max(m.degree for m in models)
    n_symbols = max(m.n_symbols for m in models)
    n_coeffs = first.basis.prefix_size(degree)
    tm_cls = tm_class()
    return [
        tm_cls._unsafe(
            relayout(m, degree, n_symbols), n_coeffs, m.rem_lo, m.rem_hi, m.basis, degree
        )
        for m in models
    ]


def has_remainder(tm: TaylorModel) -> bool:
    """True if any model of tm has a non-zero interval remainder."""
    return bool(tm.rem_lo.any() or tm.rem_hi.any())


def _as_float_array(value: Any, what: str) -> np.ndarray | float:
    """A finite float (for Python / numpy scalars: the fast path) or float64 array."""
    if isinstance(value, (float, int)):
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{what}: non-finite number")
        return value
    arr = np.asarray(value, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: non-finite number")
    return arr


def _expand_batch(a: TaylorModel, value: np.ndarray | float) -> tuple:
    """a's data (a fresh copy), rem_lo, rem_hi broadcast against a per-model value."""
    if isinstance(value, float) or value.shape == a.shape or value.ndim == 0:
        return a.data.copy(), a.rem_lo, a.rem_hi
    batch = np.broadcast_shapes(a.shape, value.shape)
    if batch == a.shape:
        return a.data.copy(), a.rem_lo, a.rem_hi
    data = np.array(np.broadcast_to(a.data, batch + a.data.shape[-1:]))
    return data, np.broadcast_to(a.rem_lo, batch), np.broadcast_to(a.rem_hi, batch)


# --------------------------------------------------------------------------- sums


def add(a: TaylorModel, b: Any) -> TaylorModel:
    """a + b for a Taylor model a and a Taylor model, scalar or per-model array b."""
    tm_cls = tm_class()
    if not isinstance(b, tm_cls):
        return add_constant(a, b)
    check_same_basis(a, b)
    degree = max(a.degree, b.degree)
    n_symbols = max(a.n_symbols, b.n_symbols)
    data = relayout(a, degree, n_symbols) + relayout(b, degree, n_symbols)
    # Each coefficient is one rounded addition: error <= U |result|.
    err = rounding.single_op_error(np.abs(data).sum(axis=-1), data.shape[-1])
    lo = -rounding.sum_up(-a.rem_lo, -b.rem_lo, err)
    hi = rounding.sum_up(a.rem_hi, b.rem_hi, err)
    return tm_cls._unsafe(data, a.basis.prefix_size(degree), lo, hi, a.basis, degree)


def sub(a: TaylorModel, b: Any) -> TaylorModel:
    """a - b."""
    tm_cls = tm_class()
    if isinstance(b, tm_cls):
        return add(a, neg(b))
    return add_constant(a, -np.asarray(_as_float_array(b, "subtract")))


def neg(a: TaylorModel) -> TaylorModel:
    """-a (exact)."""
    return tm_class()._unsafe(-a.data, a.n_coeffs, -a.rem_hi, -a.rem_lo, a.basis, a.degree)


def add_constant(a: TaylorModel, value: Any) -> TaylorModel:
    """a + value, value a scalar or an array broadcastable to a's batch shape."""
    value = _as_float_array(value, "add_constant")
    data, rem_lo, rem_hi = _expand_batch(a, value)
    # c0' = c0 + value: one rounded addition.
    data[..., 0] += value
    err = rounding.single_op_error(np.abs(data[..., 0]), 1)
    lo = rounding.add_down(rem_lo, -err)
    hi = rounding.add_up(rem_hi, err)
    return tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


def scale(a: TaylorModel, factor: Any) -> TaylorModel:
    """factor * a, factor a scalar or an array broadcastable to a's batch shape."""
    factor = _as_float_array(factor, "scale")
    data = a.data * (factor if isinstance(factor, float) else factor[..., None])
    # Each coefficient is one rounded product.
    err = rounding.single_op_error(np.abs(data).sum(axis=-1), data.shape[-1])
    if has_remainder(a):
        lo, hi = rounding.interval_scale(factor, a.rem_lo, a.rem_hi)
        lo = rounding.add_down(lo, -err)
        hi = rounding.add_up(hi, err)
    else:
        lo, hi = -err, err
    return tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


def divide(a: TaylorModel, divisor: Any) -> TaylorModel:
    """a / divisor for a non-zero scalar or per-model array divisor."""
    divisor = np.asarray(_as_float_array(divisor, "divide"))
    if np.any(divisor == 0.0):
        raise ZeroDivisionError("TaylorModel divided by zero")
    data = a.data / divisor[..., None]
    err = rounding.single_op_error(np.abs(data).sum(axis=-1), data.shape[-1])
    q1 = a.rem_lo / divisor
    q2 = a.rem_hi / divisor
    lo = -rounding.add_up(-rounding.down(np.minimum(q1, q2)), err)
    hi = rounding.add_up(rounding.up(np.maximum(q1, q2)), err)
    return tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


# Derived weight arrays of read-only (immutable) weight matrices, keyed by id and checked by a
# weak reference, so a network's layers do not recompute |W|, W+ and W- on every call.
_WEIGHT_CACHE: dict[int, tuple[weakref.ref, tuple[np.ndarray, ...]]] = {}
_WEIGHT_CACHE_SIZE = 512


def _weight_parts(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(|W|^T, max(W, 0)^T, min(W, 0)^T)."""
    cacheable = not W.flags.writeable
    if cacheable:
        entry = _WEIGHT_CACHE.get(id(W))
        if entry is not None and entry[0]() is W:
            return entry[1]
    parts = (np.abs(W).T, np.maximum(W, 0.0).T, np.minimum(W, 0.0).T)
    if cacheable:
        if len(_WEIGHT_CACHE) >= _WEIGHT_CACHE_SIZE:
            _WEIGHT_CACHE.clear()
        _WEIGHT_CACHE[id(W)] = (weakref.ref(W), parts)
    return parts


def affine(W: Any, tm: TaylorModel, b: Any = None) -> TaylorModel:
    """W @ tm + b over the model axis: tm (*batch, n_in) -> (*batch, n_out), one matmul.

    Args:
        W: (n_out, n_in) finite weights (pass read-only arrays to cache |W|, W+, W-).
        tm: Taylor models with batch shape (*batch, n_in).
        b: (n_out,) bias or None.
    Returns:
        Models (*batch, n_out).
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or tm.ndim < 1 or W.shape[1] != tm.shape[-1]:
        raise ValueError(f"affine: W {W.shape} does not fit models with batch shape {tm.shape}")
    n_in = W.shape[1]
    abs_w_t, w_pos_t, w_neg_t = _weight_parts(W)
    # y_o = sum_i W_oi x_i (+ b_o), on coefficients and symbols together.
    data = np.matmul(W, tm.data)
    # Magnitudes of all the dot products' terms, per output model.
    magnitude = np.abs(tm.data).sum(axis=-1)
    has_rem = has_remainder(tm)
    if has_rem:
        magnitude = magnitude + 2.0 * np.maximum(-tm.rem_lo, tm.rem_hi)
    abs_total = magnitude @ abs_w_t
    if b is not None:
        b = np.asarray(b, dtype=np.float64)
        if b.shape != (W.shape[0],):
            raise ValueError(f"affine: bias shape {b.shape} != ({W.shape[0]},)")
        data[..., 0] += b
        abs_total = abs_total + np.abs(b)
    err = rounding.accumulated_error(abs_total, n_in + 2, data.shape[-1] + 2)
    if has_rem:
        # hi_o = sum_i W+_oi hi_i + W-_oi lo_i ;  lo_o = sum_i W+_oi lo_i + W-_oi hi_i
        rem_hi = tm.rem_hi @ w_pos_t + tm.rem_lo @ w_neg_t
        rem_lo = tm.rem_lo @ w_pos_t + tm.rem_hi @ w_neg_t
        lo = np.minimum(-rounding.add_up(-rem_lo, err), 0.0)
        hi = np.maximum(rounding.add_up(rem_hi, err), 0.0)
    else:
        lo = -err
        hi = err
    return tm_class()._unsafe(data, tm.n_coeffs, lo, hi, tm.basis, tm.degree)


# --------------------------------------------------------------------------- selection


def where(mask: Any, a: TaylorModel, b: TaylorModel) -> TaylorModel:
    """Per-model selection: a where mask, else b (exact). mask broadcasts to the batch shape."""
    a, b = align_all([a, b])
    mask = np.asarray(mask, dtype=bool)
    data = np.where(mask[..., None], a.data, b.data)
    lo = np.where(mask, a.rem_lo, b.rem_lo)
    hi = np.where(mask, a.rem_hi, b.rem_hi)
    return tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)
