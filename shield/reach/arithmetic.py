"""Taylor-model arithmetic: +, -, scaling, affine maps, truncated products, selection.

Every function is sound: the exact result of the operation on any values of the operands lies
in the returned model. Rounding errors of coefficient computations enter the remainders
through :mod:`shield.reach.rounding` only.

Product rule (Makino and Berz 2003; the paper's Preliminaries, with the symbolic remainder of
POLAR-Express), for a = pa + Ea + Ia and b = pb + Eb + Ib (E = symbols . eps)::

    a b = trunc_k(pa pb)                              polynomial
        + ca0 Eb + cb0 Ea                             linear in the symbols (kept)
        + (pa - ca0) Eb + (pb - cb0) Ea + Ea Eb       bounded, symmetric
        + r_k                                         truncated terms, bounded, symmetric
        + (pa + Ea) Ib + (pb + Eb) Ia + Ia Ib         interval products
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from shield.reach import rounding
from shield.reach.basis import ProductTable
from shield.reach.bounds import poly_range

if TYPE_CHECKING:
    from shield.reach.taylor_model import TaylorModel


def _tm_class() -> type[TaylorModel]:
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


def _check_same_basis(a: TaylorModel, b: TaylorModel) -> None:
    if a.basis != b.basis:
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
        _check_same_basis(first, m)
    degree = max(m.degree for m in models)
    n_symbols = max(m.n_symbols for m in models)
    n_coeffs = first.basis.prefix_size(degree)
    tm_cls = _tm_class()
    return [
        tm_cls._unsafe(
            relayout(m, degree, n_symbols), n_coeffs, m.rem_lo, m.rem_hi, m.basis, degree
        )
        for m in models
    ]


def _has_remainder(tm: TaylorModel) -> bool:
    return bool(tm.rem_lo.any() or tm.rem_hi.any())


def _as_float_array(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: non-finite number")
    return arr


# --------------------------------------------------------------------------- sums


def add(a: TaylorModel, b: Any) -> TaylorModel:
    """a + b for a Taylor model a and a Taylor model, scalar or per-model array b."""
    tm_cls = _tm_class()
    if not isinstance(b, tm_cls):
        return add_constant(a, b)
    _check_same_basis(a, b)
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
    tm_cls = _tm_class()
    if isinstance(b, tm_cls):
        return add(a, neg(b))
    return add_constant(a, -_as_float_array(b, "subtract"))


def neg(a: TaylorModel) -> TaylorModel:
    """-a (exact)."""
    return _tm_class()._unsafe(-a.data, a.n_coeffs, -a.rem_hi, -a.rem_lo, a.basis, a.degree)


def add_constant(a: TaylorModel, value: Any) -> TaylorModel:
    """a + value, value a scalar or an array broadcastable to a's batch shape."""
    value = _as_float_array(value, "add_constant")
    batch = np.broadcast_shapes(a.shape, value.shape)
    data = np.array(np.broadcast_to(a.data, batch + a.data.shape[-1:]))
    # c0' = c0 + value: one rounded addition.
    data[..., 0] += value
    err = rounding.single_op_error(np.abs(data[..., 0]), 1)
    lo = -rounding.add_up(np.broadcast_to(-a.rem_lo, batch), err)
    hi = rounding.add_up(np.broadcast_to(a.rem_hi, batch), err)
    return _tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


def scale(a: TaylorModel, factor: Any) -> TaylorModel:
    """factor * a, factor a scalar or an array broadcastable to a's batch shape."""
    factor = _as_float_array(factor, "scale")
    data = a.data * factor[..., None]
    # Each coefficient is one rounded product.
    err = rounding.single_op_error(np.abs(data).sum(axis=-1), data.shape[-1])
    lo, hi = rounding.interval_scale(factor, a.rem_lo, a.rem_hi)
    lo = -rounding.add_up(-lo, err)
    hi = rounding.add_up(hi, err)
    return _tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


def divide(a: TaylorModel, divisor: Any) -> TaylorModel:
    """a / divisor for a non-zero scalar or per-model array divisor."""
    divisor = _as_float_array(divisor, "divide")
    if np.any(divisor == 0.0):
        raise ZeroDivisionError("TaylorModel divided by zero")
    data = a.data / divisor[..., None]
    err = rounding.single_op_error(np.abs(data).sum(axis=-1), data.shape[-1])
    q1 = a.rem_lo / divisor
    q2 = a.rem_hi / divisor
    lo = -rounding.add_up(-rounding.down(np.minimum(q1, q2)), err)
    hi = rounding.add_up(rounding.up(np.maximum(q1, q2)), err)
    return _tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)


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
        Models (*batch, n_out). For a batched tm the result's data may be a transposed
        (non-contiguous) view: that is the layout the next affine map reads without a copy.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or tm.ndim < 1 or W.shape[1] != tm.shape[-1]:
        raise ValueError(f"affine: W {W.shape} does not fit models with batch shape {tm.shape}")
    n_in = W.shape[1]
    abs_w_t, w_pos_t, w_neg_t = _weight_parts(W)
    # y_o = sum_i W_oi x_i (+ b_o), on coefficients and symbols together.
    if tm.data.ndim == 2:
        data = W @ tm.data
    else:
        data = np.tensordot(tm.data, W, axes=([-2], [1])).swapaxes(-1, -2)
    # Magnitudes of all the dot products' terms, per output model.
    magnitude = np.abs(tm.data).sum(axis=-1)
    has_rem = _has_remainder(tm)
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
    return _tm_class()._unsafe(data, tm.n_coeffs, lo, hi, tm.basis, tm.degree)


