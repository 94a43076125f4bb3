"""Truncated products of Taylor models (Makino and Berz 2003; the paper's Preliminaries),
with the symbolic remainder of POLAR-Express.

For a = pa + Ea + Ia and b = pb + Eb + Ib (E = symbols . eps, I = interval remainder)::

    a b = trunc_k(pa pb)                              polynomial
        + ca0 Eb + cb0 Ea                             linear in the symbols (kept)
        + (pa - ca0) Eb + (pb - cb0) Ea + Ea Eb       bounded, symmetric
        + r_k                                         truncated terms, bounded, symmetric
        + (pa + Ea) Ib + (pb + Eb) Ia + Ia Ib         interval products

Rounding errors of the coefficient computations enter the remainder through
:mod:`shield.reach.rounding`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.arithmetic import check_same_basis, has_remainder, pad_symbols, tm_class
from shield.reach.basis import ProductTable
from shield.reach.bounds import poly_range

if TYPE_CHECKING:
    from shield.reach.taylor_model import TaylorModel


def tm_mul(a: TaylorModel, b: TaylorModel) -> TaylorModel:
    """a * b truncated to the basis order (see the module docstring for the rule)."""
    return multiply(a, b)


def square(a: TaylorModel) -> TaylorModel:
    """a * a, with the tighter enclosures of squares (I^2 >= 0, E^2 >= 0)."""
    return multiply(a, a)


def multiply(
    a: TaylorModel, b: TaylorModel, range_b: tuple[np.ndarray, np.ndarray] | None = None
) -> TaylorModel:
    """a * b (as :func:`tm_mul`); ``range_b`` = poly_range(b.coeffs) if already known.

    All symmetric contributions (truncation, symbol cross terms, products with symmetric
    remainders, rounding) are summed as non-negative magnitudes and rounded up once.
    """
    check_same_basis(a, b)
    same = a is b
    basis = a.basis
    ma, mb = a.n_coeffs, b.n_coeffs
    pa, pb = a.coeffs, b.coeffs
    table = basis.product_table(a.degree, b.degree)
    mo = basis.prefix_size(table.out_degree)
    poly = _poly_product(pa, pb, table, mo)

    # Per-degree magnitudes |pa|_d (sums of |coefficients| of degree d); |pa|_0 = |ca0|.
    mag_a = np.abs(pa) @ basis.degree_indicator[:ma, : a.degree + 1]
    mag_b = mag_a if same else np.abs(pb) @ basis.degree_indicator[:mb, : b.degree + 1]
    # |pa - ca0| <= nonconst_a over the domain; |pa| <= l1_a.
    nonconst_a = mag_a[..., 1:].sum(axis=-1)
    nonconst_b = nonconst_a if same else mag_b[..., 1:].sum(axis=-1)
    l1_a = nonconst_a + mag_a[..., 0]
    l1_b = l1_a if same else nonconst_b + mag_b[..., 0]
    if a.degree + b.degree > basis.order:
        # r_k: truncated pairs of degrees (i, j), i + j > order, bounded by |pa|_i |pb|_j.
        grid = mag_a[..., :, None] * mag_b[..., None, :]
        total = (grid * table.truncated_degrees).sum(axis=(-2, -1))
    else:
        total = 0.0
    # Magnitude of all computed products (the rounding error is gamma times it).
    magnitude = l1_a * l1_b
    hi_extra = 0.0  # non-negative terms that only widen the upper end (squares)

    n_symbols = max(a.n_symbols, b.n_symbols)
    if n_symbols:
        sa = pad_symbols(a, n_symbols)[..., ma:]
        sb = sa if same else pad_symbols(b, n_symbols)[..., mb:]
        # Symbols re-linearised at the constant terms: ca0 Eb + cb0 Ea.
        symbols = pa[..., 0:1] * sb + pb[..., 0:1] * sa
        data = np.concatenate([poly, symbols], axis=-1)
        sym_a = np.abs(sa).sum(axis=-1)
        sym_b = sym_a if same else np.abs(sb).sum(axis=-1)
        magnitude = magnitude + mag_a[..., 0] * sym_b + mag_b[..., 0] * sym_a
        if same:
            # 2 (pa - ca0) Ea + Ea^2, with Ea^2 in [0, |sa|^2].
            total = total + 2.0 * nonconst_a * sym_a
            hi_extra = sym_a * sym_a
        else:
            total = total + nonconst_a * sym_b + nonconst_b * sym_a + sym_a * sym_b
    else:
        sym_a = sym_b = 0.0
        data = poly

    rem_a = has_remainder(a)
    rem_b = rem_a if same else has_remainder(b)
    interval_part = None
    if rem_a or rem_b:
        symmetric = _symmetric_remainder(a) and (same or _symmetric_remainder(b))
        if symmetric:
            # (pa + Ea) Ib + (pb + Eb) Ia + Ia Ib with Ia = [-Ra, Ra], |pa + Ea| <= Ma.
            max_a = _max_abs(pa, a, l1_a, sym_a, None)
            r_a = a.rem_hi
            if same:
                total = total + 2.0 * max_a * r_a
                hi_extra = hi_extra + r_a * r_a
            else:
                max_b = _max_abs(pb, b, l1_b, sym_b, range_b)
                r_b = b.rem_hi
                total = total + max_a * r_b + max_b * r_a + r_a * r_b
        else:
            interval_part = _remainder_products(
                a,
                b,
                pa,
                pb,
                rounding.inflate_nonneg(sym_a, n_symbols),
                rounding.inflate_nonneg(sym_b, n_symbols),
                same,
                rem_a,
                rem_b,
                range_b,
            )

    n_terms = max(table.max_terms, 2)
    n_summed = mo + n_symbols + 1
    total = total + rounding.gamma(n_terms + 1) * magnitude
    # Every term above is a sum / product of non-negative floats with at most n_ops roundings.
    n_ops = 2 * (n_terms + n_summed + 4) + ma + mb + n_symbols + (a.degree + 1) * (b.degree + 1)
    n_underflow = (n_terms + 1) * (n_summed + 1) + n_ops
    radius = rounding.inflate_nonneg(total, n_ops, n_underflow)
    lo = -radius
    hi = radius
    if not isinstance(hi_extra, float):
        # Squares widen only the upper end: [-R, R + e]. Re-centre to keep the remainder
        # symmetric (later products then take the cheaper symmetric path): c0 += s with
        # s >= e / 2, remainder [-(R + s + d), R + s + d], d the rounding error of c0 + s.
        shift = rounding.up(0.5 * rounding.inflate_nonneg(hi_extra, n_ops))
        data[..., 0] += shift
        shift_err = rounding.single_op_error(np.abs(data[..., 0]), 1)
        hi = rounding.sum_up(radius, shift, shift_err)
        lo = -hi
    if interval_part is not None:
        lo = rounding.add_down(lo, interval_part[0])
        hi = rounding.add_up(hi, interval_part[1])
    return tm_class()._unsafe(
        data, mo, np.minimum(lo, 0.0), np.maximum(hi, 0.0), basis, table.out_degree
    )


def _symmetric_remainder(tm: TaylorModel) -> bool:
    return bool((tm.rem_lo == -tm.rem_hi).all())


def _max_abs(
    coeffs: np.ndarray,
    tm: TaylorModel,
    l1: np.ndarray,
    sym: np.ndarray | float,
    known_range: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """Bound of |p + E| over the domain: the L1 norm is exact for degree <= 1, else the
    (tighter) interval range with the even-power refinement."""
    if tm.degree <= 1:
        return l1 + sym
    p_lo, p_hi = poly_range(coeffs, tm.basis) if known_range is None else known_range
    return np.maximum(-p_lo, p_hi) + sym


# Elements of the pair-product temporary per chunk (keeps it within the CPU cache).
_CHUNK_ELEMENTS = 1 << 18
# Up to this many result coefficients in all, one gather of every pair is cheapest.
_ONE_GATHER_ELEMENTS = 1024
# From this many models on, the product gathers from coefficient-major (transposed) copies.
_TRANSPOSED_FROM_ROWS = 512


def _poly_product(pa: np.ndarray, pb: np.ndarray, table: ProductTable, mo: int) -> np.ndarray:
    """Kept part of pa * pb: gather the monomial pairs per product monomial, multiply, sum.

    c_m = sum_k pa[left[m, k]] pb[right[m, k]] mask[m, k] (padded slots are exact zeros).
    """
    batch = pa.shape[:-1]
    if pb.shape[:-1] != batch:
        batch = np.broadcast_shapes(pa.shape[:-1], pb.shape[:-1])
        pa = np.broadcast_to(pa, batch + pa.shape[-1:])
        pb = np.broadcast_to(pb, batch + pb.shape[-1:])
    flat_a = pa.reshape(-1, pa.shape[-1])
    flat_b = pb.reshape(-1, pb.shape[-1])
    n_rows = flat_a.shape[0]
    if n_rows * mo <= _ONE_GATHER_ELEMENTS:
        # Few models: one gather of every pair (fewest numpy calls).
        products = flat_a[:, table.left] * flat_b[:, table.right]
        products *= table.mask
        return products.sum(axis=-1).reshape(batch + (mo,))
    if n_rows < _TRANSPOSED_FROM_ROWS:
        # One slot of the pair table at a time: c += a[:, left_k] * b[:, right_k] (* mask_k),
        # whole (N, mo) arrays per step instead of a reduction over a tiny axis.
        out = flat_a[:, table.left[:, 0]] * flat_b[:, table.right[:, 0]]
        for k in range(1, table.max_terms):
            term = flat_a[:, table.left[:, k]] * flat_b[:, table.right[:, k]]
            if table.partial[k]:
                term *= table.mask[:, k]
            out += term
        return out.reshape(batch + (mo,))
    # Many rows: gather whole contiguous rows of the transposed (coefficient-major) arrays.
    a_t = np.ascontiguousarray(flat_a.T)
    b_t = np.ascontiguousarray(flat_b.T)
    mask = table.mask[..., None]
    out = np.empty((n_rows, mo))
    chunk = max(1, _CHUNK_ELEMENTS // table.mask.size)
    for start in range(0, n_rows, chunk):
        cols = slice(start, start + chunk)
        products = a_t[table.left, cols] * b_t[table.right, cols]
        products *= mask
        out[cols] = products.sum(axis=1).T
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
