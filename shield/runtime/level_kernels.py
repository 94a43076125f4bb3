"""Compiled kernels (numba) for one level of a traced right-hand side (compiled_levels.py).

The numpy path of compiled_levels.Level.evaluate / Combination.apply costs a few dozen numpy
calls per level whatever the batch size (~1-2 us each on the shield's small arrays: the jets
were ~40 % of a decision, issue 7). These kernels compute the SAME expressions in one call:

- every elementwise operation (products, sums, |.|, min / max, nextafter, the selections of
  np.where) is the same IEEE 754 binary64 operation in the same order as the numpy path, so
  its result is bit-identical (numba without fastmath: no reassociation, no FMA contraction);
  min / max propagate NaN as np.minimum / np.maximum do (an overflowing row stays NaN and is
  judged not finite downstream);
- the sums (a combination's matrix products, the magnitudes sum |g| over the generators) are
  taken in index order instead of BLAS's order. rounding's model bounds a sum or dot product
  computed in ANY order (gamma(n) sum |x_i y_i|, shield/reach/rounding.py), and every such sum
  is followed, as in the numpy path, by the same inflate_nonneg with the same counts; so the
  results differ from the numpy path's only by the rounding of those sums (relative ~1e-16)
  and both are sound;
- sin / cos are the C library's (numba calls libm) instead of numpy's SIMD loops: both are
  within rounding.LIBM_ULPS ulps (glibc documents <= 1 ulp for sin and cos), and the value is
  widened exactly as rounding.libm_enclosure widens it.

tests/test_runtime_lat3_kernels.py checks the kernels against the numpy path (centres and
generators within 1e-13 relative, remainders within the same, every jet containing the
plant's sampled derivatives). Compiled on first use (cache=True: numba's on-disk cache, so
a later process loads it; measured 1.9 s to compile, 0.4 s to import numba and load the
cache); Shield.__init__'s warm-up (fast_reach.warm_up) pays it, and `make` compiles them once
after installing (`python -m shield.runtime.level_kernels`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["combination_kernel", "level_kernel"]

_INF = math.inf


@njit(cache=True, inline="always")
def _min(a: float, b: float) -> float:
    """np.minimum(a, b): NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a < b else b


