"""One level of a traced right-hand side (compiled_rhs.py), fused into a few wide numpy ops.

A level's k nodes (ordered by kind: products first, then sin/cos, signed squares, |.|,
sign) read argument forms A (computed by one matrix product, `Combination`): rows 0..k-1
the nodes' (left) arguments, rows k.. the products' right arguments. Every node's result is

    value + s1 (L - cL) + s2 (R - cR) + [-extra - err, extra + err]

(s2 = 0 but for products), so the wide work (generators: s1 gL + s2 gR, their magnitudes,
the radius) is ONE pass over all nodes, and only the per-node scalars (value, s1, s2,
extra) are computed per kind, on (k_kind, B) arrays. Centres and generators are exactly
those of shield.reach.affine_form's multiply / sin_cos / signed_square / absolute / sign, and
the remainders are the same bound terms; but where affine_form rounds each partial sum
outward, here every remainder (and radius, magnitude) is ONE non-negative expression of
upper bounds inflated once by rounding.inflate_nonneg for its own roundings (at most the
stated number along any path), which costs one call instead of several and differs from the
per-operation bound only at the 1e-15 relative level (tests/test_runtime_fast_levels.py):
- product a b: value ca cb, s1 = cb, s2 = ca, extra (|La| + ra)(|Lb| + rb) bounded by
  rho_a rho_b + ra |cb| + rb |ca|; coefficient error accumulated_error(|ca| rho_b +
  |cb| rho_a + |c|, 2 terms);
- linearised f(m) + f'(m) (x - m) + R (sin, cos, signed square, abs): extra =
  |slope| r + rest + value_err + slope_err rho; coefficient error single_op_error(|value| +
  sum |g|) (one rounded product per generator);
- sign: value +-1 or 0 with radius 1, no generators, exact.

Layout: node forms G (N, B, W + 1) (column 0 the centre, then the W generators) and RM
(N, 2, B) (remainder r, then the magnitude mag >= |c| + sum |g| + r, which bounds the
rounding of later combinations).

Fewer numpy calls (decision latency, issue 7), with the same bounds up to rounding terms:
- a combination's remainder |A| r + (|A| mag + |const|) factor + |E| mag + const_err is ONE
  matrix product of a matrix fixed per generator count (the factors multiplied in once at
  trace time, rounded upward; exact zeros kept zero) with the nodes' (r, mag) pairs, plus
  a constant, inflated once;
- sums of magnitudes over the generator axis are matrix-vector products (abs_total), whose
  summation order, like any, is covered by the inflation that follows each of them;
- a product's magnitude needs no pass over its generators: sum |g| <= (1 + U)^2 (|cb|
  rho_a + |ca| rho_b) + W ETA, which the coefficient-error term already computes;
- the wide passes run over whole contiguous rows (centre column included, then the centre
  overwritten; abs_tail_total): the same operations on every generator, so the same
  numbers, ~2x faster than over the strided generator columns (the jets -15-20 %).

Compiled kernels (decision latency, issue 7): when numba is installed (a dependency) and
ROVSHIELD_NUMPY_LEVELS is not "1", Level.evaluate and Combination.apply run as one numba call
each (level_kernels.py: the same elementwise expressions, the combinations over their
non-zero terms, every sum in index order, covered by the same inflate_nonneg counts as
BLAS's order is); evaluate_numpy / apply_numpy are the numpy path (the reference of
tests/test_runtime_lat3_kernels.py). The linearised kinds' numpy functions are in
linearised_kinds.py.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.runtime.linearised_kinds import LINEARISED

KINDS = ("mul", "trig", "ss", "abs", "sign")


def _load_kernels():
    """level_kernels (numba) unless ROVSHIELD_NUMPY_LEVELS=1 or numba is missing: then the
    numpy path (the same bounds, a few dozen numpy calls per level)."""
    import os

    if os.environ.get("ROVSHIELD_NUMPY_LEVELS") == "1":
        return None
    try:
        from shield.runtime import level_kernels
    except ImportError:  # numba not installed: numpy path
        return None
    return level_kernels


_KERNELS: Any = False  # False: not looked up yet (numba is imported on first use)


def kernels():
    """The kernel module in use (None: the numpy path), loaded on first call."""
    global _KERNELS
    if _KERNELS is False:
        _KERNELS = _load_kernels()
    return _KERNELS


@cache
def _ones(width: int) -> np.ndarray:
    ones = np.ones(width)
    ones.flags.writeable = False
    return ones


def abs_total(x: np.ndarray) -> np.ndarray:
    """sum |x| over the last axis as ONE matrix-vector product (several times faster than
    .sum(axis=-1) on short rows). Its rounding, like any order of the sum (rounding's
    model), is covered by the inflate_nonneg that every caller applies."""
    width = x.shape[-1]
    return (np.abs(x).reshape(-1, width) @ _ones(width)).reshape(x.shape[:-1])


def abs_tail_total(full: np.ndarray) -> np.ndarray:
    """abs_total(full[..., 1:]) (the generators of forms laid out centre first): |.| over the
    whole contiguous rows (about twice as fast as over the strided generator columns), then
    the same matrix-vector product on the generator columns (a strided view, no copy)."""
    width = full.shape[-1] - 1
    magnitude = np.abs(full)[..., 1:]
    return (magnitude.reshape(-1, width) @ _ones(width)).reshape(full.shape[:-1])


def abs_sum_up(x: np.ndarray) -> np.ndarray:
    """Upper bound of sum |x| over the last axis: rounding.abs_sum_up's bound (any order of
    the sum is covered), computed by abs_total."""
    return rounding.inflate_nonneg(abs_total(x), x.shape[-1])


class Combination:
    """Rows of affine combinations sum_j coeff_ij node_j + const_i over the nodes in `used`
    (dense over those), with the trace-time coefficient errors (see compiled_rhs._Lin)."""

    def __init__(self, coeff: np.ndarray, error: np.ndarray, const, const_err) -> None:
        used_mask = (coeff != 0) | (error != 0)
        self.terms = int(max(1, used_mask.sum(axis=1).max(initial=0) + 1))
        self.used = np.nonzero(used_mask.any(axis=0))[0]
        contiguous = self.used.size and self.used[-1] - self.used[0] + 1 == self.used.size
        # a contiguous run of nodes is read as a slice (a view: no gather)
        self.take = slice(int(self.used[0]), int(self.used[-1]) + 1) if contiguous else self.used
        self.coeff = np.ascontiguousarray(coeff[:, self.used])
        self.abs_coeff = np.abs(self.coeff)
        self.error = np.ascontiguousarray(error[:, self.used])
        self.has_error = bool(np.any(self.error))
        self.const = np.asarray(const, dtype=float)[:, None]
        self.const_err = np.asarray(const_err, dtype=float)[:, None]
        self.abs_const = np.abs(self.const)
        self.has_const = bool(np.any(self.const != 0) or np.any(self.const_err != 0))
        self._matrices: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._kernel_args: dict[int, tuple] = {}

    def _remainder_matrix(self, width1: int) -> tuple[np.ndarray, np.ndarray]:
        """(M (rows, 2 used), const (rows, 1)) such that M @ RM[used] (r and mag interleaved,
        as RM's (used, 2, B) layout reshapes) + const is, before its own rounding, an upper
        bound of the rows' remainder: |A| r + (|A| mag + |const|) factor + underflow + |E| mag
        + const_err (apply()'s expression, with the constant factors multiplied in once,
        rounded upward)."""
        cached = self._matrices.get(width1)
        if cached is None:
            factor, underflow = _accumulated_factor(self.terms, width1)
            mag = rounding.add_up(rounding.mul_up(self.abs_coeff, factor), self.error)
            # exact zeros stay zero (an upward-rounded 0 is a subnormal: slow in BLAS)
            mag[(self.abs_coeff == 0) & (self.error == 0)] = 0.0
            matrix = np.empty((self.coeff.shape[0], 2 * self.used.size))
            matrix[:, 0::2], matrix[:, 1::2] = self.abs_coeff, mag
            const = rounding.sum_up(rounding.mul_up(self.abs_const, factor), self.const_err,
                                    underflow)  # fmt: skip
            cached = self._matrices[width1] = (matrix, np.asarray(const))
        return cached

    def apply(self, G: np.ndarray, RM: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(forms (K, B, W + 1), remainders (K, B)) of the rows from the nodes' G and RM
        (the compiled kernel when available: level_kernels.py, the same bounds)."""
        if kernels() is not None:
            return self.apply_kernel(G, RM)
        return self.apply_numpy(G, RM)

    def apply_kernel(self, G: np.ndarray, RM: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """apply() by level_kernels.combination_kernel (one compiled call over the non-zero
        terms of the same matrices)."""
        width1 = G.shape[-1]
        args = self._kernel_args.get(width1)
        if args is None:
            matrix, const = self._remainder_matrix(width1)
            rows = self.coeff.shape[0]
            terms = (self.coeff != 0) | (self.error != 0)
            row_of, col_of = np.nonzero(terms)  # row-major: CSR order
            indptr = np.zeros(rows + 1, dtype=np.int64)
            indptr[1:] = np.cumsum(terms.sum(axis=1))
            args = self._kernel_args[width1] = (
                indptr, self.used[col_of].astype(np.int64),
                np.ascontiguousarray(self.coeff[row_of, col_of]),
                np.ascontiguousarray(matrix[row_of, 2 * col_of]),
                np.ascontiguousarray(matrix[row_of, 2 * col_of + 1]),
                np.ascontiguousarray(self.const[:, 0]), self.has_const,
                np.ascontiguousarray(np.broadcast_to(const, (rows, 1))[:, 0]),
                rounding._inflation_factor(2 * self.terms + 4),
                float(6 * self.terms + 4 + 1) * rounding.ETA,
            )  # fmt: skip
        return kernels().combination_kernel(G, RM, *args)

    def apply_numpy(self, G: np.ndarray, RM: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """apply() in numpy (the reference the kernel is tested against)."""
        _, batch, width1 = G.shape
        used = self.take
        n_used, rows = self.used.size, self.coeff.shape[0]
        forms = (self.coeff @ G[used].reshape(n_used, batch * width1)).reshape(rows, batch, width1)
        if self.has_const:
            forms[..., 0] += self.const
        # the rows' own remainders |A| r, the trace-time constant errors, the rounding of the
        # products and sums (accumulated_error's bound: |A| mag bounds every term's magnitude)
        # and the coefficient errors |E| mag: ONE matrix product of non-negative terms (the
        # factors folded into the matrix, rounded up) plus a constant, inflated once for its
        # own rounding (a dot product with at most 2 (terms - 1) non-zero terms, whose zero terms
        # add exactly, and one sum: at most 2 terms + 2
        # roundings along a path; counted generously)
        matrix, const = self._remainder_matrix(width1)
        total = matrix @ RM[used].reshape(2 * n_used, batch)
        total += const
        return forms, rounding.inflate_nonneg(total, 2 * self.terms + 4, 6 * self.terms + 4)


@cache
def _accumulated_factor(n_terms: int, n_summed: int) -> tuple[float, float]:
    """(factor, underflow) of rounding.accumulated_error(., n_terms, n_summed)."""
    factor = rounding.gamma(n_terms + 1) * (1.0 + 2.0 * rounding.gamma(n_terms + n_summed + 2))
    return factor, float(n_terms + 1) * float(n_summed + 1) * rounding.ETA


@cache
def _single_factor(n_summed: int) -> tuple[float, float]:
    """(factor, underflow) of rounding.single_op_error(., n_summed)."""
    return rounding.U * (1.0 + 2.0 * rounding.gamma(n_summed + 2)), float(
        n_summed + 1
    ) * rounding.ETA


class Level:
    """Nodes start..start+k (new numbering) of kinds `counts` (in KINDS order); is_cos (k_trig,)
    marks the cosines among the sin/cos nodes; `combination` gives their arguments."""

    def __init__(self, start: int, counts: dict[str, int], is_cos: np.ndarray, combination):
        self.start = start
        self.k = sum(counts.values())
        self.stop = start + self.k
        edges = np.cumsum([0] + [counts.get(kind, 0) for kind in KINDS])
        self.slices = {kind: slice(edges[i], edges[i + 1]) for i, kind in enumerate(KINDS)}
        self.n_mul = counts.get("mul", 0)
        self.is_cos = is_cos[:, None]
        self.combination = combination
        self.n_sign = counts.get("sign", 0)
        self.is_mul = (np.arange(self.k) < self.n_mul)[:, None]
        self._factors: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._kernel_args: dict[int, tuple] = {}
        # the linearised kinds (contiguous, after the products): (function, slice of the
        # level, slice of the linearised block)
        self.linearised = slice(self.n_mul, self.slices["abs"].stop)
        self._kinds = [
            (LINEARISED[kind], part, slice(part.start - self.n_mul, part.stop - self.n_mul))
            for kind in ("trig", "ss", "abs")
            if (part := self.slices[kind]).stop > part.start
        ]

    def _error_factors(self, width1: int) -> tuple[np.ndarray, np.ndarray]:
        """Per node (k, 1): the coefficient-error factor and underflow of its kind (products
        accumulated_error(., 2, W + 1), linearised single_op_error(., W + 1), sign none)."""
        if width1 not in self._factors:
            acc, one = _accumulated_factor(2, width1), _single_factor(width1)
            factor, underflow = np.full((self.k, 1), one[0]), np.full((self.k, 1), one[1])
            factor[: self.n_mul], underflow[: self.n_mul] = acc
            factor[self.slices["sign"]], underflow[self.slices["sign"]] = 0.0, 0.0
            self._factors[width1] = factor, underflow
        return self._factors[width1]

    def evaluate(self, G: np.ndarray, RM: np.ndarray) -> None:
        """Compute this level's nodes into G[start:stop] and RM[start:stop] (in place): the
        compiled kernels when available (level_kernels.py: the same expressions, sums in
        another order, covered by the same inflation), else evaluate_numpy."""
        compiled = kernels()
        if compiled is None:
            self.evaluate_numpy(G, RM)
            return
        A, a_r = self.combination.apply_kernel(G, RM)
        width1 = A.shape[-1]
        cached = self._kernel_args.get(width1)
        if cached is None:
            factor, underflow = self._error_factors(width1)
            width = width1 - 1
            eta = rounding.ETA
            scalars = np.array([
                rounding._inflation_factor(width + 1), float(width + 3) * eta,
                rounding._inflation_factor(10), 12.0 * eta,
                rounding._inflation_factor(width + 2), float(width + 4) * eta,
                float(width + 11) * eta,
                rounding._inflation_factor(3), 5.0 * eta,
                rounding._LIBM_REL, rounding._LIBM_ABS,
                *_single_factor(2),
            ])  # fmt: skip
            counts = np.array([self.n_mul] + [self.slices[kind].stop - self.slices[kind].start
                                              for kind in KINDS[1:]], dtype=np.int64)  # fmt: skip
            cached = self._kernel_args[width1] = (
                counts, np.ascontiguousarray(self.is_cos[:, 0]),
                np.ascontiguousarray(factor[:, 0]), np.ascontiguousarray(underflow[:, 0]),
                scalars,
            )  # fmt: skip
        counts, is_cos, node_factor, node_underflow, scalars = cached
        compiled.level_kernel(G, RM, A, a_r, self.start, counts, is_cos, node_factor,
                              node_underflow, scalars)  # fmt: skip

    def evaluate_numpy(self, G: np.ndarray, RM: np.ndarray) -> None:
        """Compute this level's nodes into G[start:stop] and RM[start:stop] (in place).

        Every remainder is ONE non-negative expression of upper bounds (the kind's extra,
        then its coefficient error), inflated once with rounding.inflate_nonneg for its own
        rounding: at most 10 roundings along any path, at most 10 products."""
        A, a_r = self.combination.apply_numpy(G, RM)
        width = A.shape[-1] - 1
        m = A[:, :, 0]
        # radius of each argument: sum |g| + r (W + 1 roundings)
        rho = rounding.inflate_nonneg(abs_tail_total(A) + a_r, width + 1)
        k, n_mul = self.k, self.n_mul
        if n_mul == k:
            self._products(G, RM, A, a_r, rho)
            return
        value = np.empty((k, m.shape[1]))
        s1 = np.empty_like(value)
        extra = np.empty_like(value)
        if n_mul:
            cl, cr = m[:n_mul], m[k:]
            abs_l, abs_r = np.abs(cl), np.abs(cr)
            value[:n_mul], s1[:n_mul] = cl * cr, cr
            # (|La| + ra)(|Lb| + rb) - |La||Lb| + ra |cb| + rb |ca| <= rho_a rho_b + ...
            extra[:n_mul] = rho[:n_mul] * rho[k:] + a_r[:n_mul] * abs_r + a_r[k:] * abs_l
        if self._kinds:
            lin = self.linearised
            shape = (lin.stop - lin.start, m.shape[1])
            v_err, slope_err, rest = np.empty(shape), np.empty(shape), np.empty(shape)
            for function, part, local in self._kinds:
                v, slope, v_err[local], slope_err[local], rest[local] = function(
                    self, m[part], rho[part]
                )
                value[part], s1[part] = v, slope
            # |slope| r + rest + value error + slope error * rho, every linearised node at once
            extra[lin] = np.abs(s1[lin]) * a_r[lin] + rest + v_err + slope_err * rho[lin]
        part = self.slices["sign"]
        if self.n_sign:
            lo = rounding.add_down(m[part], -rho[part])
            hi = rounding.add_up(m[part], rho[part])
            value[part] = np.where(lo >= 0.0, 1.0, np.where(hi <= 0.0, -1.0, 0.0))
            s1[part] = 0.0
            extra[part] = np.where((lo >= 0.0) | (hi <= 0.0), 0.0, 1.0)
        # the wide part: generators s1 gL + s2 gR, written in place (whole rows, centre
        # column included, then the centre overwritten: contiguous passes run ~2x faster
        # than over the generator columns alone, with the same operations on every generator)
        out = G[self.start : self.stop]
        np.multiply(s1[:, :, None], A[:k], out=out)
        if n_mul:
            head = out[:n_mul]
            np.add(head, np.multiply(m[:n_mul, :, None], A[k:]), out=head)
        out[:, :, 0] = value
        raw = abs_tail_total(out)
        abs_value = np.abs(value)
        # coefficient errors: products accumulated_error(|ca| rho_b + |cb| rho_a + |c|, 2,
        # W + 1); linearised single_op_error(|value| + sum |g|, W + 1)
        total = abs_value + raw
        if n_mul:
            total[:n_mul] = abs_l * rho[k:] + abs_r * rho[:n_mul] + abs_value[:n_mul]
        factor, underflow = self._error_factors(width + 1)
        r = rounding.inflate_nonneg(extra + (total * factor + underflow), 10)
        rm = RM[self.start : self.stop]
        rm[:, 0] = r
        # magnitude |c| + sum |g| + r (W + 2 roundings)
        rm[:, 1] = rounding.inflate_nonneg(abs_value + raw + r, width + 2)

    def _products(self, G, RM, A, a_r, rho) -> None:
        """evaluate() of a level of products only: the same expressions, without the
        per-kind assembly."""
        k, width = self.k, A.shape[-1] - 1
        cl, cr = A[:k, :, 0], A[k:, :, 0]
        rho_l, rho_r, r_l, r_r = rho[:k], rho[k:], a_r[:k], a_r[k:]
        abs_l, abs_r = np.abs(cl), np.abs(cr)
        value = cl * cr
        # whole rows (centre column included, then overwritten): see evaluate()
        out = G[self.start : self.stop]
        np.multiply(cr[:, :, None], A[:k], out=out)
        np.add(out, np.multiply(cl[:, :, None], A[k:]), out=out)
        out[:, :, 0] = value
        abs_value = np.abs(value)
        factor, underflow = _accumulated_factor(2, width + 1)
        total = abs_l * rho_r + abs_r * rho_l + abs_value
        extra = rho_l * rho_r + r_l * abs_r + r_r * abs_l
        r = rounding.inflate_nonneg(extra + (total * factor + underflow), 10)
        rm = RM[self.start : self.stop]
        rm[:, 0] = r
        # magnitude |c| + sum |g| + r without a pass over the generators: each generator is
        # fl(fl(cr gL) + fl(cl gR)), so sum |g| <= (1 + U)^2 (|cr| rho_l + |cl| rho_r) +
        # W ETA, and total + r has at most 5 roundings on any path (7 with that factor)
        rm[:, 1] = rounding.inflate_nonneg(total + r, 10, width + 10)
