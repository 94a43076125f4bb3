"""Elementary functions of Taylor models: property tests of their enclosures, domain errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import (
    NUMPY_OPS,
    TM_OPS,
    MonomialBasis,
    TaylorDomainError,
    TaylorModel,
    bound,
    is_finite,
)
from shield.reach import elementary as el
from tests.test_reach_tm_strategies import assert_encloses, random_tm, sample_points, sample_values

PROPERTY = settings(max_examples=25, deadline=None)

# name -> (offset of the constant term, coefficient scale) keeping the range in the domain
FUNCTIONS = {
    "sin": (0.0, 2.0),
    "cos": (0.0, 2.0),
    "exp": (0.0, 1.5),
    "tanh": (0.0, 1.5),
    "sigmoid": (0.0, 3.0),
    "log": (3.0, 0.8),
    "sqrt": (3.0, 0.8),
    "reciprocal": (-3.0, 0.8),
    "signed_square": (0.0, 1.0),
    "square": (0.0, 1.0),
}


def _operand(seed: int, n_vars: int, order: int, n_sym: int, offset: float, coeff_scale: float):
    rng = np.random.default_rng(seed)
    basis = MonomialBasis.get(n_vars, order)
    degree = int(rng.integers(1, order + 1))
    tm = random_tm(rng, basis, (2, 3), degree, n_sym, coeff_scale, 0.05 * coeff_scale, offset)
    # per-model offsets so some models sit near 0 / far from it
    tm = tm + rng.normal(size=(2, 3)) * 0.3 * coeff_scale
    return rng, tm


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    name=st.sampled_from(sorted(FUNCTIONS)),
    n_vars=st.integers(1, 3),
    order=st.integers(1, 5),
    n_sym=st.integers(0, 2),
)
def test_elementary_functions_are_sound(seed, name, n_vars, order, n_sym) -> None:
    offset, coeff_scale = FUNCTIONS[name]
    rng, x = _operand(seed, n_vars, order, n_sym, offset, coeff_scale)
    lo, hi = bound(x)
    outside = {"log": lo <= 0, "sqrt": lo <= 0, "reciprocal": (lo <= 0) & (hi >= 0)}.get(name)
    if outside is not None and np.any(outside):
        with pytest.raises(TaylorDomainError, match=name):
            getattr(TM_OPS, name)(x)
        return
    t, eps = sample_points(rng, x, 60)
    xv = sample_values(rng, x, t, eps)
    y = getattr(TM_OPS, name)(x)
    truth = getattr(NUMPY_OPS, name)(xv)
    assert y.shape == x.shape
    # the truth itself is a libm value (few ulps): covered by the tolerance
    assert_encloses(y, truth, t, eps)
    ylo, yhi = bound(y)
    assert np.all(ylo <= truth + 1e-12) and np.all(truth <= yhi + 1e-12)


@PROPERTY
@given(seed=st.integers(0, 2**31), order=st.integers(1, 4), k=st.integers(0, 6))
def test_power_is_sound(seed: int, order: int, k: int) -> None:
    rng, x = _operand(seed, 2, order, 1, 0.2, 1.0)
    t, eps = sample_points(rng, x, 50)
    xv = sample_values(rng, x, t, eps)
    assert_encloses(TM_OPS.power(x, k), xv**k, t, eps)
    assert_encloses(x**k, xv**k, t, eps)


@PROPERTY
@given(
    seed=st.integers(0, 2**31),
    order=st.integers(1, 4),
    lower=st.floats(-2, 0.5),
    width=st.floats(0, 2),
)
def test_clip_is_sound(seed: int, order: int, lower: float, width: float) -> None:
    rng, x = _operand(seed, 2, order, 1, 0.0, 1.0)
    t, eps = sample_points(rng, x, 50)
    xv = sample_values(rng, x, t, eps)
    upper = lower + width
    assert_encloses(TM_OPS.clip(x, lower, upper), np.clip(xv, lower, upper), t, eps)


def test_clip_is_identity_inside_and_constant_outside() -> None:
    x = TaylorModel.from_box(np.array([0.2, -5.0, 3.0]), np.array([0.4, -4.0, 4.0]), 3)
    y = el.clip(x, -1.0, 1.0)
    np.testing.assert_array_equal(y[0].coeffs, x[0].coeffs)
    assert y[0].rem_lo == 0.0 and y[0].rem_hi == 0.0
    np.testing.assert_array_equal(y[1].coeffs, [-1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(y[2].coeffs, [1.0, 0.0, 0.0, 0.0])
    assert y[1].rem_hi == 0.0 and y[2].rem_lo == 0.0


def test_signed_square_is_exact_off_zero() -> None:
    x = TaylorModel.from_box(np.array([0.5, -2.0]), np.array([1.5, -1.0]), 2)
    y = el.signed_square(x)
    sq = x * x
    np.testing.assert_array_equal(y[0].coeffs, sq[0].coeffs)
    np.testing.assert_array_equal(y[1].coeffs, -sq[1].coeffs)


def test_wide_sin_is_never_wider_than_its_range() -> None:
    x = TaylorModel.from_box(np.array([-20.0, 0.0]), np.array([20.0, 0.1]), 4)
    lo, hi = bound(el.sin(x))
    assert lo[0] >= -1.0 - 1e-12 and hi[0] <= 1.0 + 1e-12
    assert hi[1] - lo[1] < 0.11


@pytest.mark.parametrize(
    ("name", "lo", "hi", "match"),
    [
        ("log", 0.0, 1.0, "log: the model's range"),
        ("log", -2.0, -1.0, "reaches <= 0"),
        ("sqrt", -0.5, 1.0, "sqrt: the model's range"),
        ("reciprocal", -0.5, 1.0, "contains 0"),
    ],
)
def test_domain_violations_are_clear_errors(name, lo, hi, match) -> None:
    x = TaylorModel.from_box(np.array([1.0, lo]), np.array([2.0, hi]), 3)
    with pytest.raises(TaylorDomainError, match=match):
        getattr(el, name)(x)


def test_reciprocal_of_negative_ranges() -> None:
    x = TaylorModel.from_box(np.array([-3.0, 2.0]), np.array([-2.0, 3.0]), 4)
    lo, hi = bound(el.reciprocal(x))
    assert lo[0] <= -0.5 and hi[0] >= -1 / 3 and hi[0] < 0
    assert lo[1] <= 1 / 3 and hi[1] >= 0.5 and lo[1] > 0


def test_exp_overflow_is_never_a_pass() -> None:
    x = TaylorModel.from_box(np.array([800.0, 0.0]), np.array([900.0, 1.0]), 3)
    with np.errstate(all="ignore"):
        lo, hi = bound(el.exp(x))
    np.testing.assert_array_equal(is_finite(lo, hi), [False, True])


def test_ops_namespaces_have_the_same_names() -> None:
    fields = [f for f in vars(TM_OPS) if f != "name"]
    for f in fields:
        assert callable(getattr(NUMPY_OPS, f)) and callable(getattr(TM_OPS, f))
    # TM_OPS on plain floats agrees with numpy
    assert TM_OPS.sin(0.3) == NUMPY_OPS.sin(0.3)
    assert NUMPY_OPS.signed_square(-2.0) == -4.0
    assert NUMPY_OPS.sigmoid(-800.0) == pytest.approx(0.0)


def test_sin_and_cos_of_one_model_share_powers_and_stay_sound() -> None:
    rng = np.random.default_rng(5)
    basis = MonomialBasis.get(2, 4)
    x = random_tm(rng, basis, (3, 2), 2, 1, 0.5, 0.01)
    t, eps = sample_points(rng, x, 40)
    xv = sample_values(rng, x, t, eps)
    s1, c1 = el.sin(x), el.cos(x)
    # A model with the same coefficients but another remainder must not reuse the powers.
    y = TaylorModel(x.coeffs, x.symbols, x.rem_lo - 0.2, x.rem_hi + 0.2, basis)
    yv = sample_values(rng, y, t, eps)
    assert_encloses(s1, np.sin(xv), t, eps)
    assert_encloses(c1, np.cos(xv), t, eps)
    assert_encloses(el.cos(y), np.cos(yv), t, eps)
    assert_encloses(el.sin(y), np.sin(yv), t, eps)


@settings(max_examples=100, deadline=None)
@given(lo=st.floats(-50, 50), width=st.floats(0, 8), frac=st.floats(0, 1), n=st.integers(1, 50))
def test_interval_sin_cos_enclose_sampled_values(lo: float, width: float, frac: float, n: int):
    from shield.reach import interval_functions as ivf

    lo_a, hi_a = np.array([lo]), np.array([lo + width])
    c = lo_a + frac * width
    xs = np.linspace(lo, lo + width, n + 1)
    s_c, c_c, s_r, c_r = ivf.sin_cos_enclosures(c, lo_a, hi_a)
    assert s_c[0] <= np.sin(c) <= s_c[1] and c_c[0] <= np.cos(c) <= c_c[1]
    assert np.all((s_r[0] <= np.sin(xs)) & (np.sin(xs) <= s_r[1]))
    assert np.all((c_r[0] <= np.cos(xs)) & (np.cos(xs) <= c_r[1]))
    # the same as the one-function enclosures
    np.testing.assert_array_equal(s_r, ivf.sin_range(lo_a, hi_a))
    np.testing.assert_array_equal(c_r, ivf.cos_range(lo_a, hi_a))
