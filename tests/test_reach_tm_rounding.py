"""Floating-point soundness: ill-conditioned cases checked with exact rational arithmetic.

Each case is built so that the floating-point coefficients of the result differ from the
exact result: an implementation that did not put rounding errors into the remainder would
miss the true value (asserted below), while ours must contain it.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import (
    MonomialBasis,
    TaylorModel,
    affine,
    bound,
    compose_univariate,
    rounding,
    tm_mul,
)
from tests.test_reach_tm_strategies import exact_value

T_POINTS = [(Fraction(0),), (Fraction(1),), (Fraction(-1),), (Fraction(1, 3),), (Fraction(-5, 7),)]
BASIS = MonomialBasis.get(1, 3)


def _const_linear(c0: float, c1: float) -> TaylorModel:
    return TaylorModel([c0, c1], None, 0.0, 0.0, BASIS)


def _check(result: TaylorModel, truth_fn) -> None:
    """truth_fn(t) -> exact Fraction; assert enclosure, and that a zero remainder would miss."""
    missed_without_remainder = False
    for t in T_POINTS:
        truth = truth_fn(t[0])
        poly = exact_value(result, (), t, ())
        assert (
            poly + Fraction(float(result.rem_lo)) <= truth <= poly + Fraction(float(result.rem_hi))
        )
        missed_without_remainder |= poly != truth
    assert missed_without_remainder, "test case is not ill-conditioned"


def test_sum_rounding_is_in_remainder() -> None:
    a = _const_linear(1e16, 1.0)
    b = _const_linear(1.0, 3.0)
    _check(a + b, lambda t: Fraction(1e16) + 1 + 4 * t)


def test_scale_rounding_is_in_remainder() -> None:
    third = 1.0 / 3.0
    a = _const_linear(third, third)
    _check(a * 3.0, lambda t: 3 * Fraction(third) * (1 + t))


def test_affine_rounding_is_in_remainder() -> None:
    x = TaylorModel.from_box(np.array([1.0, 1.0]), np.array([1.0, 3.0]), 3)
    W = np.array([[1e16, 1.0]])
    y = affine(W, x, np.array([1.0]))
    # x0 = 1, x1 = 2 + t1: y = 1e16 + (2 + t) + 1
    basis2 = x.basis
    for t in T_POINTS:
        tt = (Fraction(0), t[0])
        truth = Fraction(1e16) + 2 + t[0] + 1
        poly = exact_value(y, (0,), tt, ())
        assert poly + Fraction(float(y.rem_lo[0])) <= truth <= poly + Fraction(float(y.rem_hi[0]))
    assert exact_value(y, (0,), (Fraction(0), Fraction(0)), ()) != Fraction(1e16) + 3
    assert basis2.n_vars == 2


def test_product_rounding_is_in_remainder() -> None:
    a = _const_linear(1e8 + 1.0, 1.0 / 3.0)
    b = _const_linear(1e8 + 1.0, -1.0 / 7.0)
    exact_a = lambda t: Fraction(1e8 + 1.0) + Fraction(1.0 / 3.0) * t  # noqa: E731
    exact_b = lambda t: Fraction(1e8 + 1.0) + Fraction(-1.0 / 7.0) * t  # noqa: E731
    _check(tm_mul(a, b), lambda t: exact_a(t) * exact_b(t))
    _check(a * a, lambda t: exact_a(t) ** 2)


def test_compose_rounding_is_in_remainder() -> None:
    y = _const_linear(1e8 + 1.0, 0.1)
    poly = [0.3, -2e8, 1.0]
    exact_y = lambda t: Fraction(1e8 + 1.0) + Fraction(0.1) * t  # noqa: E731
    _check(
        compose_univariate(poly, y),
        lambda t: Fraction(0.3) + Fraction(-2e8) * exact_y(t) + exact_y(t) ** 2,
    )


@pytest.mark.parametrize("c1", [1.0, -1.0, 3.0])
def test_bound_is_outward_rounded(c1: float) -> None:
    a = _const_linear(1e16, c1)
    lo, hi = bound(a)
    exact_lo = Fraction(1e16) - abs(Fraction(c1))
    exact_hi = Fraction(1e16) + abs(Fraction(c1))
    assert Fraction(float(lo)) <= exact_lo and exact_hi <= Fraction(float(hi))
    assert float(1e16 + abs(c1)) < exact_hi or float(1e16 - abs(c1)) > exact_lo or c1 == 3.0


finite = st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(a=finite, b=finite)
def test_directed_helpers_bound_the_exact_result(a: float, b: float) -> None:
    exact_sum = Fraction(a) + Fraction(b)
    assert Fraction(float(rounding.add_down(a, b))) <= exact_sum
    assert exact_sum <= Fraction(float(rounding.add_up(a, b)))
    exact_diff = Fraction(a) - Fraction(b)
    up = float(rounding.sub_up(a, b))
    assert exact_diff <= Fraction(up)
    # tight: one float above the rounded difference at most, and equal when it is exact
    assert up in (a - b, float(np.nextafter(a - b, np.inf)))
    if Fraction(a - b) == exact_diff:
        assert up == a - b
    if abs(a * b) < 1e300:
        exact_prod = Fraction(a) * Fraction(b)
        assert Fraction(float(rounding.mul_down(a, b))) <= exact_prod
        assert exact_prod <= Fraction(float(rounding.mul_up(a, b)))


@settings(max_examples=400, deadline=None)
@given(
    value=st.one_of(
        st.floats(min_value=0.0, max_value=1e300, allow_nan=False),
        st.floats(min_value=0.0, max_value=1e-300, allow_subnormal=True),
        st.sampled_from([0.0, 5e-324, 1e-320, 2.2250738585072014e-308, 1.0, 1.0 + 2**-52]),
    ),
    n_ops=st.integers(min_value=0, max_value=4096),
    n_underflow=st.one_of(st.none(), st.integers(min_value=0, max_value=64)),
)
def test_inflate_nonneg_bounds_value_times_one_plus_gamma_plus_the_underflow_floor(
    value: float, n_ops: int, n_underflow: int | None
) -> None:
    """Checked with exact rationals: the inflated value is >= v (1 + gamma(n + 2)) + k ETA."""
    inflated = float(rounding.inflate_nonneg(np.float64(value), n_ops, n_underflow))
    k = (n_ops + 1) if n_underflow is None else n_underflow
    target = Fraction(value) * (1 + Fraction(rounding.gamma(n_ops + 2))) + k * Fraction(
        rounding.ETA
    )
    assert Fraction(inflated) >= target


def test_inflate_nonneg_keeps_infinity_and_nan() -> None:
    out = rounding.inflate_nonneg(np.array([np.inf, np.nan, 0.0]), 3)
    assert out[0] == np.inf and np.isnan(out[1]) and out[2] > 0.0