@njit(cache=True, inline="always")
def _max(a: float, b: float) -> float:
    """np.maximum(a, b): NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


@njit(cache=True, inline="always")
def _up(x: float) -> float:
    return np.nextafter(x, _INF)


@njit(cache=True, inline="always")
def _down(x: float) -> float:
    return np.nextafter(x, -_INF)


@njit(cache=True)
def combination_kernel(G, RM, indptr, nodes, coeff, rem_abs, rem_mag, const, has_const, mconst,
                       factor, floor):  # fmt: skip
    """Combination.apply over the combination's non-zero terms (CSR: row i's terms are
    indptr[i]..indptr[i + 1], node ids `nodes`): (forms (rows, B, W + 1), remainders (rows, B)).

    forms[i] = sum_t coeff[t] G[nodes[t]] (+ const[i] on the centre); remainder
    = (sum_t rem_abs[t] r_t + rem_mag[t] mag_t + mconst[i]) factor + floor, i.e.
    rounding.inflate_nonneg(total, .) with its factor and floor passed in. The terms left out
    have a zero coefficient and a zero error: the row does not depend on their nodes (the
    matrix product would add exact zeros, or NaN for a non-finite node that the rows which
    do depend on it carry anyway)."""
    rows = indptr.size - 1
    batch, width1 = G.shape[1], G.shape[2]
    forms = np.zeros((rows, batch, width1))
    r = np.empty((rows, batch))
    for i in range(rows):
        for t in range(indptr[i], indptr[i + 1]):
            a = coeff[t]
            node = nodes[t]
            for b in range(batch):
                for w in range(width1):
                    forms[i, b, w] += a * G[node, b, w]
        if has_const:
            for b in range(batch):
                forms[i, b, 0] += const[i]
        for b in range(batch):
            total = 0.0
            for t in range(indptr[i], indptr[i + 1]):
                node = nodes[t]
                total += rem_abs[t] * RM[node, 0, b]
                total += rem_mag[t] * RM[node, 1, b]
            total += mconst[i]
            r[i, b] = total * factor + floor
    return forms, r


@njit(cache=True, inline="always")
def _libm_error(v: float, rel: float, floor: float) -> float:
    """affine_form._libm_error: max(up(hi - v), up(v - lo)) of rounding.libm_enclosure."""
    widen = abs(v) * rel + floor
    lo, hi = _down(v - widen), _up(v + widen)
    return _max(_up(hi - v), _up(v - lo))


@njit(cache=True, inline="always")
def _single_op_error(x: float, factor: float, underflow: float) -> float:
    """rounding.single_op_error(x, n) with its factor and underflow passed in."""
    return _up(_up(x * factor) + underflow)


@njit(cache=True)
def level_kernel(G, RM, A, a_r, start, counts, is_cos, node_factor, node_underflow, scalars):
    """Level.evaluate from its arguments A (k + n_mul, B, W + 1), a_r (k + n_mul, B): the nodes
    start..start + k written into G and RM (compiled_levels.Level.evaluate's expressions).

    counts: (mul, trig, ss, abs, sign) node counts; is_cos (n_trig,); node_factor,
    node_underflow (k,): each node's coefficient-error factor and underflow; scalars: the
    inflate_nonneg factors and floors and the other constants (see compiled_levels)."""
    n_mul, n_trig, n_ss, n_abs = counts[0], counts[1], counts[2], counts[3]
    k = n_mul + n_trig + n_ss + n_abs + counts[4]
    batch, width1 = A.shape[1], A.shape[2]
    rho_f, rho_floor = scalars[0], scalars[1]  # inflate_nonneg(., W + 1)
    ten_f, ten_floor = scalars[2], scalars[3]  # inflate_nonneg(., 10)
    mag_f, mag_floor = scalars[4], scalars[5]  # inflate_nonneg(., W + 2)
    prod_mag_floor = scalars[6]  # inflate_nonneg(., 10, W + 10): factor ten_f
    three_f, three_floor = scalars[7], scalars[8]  # inflate_nonneg(., 3)
    libm_rel, libm_floor = scalars[9], scalars[10]
    two_factor, two_underflow = scalars[11], scalars[12]  # single_op_error(., 2)
    products_only = n_mul == k
    rows_a = A.shape[0]
    rho = np.empty((rows_a, batch))
    for i in range(rows_a):
        for b in range(batch):
            s = 0.0
            for w in range(1, width1):
                s += abs(A[i, b, w])
            rho[i, b] = (s + a_r[i, b]) * rho_f + rho_floor
    trig_end = n_mul + n_trig
    ss_end = trig_end + n_ss
    abs_end = ss_end + n_abs
    for i in range(k):
        node = start + i
        for b in range(batch):
            m = A[i, b, 0]
            rh = rho[i, b]
            ar = a_r[i, b]
            abs_l = abs_r = 0.0
            if i < n_mul:
                cl, cr = m, A[k + i, b, 0]
                abs_l, abs_r = abs(cl), abs(cr)
                value = cl * cr
                s1 = cr
                extra = rh * rho[k + i, b] + ar * abs_r + a_r[k + i, b] * abs_l
            elif i < abs_end:
                if i < trig_end:
                    s, c = math.sin(m), math.cos(m)
                    s_err = _libm_error(s, libm_rel, libm_floor)
                    c_err = _libm_error(c, libm_rel, libm_floor)
                    if is_cos[i - n_mul]:
                        value, s1, v_err, slope_err = c, -s, c_err, s_err
                    else:
                        value, s1, v_err, slope_err = s, c, s_err, c_err
                    rest = _min(0.5 * (rh * rh), 2.0)
                elif i < ss_end:
                    rho2 = _up(rh * rh)
                    same_sign = abs(m) >= rh
                    half = _up(0.5 * rho2)
                    sign = np.sign(m)
                    value = m * abs(m) + (sign * half if same_sign else 0.0)
                    v_err = _single_op_error(abs(m * m) + half, two_factor, two_underflow)
                    rest = half if same_sign else rho2
                    s1 = 2.0 * abs(m)
                    slope_err = 0.0
                else:
                    lo, hi = _down(m + -rh), _up(m + rh)
                    positive, negative = lo >= 0.0, hi <= 0.0
                    straddles = not (positive or negative)
                    safe_rho = rh if straddles else 1.0
                    if straddles:
                        alpha = _min(_max(m / safe_rho, -1.0), 1.0)
                        top = _max(-lo * (1.0 + alpha), hi * (1.0 - alpha))
                    else:
                        alpha = 1.0 if positive else -1.0
                        top = 0.0
                    half = (0.5 * top) * three_f + three_floor
                    scaled = alpha * m
                    value = scaled + half
                    v_err = _single_op_error(abs(scaled) + half, two_factor, two_underflow)
                    s1 = alpha
                    slope_err = 0.0
                    rest = half if straddles else 0.0
                extra = abs(s1) * ar + rest + v_err + slope_err * rh
            else:  # sign: +-1 or 0, radius 1 where the sign is unknown
                lo, hi = _down(m + -rh), _up(m + rh)
                value = 1.0 if lo >= 0.0 else (-1.0 if hi <= 0.0 else 0.0)
                s1 = 0.0
                extra = 0.0 if (lo >= 0.0 or hi <= 0.0) else 1.0
            # generators s1 gL (+ cl gR for a product), then the centre
            raw = 0.0
            if i < n_mul:
                for w in range(1, width1):
                    G[node, b, w] = s1 * A[i, b, w] + m * A[k + i, b, w]
            else:
                for w in range(1, width1):
                    g = s1 * A[i, b, w]
                    G[node, b, w] = g
            G[node, b, 0] = value
            abs_value = abs(value)
            if not products_only:
                for w in range(1, width1):
                    raw += abs(G[node, b, w])
            if i < n_mul:  # noqa: SIM108  (products: accumulated_error's total, no sum |g|)
                total = abs_l * rho[k + i, b] + abs_r * rh + abs_value
            else:  # linearised and sign: single_op_error's total
                total = abs_value + raw
            r = (extra + (total * node_factor[i] + node_underflow[i])) * ten_f + ten_floor
            RM[node, 0, b] = r
            if products_only:
                RM[node, 1, b] = (total + r) * ten_f + prod_mag_floor
            else:
                RM[node, 1, b] = (abs_value + raw + r) * mag_f + mag_floor


def _compile_all() -> None:
    """Compile (or load) the kernels by evaluating the plant's traced functions once."""
    from shield.plant import BlueROVDynamics, load_vehicle
    from shield.runtime.fast_reach import warm_up

    warm_up(BlueROVDynamics(load_vehicle()))


if __name__ == "__main__":
    _compile_all()