# --------------------------------------------------------------------------- products


def tm_mul(a: TaylorModel, b: TaylorModel) -> TaylorModel:
    """a * b truncated to the basis order (see the module docstring for the rule)."""
    return multiply(a, b)


def square(a: TaylorModel) -> TaylorModel:
    """a * a, with the tighter enclosures of squares (I^2 >= 0, E^2 >= 0)."""
    return multiply(a, a)


def multiply(
    a: TaylorModel, b: TaylorModel, range_b: tuple[np.ndarray, np.ndarray] | None = None
) -> TaylorModel:
    """a * b (as :func:`tm_mul`); ``range_b`` = poly_range(b.coeffs) if already known."""
    _check_same_basis(a, b)
    same = a is b
    basis = a.basis
    ma, mb = a.n_coeffs, b.n_coeffs
    pa, pb = a.coeffs, b.coeffs
    table = basis.product_table(a.degree, b.degree)
    mo = basis.prefix_size(table.out_degree)
    poly = _poly_product(pa, pb, table, mo)

    # Per-degree magnitudes |pa|_d (sums of |coefficients| of degree d).
    mag_a = np.abs(pa) @ basis.degree_indicator[:ma, : a.degree + 1]
    mag_b = mag_a if same else np.abs(pb) @ basis.degree_indicator[:mb, : b.degree + 1]
    l1_a = mag_a.sum(axis=-1)
    l1_b = l1_a if same else mag_b.sum(axis=-1)
    n_ops = ma + mb + (a.degree + 1) * (b.degree + 1) + 8
    if a.degree + b.degree > basis.order:
        # r_k: truncated pairs of degrees (i, j), i + j > order, bounded by |pa|_i |pb|_j.
        grid = mag_a[..., :, None] * mag_b[..., None, :]
        symmetric = (grid * table.truncated_degrees).sum(axis=(-2, -1))
    else:
        symmetric = np.zeros(poly.shape[:-1])
    magnitude = l1_a * l1_b  # bounds the magnitudes of the kept products

    n_symbols = max(a.n_symbols, b.n_symbols)
    hi_extra = None
    if n_symbols:
        sa = pad_symbols(a, n_symbols)[..., ma:]
        sb = sa if same else pad_symbols(b, n_symbols)[..., mb:]
        ca0 = pa[..., 0:1]
        cb0 = pb[..., 0:1]
        # Symbols re-linearised at the constant terms: ca0 Eb + cb0 Ea.
        symbols = ca0 * sb + cb0 * sa
        sym_a = rounding.abs_sum_up(sa)
        sym_b = sym_a if same else rounding.abs_sum_up(sb)
        magnitude = magnitude + np.abs(ca0[..., 0]) * sym_b + np.abs(cb0[..., 0]) * sym_a
        # |pa - ca0| <= nonconstant magnitude of pa.
        nonconst_a = mag_a[..., 1:].sum(axis=-1)
        nonconst_b = nonconst_a if same else mag_b[..., 1:].sum(axis=-1)
        n_ops += n_symbols
        if same:
            # 2 (pa - ca0) Ea + Ea^2, with Ea^2 in [0, |sa|^2].
            symmetric = symmetric + 2.0 * nonconst_a * sym_a
            hi_extra = rounding.inflate_nonneg(sym_a * sym_a, n_ops)
        else:
            symmetric = symmetric + nonconst_a * sym_b + nonconst_b * sym_a + sym_a * sym_b
        data = np.concatenate([poly, symbols], axis=-1)
    else:
        sym_a = sym_b = 0.0
        data = poly

    err = rounding.accumulated_error(magnitude, max(table.max_terms, 2), mo + n_symbols + 1)
    radius = rounding.add_up(rounding.inflate_nonneg(symmetric, n_ops), err)
    lo = -radius
    hi = radius if hi_extra is None else rounding.add_up(radius, hi_extra)

    rem_a = _has_remainder(a)
    rem_b = rem_a if same else _has_remainder(b)
    if rem_a or rem_b:
        r_lo, r_hi = _remainder_products(a, b, pa, pb, sym_a, sym_b, same, rem_a, rem_b, range_b)
        lo = rounding.add_down(lo, r_lo)
        hi = rounding.add_up(hi, r_hi)
    return _tm_class()._unsafe(
        data, mo, np.minimum(lo, 0.0), np.maximum(hi, 0.0), basis, table.out_degree
    )


