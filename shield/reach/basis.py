"""Monomial basis of total degree <= order over n variables, in graded order.

Index 0 is the constant monomial, then the n linear monomials in variable order, then the
degree-2 monomials, and so on; within one degree, monomials are in descending lexicographic
order of their exponents (x0^2, x0 x1, ..., x1^2, ...). Because the order is graded, the
monomials of degree <= d are a prefix of the basis of length ``size(d)``: a Taylor model of
degree d stores only that prefix.

Tables for truncated multiplication (which pairs of monomials are kept, and where they land)
are built once per (degree_a, degree_b) and cached on the basis.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property
from math import comb
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class ProductTable:
    """How to multiply a degree-``da`` by a degree-``db`` coefficient prefix.

    Result coefficient m is ``sum_k a[left[m, k]] * b[right[m, k]] * mask[m, k]``: the kept
    pairs of monomials (total degree <= the basis order) whose product is monomial m, padded
    to ``max_terms`` columns with mask 0 (exact zeros).

    Attributes:
        left, right: (size(out_degree), max_terms) int indices into the two prefixes.
        mask: (size(out_degree), max_terms) 0/1 float (slot 0 is always 1).
        partial: (max_terms,) bool, True for the slots where some mask entries are 0.
        out_degree: degree of the truncated product.
        max_terms: the largest number of pairs landing on one result coefficient.
        truncated_degrees: (da+1, db+1) 0/1 float mask of degree pairs (i, j) with
            i + j > order (their products are truncated into the remainder).
    """

    left: np.ndarray
    right: np.ndarray
    mask: np.ndarray
    partial: np.ndarray
    out_degree: int
    max_terms: int
    truncated_degrees: np.ndarray


@dataclass(eq=False)
class MonomialBasis:
    """Monomials of total degree <= ``order`` in ``n_vars`` variables (graded order).

    Use :meth:`get` to obtain the cached instance for (n_vars, order).

    Attributes:
        n_vars: number of variables (each ranges over [-1, 1]).
        order: the maximum total degree.
        exponents: (M, n_vars) int array, graded order, row 0 the constant monomial.
    """

    n_vars: int
    order: int
    exponents: np.ndarray = field(repr=False)
    _products: dict[tuple[int, int], ProductTable] = field(default_factory=dict, repr=False)

    _cache: ClassVar[dict[tuple[int, int], MonomialBasis]] = {}

    @classmethod
    def get(cls, n_vars: int, order: int) -> MonomialBasis:
        """Return the cached basis for ``n_vars`` variables and total degree <= ``order``."""
        key = (int(n_vars), int(order))
        basis = cls._cache.get(key)
        if basis is None:
            if key[0] < 1 or key[1] < 1:
                raise ValueError(f"MonomialBasis needs n_vars >= 1 and order >= 1, got {key}")
            basis = cls(key[0], key[1], _graded_exponents(key[0], key[1]))
            cls._cache[key] = basis
        return basis

    def __hash__(self) -> int:
        return hash((self.n_vars, self.order))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, MonomialBasis)
            and self.n_vars == other.n_vars
            and self.order == other.order
        )

    @property
    def size(self) -> int:
        """Number of monomials M of the whole basis."""
        return self.exponents.shape[0]

    def prefix_size(self, degree: int) -> int:
        """Number of monomials of total degree <= ``degree`` (C(n + d, d))."""
        return comb(self.n_vars + degree, degree)

    @cached_property
    def degrees(self) -> np.ndarray:
        """(M,) total degree of every monomial."""
        return self.exponents.sum(axis=1)

    @cached_property
    def even_mask(self) -> np.ndarray:
        """(M,) bool: non-constant monomials whose exponents are all even (range [0, 1])."""
        even = np.all(self.exponents % 2 == 0, axis=1)
        even[0] = False
        return even

    @cached_property
    def degree_indicator(self) -> np.ndarray:
        """(M, order+1) 0/1 float: column d marks the monomials of degree d."""
        ind = np.zeros((self.size, self.order + 1))
        ind[np.arange(self.size), self.degrees] = 1.0
        return ind

    @cached_property
    def index_of(self) -> dict[tuple[int, ...], int]:
        """Map from an exponent tuple to its basis index."""
        return {tuple(int(e) for e in row): i for i, row in enumerate(self.exponents)}

    def product_table(self, degree_a: int, degree_b: int) -> ProductTable:
        """The (cached) table for multiplying a degree-``degree_a`` by a degree-``degree_b``
        prefix, truncated to the basis order."""
        key = (degree_a, degree_b)
        table = self._products.get(key)
        if table is None:
            table = self._build_product_table(degree_a, degree_b)
            self._products[key] = table
        return table

    def _build_product_table(self, da: int, db: int) -> ProductTable:
        out_degree = min(da + db, self.order)
        ma, mb, mo = self.prefix_size(da), self.prefix_size(db), self.prefix_size(out_degree)
        deg = self.degrees
        ia, ib = np.meshgrid(np.arange(ma), np.arange(mb), indexing="ij")
        ia, ib = ia.ravel(), ib.ravel()
        keep = deg[ia] + deg[ib] <= self.order
        ia, ib = ia[keep], ib[keep]
        index_of = self.index_of
        target = np.array(
            [
                index_of[tuple(int(e) for e in row)]
                for row in self.exponents[ia] + self.exponents[ib]
            ],
            dtype=np.intp,
        )
        counts = np.bincount(target, minlength=mo)
        if np.any(counts == 0):  # cannot happen: every monomial splits into two factors
            raise AssertionError("product table: a monomial without a factor pair")
        width = int(counts.max())
        left = np.zeros((mo, width), dtype=np.intp)
        right = np.zeros((mo, width), dtype=np.intp)
        mask = np.zeros((mo, width))
        slot = np.zeros(mo, dtype=np.intp)
        for i, j, m in zip(ia, ib, target, strict=True):
            left[m, slot[m]] = i
            right[m, slot[m]] = j
            mask[m, slot[m]] = 1.0
            slot[m] += 1
        da_idx, db_idx = np.meshgrid(np.arange(da + 1), np.arange(db + 1), indexing="ij")
        return ProductTable(
            left=left,
            right=right,
            mask=mask,
            partial=np.any(mask == 0.0, axis=0),
            out_degree=out_degree,
            max_terms=width,
            truncated_degrees=(da_idx + db_idx > self.order).astype(np.float64),
        )


def _graded_exponents(n_vars: int, order: int) -> np.ndarray:
    rows: list[tuple[int, ...]] = []
    for degree in range(order + 1):
        # combinations_with_replacement over variables yields descending-lex exponent order.
        for combo in itertools.combinations_with_replacement(range(n_vars), degree):
            exps = [0] * n_vars
            for var in combo:
                exps[var] += 1
            rows.append(tuple(exps))
    exponents = np.array(rows, dtype=np.int64).reshape(len(rows), n_vars)
    exponents.setflags(write=False)
    return exponents
