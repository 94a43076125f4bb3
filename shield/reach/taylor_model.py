"""The TaylorModel container: many Taylor models at once over the domain [-1, 1]^n.

Value of one model (contract section 2)::

    p(t) + symbols . eps + [rem_lo, rem_hi],   t in [-1, 1]^n_vars,  eps in [-1, 1]^S

Storage: one float64 array ``data`` of shape (*batch, n_coeffs + S): the first ``n_coeffs``
entries are the polynomial coefficients over the basis prefix of degree ``degree`` (graded
order, so ``n_coeffs = basis.prefix_size(degree)``), the rest the symbol coefficients. Keeping
both in one array lets an affine map act on them with ONE matmul. ``coeffs`` and ``symbols``
are views of it.

Symbols are identified by their column index within a batch row: eps_j of box b is shared by
every model of row b (rows = all batch axes but the last, the model axis). A model with fewer
symbols than another is treated as having zero coefficients on the missing (trailing) ones,
so symbols must only ever be appended (:func:`shield.reach.symbolic.symbolize` does that).

Invariants (checked by the public constructor, not by :meth:`TaylorModel._unsafe`): finite
numbers, consistent shapes, ``rem_lo <= 0 <= rem_hi``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

import shield.reach.arithmetic as _arith
import shield.reach.products as _products
from shield.reach import rounding
from shield.reach.basis import MonomialBasis


class TaylorModelError(ValueError):
    """A Taylor model was built from invalid numbers or shapes."""


class TaylorModel:
    """A batch of Taylor models sharing one monomial basis (see the module docstring).

    Attributes:
        data: float64 (*batch, n_coeffs + n_symbols) coefficients, then symbol coefficients.
        rem_lo, rem_hi: float64 (*batch) interval remainder, rem_lo <= 0 <= rem_hi.
        basis: the MonomialBasis.
        degree: polynomial degree in use (<= basis.order); n_coeffs = basis.prefix_size(degree).
    """

    __slots__ = ("data", "rem_lo", "rem_hi", "basis", "degree", "n_coeffs", "__weakref__")
    __array_priority__ = 1000.0  # numpy defers `array * tm` to TaylorModel.__rmul__
    __array_ufunc__ = None  # and never turns a model into an object array (np.sin(tm) fails)

    def __init__(
        self,
        coeffs: Any,
        symbols: Any = None,
        rem_lo: Any = 0.0,
        rem_hi: Any = 0.0,
        basis: MonomialBasis | None = None,
    ) -> None:
        """Checked constructor.

        Args:
            coeffs: (*batch, m) polynomial coefficients; m must be a prefix size of the basis
                (the coefficients of all monomials of degree <= d, for some d).
            symbols: (*batch, S) symbol coefficients, or None for S = 0.
            rem_lo, rem_hi: remainder interval, broadcastable to (*batch).
            basis: the MonomialBasis (required).
        """
        if not isinstance(basis, MonomialBasis):
            raise TaylorModelError("TaylorModel: basis must be a MonomialBasis")
        coeffs = np.asarray(coeffs, dtype=np.float64)
        if coeffs.ndim < 1:
            raise TaylorModelError("TaylorModel: coeffs must have shape (*batch, m)")
        batch = coeffs.shape[:-1]
        degree = _degree_for_prefix(basis, coeffs.shape[-1])
        if symbols is None:
            symbols = np.zeros(batch + (0,))
        symbols = np.asarray(symbols, dtype=np.float64)
        if symbols.ndim < 1 or symbols.shape[:-1] != batch:
            raise TaylorModelError(
                f"TaylorModel: symbols shape {symbols.shape} does not match batch shape {batch}"
            )
        try:
            lo = np.array(np.broadcast_to(np.asarray(rem_lo, dtype=np.float64), batch))
            hi = np.array(np.broadcast_to(np.asarray(rem_hi, dtype=np.float64), batch))
        except ValueError as exc:
            raise TaylorModelError(
                f"TaylorModel: remainder shape does not broadcast to batch shape {batch}"
            ) from exc
        for name, arr in (("coeffs", coeffs), ("symbols", symbols), ("rem_lo", lo), ("rem_hi", hi)):
            if not np.all(np.isfinite(arr)):
                raise TaylorModelError(f"TaylorModel: {name} contains non-finite numbers")
        if np.any(lo > 0.0) or np.any(hi < 0.0):
            raise TaylorModelError(
                "TaylorModel: remainder must contain zero (rem_lo <= 0 <= rem_hi)"
            )
        self.data = np.concatenate([coeffs, symbols], axis=-1)
        self.rem_lo = lo
        self.rem_hi = hi
        self.basis = basis
        self.degree = degree
        self.n_coeffs = coeffs.shape[-1]

    @classmethod
    def _unsafe(
        cls,
        data: np.ndarray,
        n_coeffs: int,
        rem_lo: np.ndarray,
        rem_hi: np.ndarray,
        basis: MonomialBasis,
        degree: int,
    ) -> TaylorModel:
        """Fast internal constructor: NO checks. ``data`` must already be (*batch, n_coeffs+S)
        float64, ``rem_lo``/``rem_hi`` (*batch) float64, n_coeffs = basis.prefix_size(degree)."""
        tm = object.__new__(cls)
        tm.data = data
        tm.rem_lo = rem_lo
        tm.rem_hi = rem_hi
        tm.basis = basis
        tm.degree = degree
        tm.n_coeffs = n_coeffs
        return tm

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_box(cls, lo: Any, hi: Any, order: int, n_vars: int | None = None) -> TaylorModel:
        """Models of the box [lo, hi]: model i is ``mid_i + rad_i * t_i``.

        Args:
            lo, hi: (*batch, n) box corners (finite, lo <= hi).
            order: basis order (maximum total degree).
            n_vars: number of domain variables (default n); extra variables (e.g. time) are
                unused by the box's models.
        Returns:
            TaylorModel of batch shape (*batch, n), degree 1, zero remainder, no symbols.
        """
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if lo.shape != hi.shape or lo.ndim < 1:
            raise TaylorModelError(
                f"from_box: lo {lo.shape} and hi {hi.shape} must have the same shape (*batch, n)"
            )
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise TaylorModelError("from_box: box corners must be finite")
        if np.any(lo > hi):
            bad = np.argwhere(lo > hi)[0]
            raise TaylorModelError(f"from_box: lo > hi at index {tuple(int(i) for i in bad)}")
        n = lo.shape[-1]
        n_vars = n if n_vars is None else int(n_vars)
        if n_vars < n:
            raise TaylorModelError(f"from_box: n_vars={n_vars} is less than the box dimension {n}")
        basis = MonomialBasis.get(n_vars, order)
        mid = 0.5 * (lo + hi)
        # The model's range [mid - rad, mid + rad] must contain [lo, hi] despite rounding.
        rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
        n_coeffs = 1 + n_vars
        data = np.zeros(lo.shape + (n_coeffs,))
        data[..., 0] = mid
        idx = np.arange(n)
        data[..., idx, 1 + idx] = rad
        zeros = np.zeros(lo.shape)
        return cls._unsafe(data, n_coeffs, zeros, zeros.copy(), basis, 1)

    @classmethod
    def constant(cls, values: Any, basis: MonomialBasis, n_symbols: int = 0) -> TaylorModel:
        """Constant models (degree 0) with the given values (*batch) and S zero symbols."""
        values = np.asarray(values, dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise TaylorModelError("constant: values must be finite")
        data = np.zeros(values.shape + (1 + int(n_symbols),))
        data[..., 0] = values
        zeros = np.zeros(values.shape)
        return cls._unsafe(data, 1, zeros, zeros.copy(), basis, 0)

    # ----------------------------------------------------------------- views
    @property
    def coeffs(self) -> np.ndarray:
        """(*batch, n_coeffs) polynomial coefficients over the degree-``degree`` prefix."""
        return self.data[..., : self.n_coeffs]

    @property
    def symbols(self) -> np.ndarray:
        """(*batch, S) symbol coefficients."""
        return self.data[..., self.n_coeffs :]

    @property
    def n_symbols(self) -> int:
        return self.data.shape[-1] - self.n_coeffs

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape."""
        return self.data.shape[:-1]

    @property
    def ndim(self) -> int:
        return self.data.ndim - 1

    def __len__(self) -> int:
        if self.ndim == 0:
            raise TypeError("len() of an unbatched TaylorModel")
        return self.data.shape[0]

    def full_coeffs(self) -> np.ndarray:
        """(*batch, basis.size) coefficients padded with zeros to the whole basis."""
        out = np.zeros(self.shape + (self.basis.size,))
        out[..., : self.n_coeffs] = self.coeffs
        return out

    def linear_part(self) -> np.ndarray:
        """(*batch, n_vars) coefficients of the linear monomials (zeros for degree 0)."""
        if self.degree == 0:
            return np.zeros(self.shape + (self.basis.n_vars,))
        return self.data[..., 1 : 1 + self.basis.n_vars]

    def copy(self) -> TaylorModel:
        return TaylorModel._unsafe(
            self.data.copy(),
            self.n_coeffs,
            self.rem_lo.copy(),
            self.rem_hi.copy(),
            self.basis,
            self.degree,
        )

    def __getitem__(self, index: Any) -> TaylorModel:
        """Index along the batch axes (numpy semantics); the coefficient axis is kept."""
        if not isinstance(index, tuple):
            index = (index,)
        data = self.data[index + (slice(None),)]
        return TaylorModel._unsafe(
            data,
            self.n_coeffs,
            np.asarray(self.rem_lo[index]),
            np.asarray(self.rem_hi[index]),
            self.basis,
            self.degree,
        )

    def __repr__(self) -> str:
        return (
            f"TaylorModel(batch={self.shape}, n_vars={self.basis.n_vars}, "
            f"order={self.basis.order}, degree={self.degree}, symbols={self.n_symbols})"
        )

    # ----------------------------------------------------------------- operators
    def __add__(self, other: Any) -> TaylorModel:
        return _arith.add(self, other)

    __radd__ = __add__

    def __sub__(self, other: Any) -> TaylorModel:
        return _arith.sub(self, other)

    def __rsub__(self, other: Any) -> TaylorModel:
        return _arith.add(_arith.neg(self), other)

    def __neg__(self) -> TaylorModel:
        return _arith.neg(self)

    def __pos__(self) -> TaylorModel:
        return self

    def __mul__(self, other: Any) -> TaylorModel:
        if isinstance(other, TaylorModel):
            return _products.tm_mul(self, other)
        return _arith.scale(self, other)

    __rmul__ = __mul__

    def __truediv__(self, other: Any) -> TaylorModel:
        if isinstance(other, TaylorModel):
            from shield.reach.elementary import reciprocal

            return _products.tm_mul(self, reciprocal(other))
        return _arith.divide(self, other)

    def __rtruediv__(self, other: Any) -> TaylorModel:
        from shield.reach.elementary import reciprocal

        return _arith.scale(reciprocal(self), other)

    def __pow__(self, k: int) -> TaylorModel:
        from shield.reach.elementary import power

        return power(self, k)