# Rows of the pair-product temporary per chunk (keeps it within the CPU cache).
_CHUNK_ELEMENTS = 1 << 16


def _poly_product(pa: np.ndarray, pb: np.ndarray, table: ProductTable, mo: int) -> np.ndarray:
    """Kept part of pa * pb: gather the monomial pairs, multiply, sum per product monomial."""
    batch = np.broadcast_shapes(pa.shape[:-1], pb.shape[:-1])
    if pa.shape[:-1] != batch:
        pa = np.broadcast_to(pa, batch + pa.shape[-1:])
    if pb.shape[:-1] != batch:
        pb = np.broadcast_to(pb, batch + pb.shape[-1:])
    flat_a = pa.reshape(-1, pa.shape[-1])
    flat_b = pb.reshape(-1, pb.shape[-1])
    n_rows = flat_a.shape[0]
    n_pairs = table.left.size
    chunk = max(1, _CHUNK_ELEMENTS // n_pairs)
    if n_rows <= chunk:
        products = flat_a[:, table.left] * flat_b[:, table.right]
        return np.add.reduceat(products, table.starts, axis=-1).reshape(batch + (mo,))
    out = np.empty((n_rows, mo))
    for start in range(0, n_rows, chunk):
        rows = slice(start, start + chunk)
        products = flat_a[rows, table.left] * flat_b[rows, table.right]
        out[rows] = np.add.reduceat(products, table.starts, axis=-1)
    return out.reshape(batch + (mo,))


def _range_with_symbols(
    coeffs: np.ndarray, basis, sym: np.ndarray | float, known=None
) -> tuple[np.ndarray, np.ndarray]:
    p_lo, p_hi = poly_range(coeffs, basis) if known is None else known
    return rounding.add_down(p_lo, -sym), rounding.add_up(p_hi, sym)


def _remainder_products(
    a: TaylorModel,
    b: TaylorModel,
    pa: np.ndarray,
    pb: np.ndarray,
    sym_a: np.ndarray | float,
    sym_b: np.ndarray | float,
    same: bool,
    rem_a: bool,
    rem_b: bool,
    range_b: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of (pa + Ea) Ib + (pb + Eb) Ia + Ia Ib (outward rounded)."""
    if same:
        # 2 (pa + Ea) Ia + Ia^2, with Ia^2 in [0, max(lo^2, hi^2)].
        ra_lo, ra_hi = _range_with_symbols(pa, a.basis, sym_a)
        x_lo, x_hi = rounding.interval_mul(ra_lo, ra_hi, a.rem_lo, a.rem_hi)
        rad = np.maximum(-a.rem_lo, a.rem_hi)
        lo = rounding.mul_down(2.0, x_lo)
        hi = rounding.add_up(rounding.mul_up(2.0, x_hi), rounding.mul_up(rad, rad))
        return lo, hi
    lo = hi = 0.0
    if rem_b:
        ra_lo, ra_hi = _range_with_symbols(pa, a.basis, sym_a)
        x_lo, x_hi = rounding.interval_mul(ra_lo, ra_hi, b.rem_lo, b.rem_hi)
        lo, hi = x_lo, x_hi
    if rem_a:
        rb_lo, rb_hi = _range_with_symbols(pb, b.basis, sym_b, range_b)
        y_lo, y_hi = rounding.interval_mul(rb_lo, rb_hi, a.rem_lo, a.rem_hi)
        lo, hi = rounding.add_down(lo, y_lo), rounding.add_up(hi, y_hi)
    if rem_a and rem_b:
        z_lo, z_hi = rounding.interval_mul(a.rem_lo, a.rem_hi, b.rem_lo, b.rem_hi)
        lo, hi = rounding.add_down(lo, z_lo), rounding.add_up(hi, z_hi)
    return lo, hi


# --------------------------------------------------------------------------- selection


def where(mask: Any, a: TaylorModel, b: TaylorModel) -> TaylorModel:
    """Per-model selection: a where mask, else b (exact). mask broadcasts to the batch shape."""
    a, b = align_all([a, b])
    mask = np.asarray(mask, dtype=bool)
    data = np.where(mask[..., None], a.data, b.data)
    lo = np.where(mask, a.rem_lo, b.rem_lo)
    hi = np.where(mask, a.rem_hi, b.rem_hi)
    return _tm_class()._unsafe(data, a.n_coeffs, lo, hi, a.basis, a.degree)
