"""Shared helpers for the Taylor-model tests: random models, sampling, exact evaluation.

The sampling check: an operand's possible values at (t, eps) are p(t) + s.eps + r with r in
its remainder; the result of an operation must contain f(operand values) at the same (t, eps),
i.e. lie in evaluate(result, t, eps) + [rem_lo, rem_hi]. The float evaluation in the test has
its own rounding; TOL_REL covers it (the exact-rational tests check rounding itself).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from shield.reach import MonomialBasis, TaylorModel, evaluate

TOL_REL = 1e-11


def random_tm(
    rng: np.random.Generator,
    basis: MonomialBasis,
    batch: tuple[int, ...],
    degree: int,
    n_symbols: int,
    coeff_scale: float = 1.0,
    rem_scale: float = 0.1,
    offset: float = 0.0,
) -> TaylorModel:
    """A random model: coefficients ~ N(0, coeff_scale / (1 + degree of monomial))."""
    m = basis.prefix_size(degree)
    decay = 1.0 / (1.0 + basis.degrees[:m])
    coeffs = rng.normal(size=batch + (m,)) * coeff_scale * decay
    coeffs[..., 0] += offset
    symbols = rng.normal(size=batch + (n_symbols,)) * coeff_scale * 0.2
    lo = -np.abs(rng.normal(size=batch)) * rem_scale * rng.integers(0, 2, size=batch)
    hi = np.abs(rng.normal(size=batch)) * rem_scale * rng.integers(0, 2, size=batch)
    return TaylorModel(coeffs, symbols, lo, hi, basis)


def sample_points(
    rng: np.random.Generator, tm: TaylorModel, n_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """(t, eps) points shared by every model of a row: shapes (P, *rows, 1, n), (P, *rows, 1, S).

    Includes corners of the domain (values +-1) with high probability.
    """
    rows = tm.shape[:-1] if tm.ndim else ()
    n, s = tm.basis.n_vars, tm.n_symbols
    shape_t = (n_points,) + rows + (1, n) if tm.ndim else (n_points, n)
    shape_e = (n_points,) + rows + (1, s) if tm.ndim else (n_points, s)
    t = rng.uniform(-1, 1, size=shape_t)
    eps = rng.uniform(-1, 1, size=shape_e)
    corner = rng.random(size=(n_points,)) < 0.3
    t[corner] = np.sign(t[corner])
    eps[corner] = np.sign(eps[corner])
    return t, eps


def sample_values(
    rng: np.random.Generator, tm: TaylorModel, t: np.ndarray, eps: np.ndarray
) -> np.ndarray:
    """Possible values of tm at (t, eps): polynomial + symbols + a point of the remainder."""
    base = evaluate(tm, t, eps)
    frac = rng.uniform(0, 1, size=base.shape)
    frac[rng.random(size=base.shape) < 0.2] = 0.0
    frac[rng.random(size=base.shape) < 0.2] = 1.0
    return base + tm.rem_lo + frac * (tm.rem_hi - tm.rem_lo)


def magnitude(tm: TaylorModel) -> np.ndarray:
    """Sum of |coefficients| + |remainder| per model (scale of the float evaluation error)."""
    return np.abs(tm.data).sum(axis=-1) + np.maximum(-tm.rem_lo, tm.rem_hi)


def assert_encloses(
    result: TaylorModel, truth: np.ndarray, t: np.ndarray, eps: np.ndarray, extra_tol=0.0
) -> None:
    """Assert truth (P, *batch) lies in evaluate(result) + [rem_lo, rem_hi] (up to TOL_REL)."""
    value = evaluate(result, t, eps)
    tol = TOL_REL * (1.0 + magnitude(result) + np.abs(truth)) + extra_tol
    lo = value + result.rem_lo - tol
    hi = value + result.rem_hi + tol
    ok = (lo <= truth) & (truth <= hi)
    if not np.all(ok):
        idx = np.argwhere(~ok)[0]
        raise AssertionError(
            f"not enclosed at {tuple(idx)}: truth {truth[tuple(idx)]!r} not in "
            f"[{lo[tuple(idx)]!r}, {hi[tuple(idx)]!r}]"
        )


def exact_value(tm: TaylorModel, index: tuple[int, ...], t, eps) -> Fraction:
    """Exact rational value of model ``index`` (polynomial + symbols) at rational t, eps."""
    coeffs = tm.coeffs[index]
    symbols = tm.symbols[index]
    total = Fraction(0)
    for c, exps in zip(coeffs, tm.basis.exponents[: tm.n_coeffs], strict=True):
        term = Fraction(float(c))
        for tj, e in zip(t, exps, strict=True):
            term *= Fraction(tj) ** int(e)
        total += term
    for s, e in zip(symbols, eps, strict=False):
        total += Fraction(float(s)) * Fraction(e)
    return total


def test_exact_value_matches_float_evaluation() -> None:
    rng = np.random.default_rng(0)
    basis = MonomialBasis.get(3, 3)
    tm = random_tm(rng, basis, (2,), 3, 2)
    t = np.array([0.5, -0.25, 1.0])
    eps = np.array([0.125, -1.0])
    value = evaluate(tm, t, eps)
    for i in range(2):
        exact = exact_value(tm, (i,), t, eps)
        assert abs(float(exact) - value[i]) <= 1e-12 * (1 + abs(value[i]))