def _degree_for_prefix(basis: MonomialBasis, m: int) -> int:
    for degree in range(basis.order + 1):
        if basis.prefix_size(degree) == m:
            return degree
    raise TaylorModelError(
        f"TaylorModel: {m} coefficients is not a degree prefix of the basis "
        f"(n_vars={basis.n_vars}, order={basis.order}; sizes "
        f"{[basis.prefix_size(d) for d in range(basis.order + 1)]})"
    )


def stack(models: Sequence[TaylorModel], axis: int = 0) -> TaylorModel:
    """Stack models along a new batch axis (numpy semantics, axis over the batch axes)."""
    aligned = _arith.align_all(models)
    ndim = aligned[0].ndim
    data_axis = axis if axis >= 0 else axis - 1
    if not -(ndim + 1) <= axis <= ndim:
        raise ValueError(f"stack: axis {axis} out of range for batch ndim {ndim}")
    first = aligned[0]
    return TaylorModel._unsafe(
        np.stack([m.data for m in aligned], axis=data_axis),
        first.n_coeffs,
        np.stack([m.rem_lo for m in aligned], axis=axis),
        np.stack([m.rem_hi for m in aligned], axis=axis),
        first.basis,
        first.degree,
    )


def concatenate(models: Sequence[TaylorModel], axis: int = -1) -> TaylorModel:
    """Concatenate models along an existing batch axis (default: the model axis)."""
    aligned = _arith.align_all(models)
    ndim = aligned[0].ndim
    if ndim == 0:
        raise ValueError("concatenate: models have no batch axis")
    data_axis = axis if axis >= 0 else axis - 1
    first = aligned[0]
    return TaylorModel._unsafe(
        np.concatenate([m.data for m in aligned], axis=data_axis),
        first.n_coeffs,
        np.concatenate([m.rem_lo for m in aligned], axis=axis),
        np.concatenate([m.rem_hi for m in aligned], axis=axis),
        first.basis,
        first.degree,
    )
