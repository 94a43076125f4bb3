"""Taylor-model arithmetic: the paper's worked example and property tests of soundness."""

from __future__ import annotations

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
    evaluate,
    square,
    tm_mul,
    where,
)
from tests.test_reach_tm_strategies import (
    assert_encloses,
    random_tm,
    sample_points,
    sample_values,
)

PROPERTY = settings(max_examples=40, deadline=None)


def _paper_models() -> tuple[TaylorModel, TaylorModel]:
    basis = MonomialBasis.get(1, 4)
    # [0.4, 1.1] as (1 - 0.5 x^2, [-0.1, 0.1]); [-1.2, 1.3] as (x + 0.1 x^4, [-0.2, 0.2]).
    a = TaylorModel([1.0, 0.0, -0.5, 0.0, 0.0], None, -0.1, 0.1, basis)
    b = TaylorModel([0.0, 1.0, 0.0, 0.0, 0.1], None, -0.2, 0.2, basis)
    return a, b


def test_paper_example_ranges() -> None:
    a, b = _paper_models()
    lo_a, hi_a = bound(a)
    lo_b, hi_b = bound(b)
    assert lo_a == pytest.approx(0.4) and hi_a == pytest.approx(1.1)
    assert lo_b == pytest.approx(-1.2) and hi_b == pytest.approx(1.3)
    assert lo_a <= 0.4 and hi_a >= 1.1 and lo_b <= -1.2 and hi_b >= 1.3


def test_paper_example_sum() -> None:
    a, b = _paper_models()
    total = a + b
    np.testing.assert_allclose(total.coeffs, [1.0, 1.0, -0.5, 0.0, 0.1])
    assert -0.3 - 1e-14 <= total.rem_lo <= -0.3
    assert 0.3 <= total.rem_hi <= 0.3 + 1e-14


def test_paper_example_product() -> None:
    """Order-4 product. The paper prints (x - x^3 + x^4, [-0.38, 0.38]); the exact product
    (1 - 0.5x^2)(x + 0.1x^4) = x - 0.5x^3 + 0.1x^4 - 0.05x^6, so the order-4 polynomial is
    x - 0.5x^3 + 0.1x^4 and the truncated -0.05x^6 goes into the remainder. We get
    [-0.38, 0.38] (+ rounding allowance of about 1e-15)."""
    a, b = _paper_models()
    prod = a * b
    np.testing.assert_allclose(prod.coeffs, [0.0, 1.0, 0.0, -0.5, 0.1], atol=1e-15)
    assert -0.38 - 1e-13 <= prod.rem_lo <= -0.38 + 1e-13
    assert 0.38 - 1e-13 <= prod.rem_hi <= 0.38 + 1e-13
    # The true product of any members of the two models lies in the product model.
    x = np.linspace(-1, 1, 201)
    for ra in (-0.1, 0.0, 0.1):
        for rb in (-0.2, 0.0, 0.2):
            truth = (1 - 0.5 * x**2 + ra) * (x + 0.1 * x**4 + rb)
            value = evaluate(prod, x[:, None])
            assert np.all(value + prod.rem_lo <= truth + 1e-15)
            assert np.all(truth <= value + prod.rem_hi + 1e-15)


# --------------------------------------------------------------------------- properties

dims = st.tuples(st.integers(1, 3), st.integers(1, 4))  # (n_vars, order)


def _setup(seed: int, n_vars: int, order: int):
    rng = np.random.default_rng(seed)
    basis = MonomialBasis.get(n_vars, order)
    return rng, basis


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 3))
def test_add_sub_neg_are_sound(seed: int, dims, n_sym: int) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (2, 3), int(rng.integers(0, basis.order + 1)), n_sym)
    b = random_tm(
        rng, basis, (2, 3), int(rng.integers(0, basis.order + 1)), int(rng.integers(0, n_sym + 1))
    )
    t, eps = sample_points(rng, a, 50)
    eps_b = eps[..., : b.n_symbols]
    xa = sample_values(rng, a, t, eps)
    xb = sample_values(rng, b, t, eps_b)
    assert_encloses(a + b, xa + xb, t, eps)
    assert_encloses(a - b, xa - xb, t, eps)
    assert_encloses(-a, -xa, t, eps)
    assert_encloses(2.5 - a, 2.5 - xa, t, eps)
    assert_encloses(a + 0.75, xa + 0.75, t, eps)


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 3))
def test_scale_and_divide_are_sound(seed: int, dims, n_sym: int) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (2, 3), basis.order, n_sym)
    factor = rng.normal(size=(2, 3)) * 3
    t, eps = sample_points(rng, a, 50)
    xa = sample_values(rng, a, t, eps)
    assert_encloses(a * factor, xa * factor, t, eps)
    assert_encloses(factor * a, xa * factor, t, eps)
    assert_encloses(a * -1.5, xa * -1.5, t, eps)
    assert_encloses(a / 3.0, xa / 3.0, t, eps)
    assert_encloses(a / factor, xa / factor, t, eps)


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 3), bias=st.booleans())
def test_affine_is_sound(seed: int, dims, n_sym: int, bias: bool) -> None:
    rng, basis = _setup(seed, *dims)
    n_in, n_out = int(rng.integers(1, 6)), int(rng.integers(1, 6))
    a = random_tm(rng, basis, (2, n_in), int(rng.integers(0, basis.order + 1)), n_sym)
    W = rng.normal(size=(n_out, n_in))
    b = rng.normal(size=n_out) if bias else None
    t, eps = sample_points(rng, a, 50)
    xa = sample_values(rng, a, t, eps)
    truth = xa @ W.T + (0.0 if b is None else b)
    out = affine(W, a, b)
    assert out.shape == (2, n_out)
    assert_encloses(out, truth, t, eps)


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 3))
def test_tm_mul_and_square_are_sound(seed: int, dims, n_sym: int) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (2, 3), int(rng.integers(0, basis.order + 1)), n_sym, offset=0.5)
    b = random_tm(rng, basis, (2, 3), int(rng.integers(0, basis.order + 1)), n_sym, offset=-1.0)
    t, eps = sample_points(rng, a, 50)
    xa = sample_values(rng, a, t, eps)
    xb = sample_values(rng, b, t, eps)
    prod = tm_mul(a, b)
    assert prod.degree == min(a.degree + b.degree, basis.order)
    assert_encloses(prod, xa * xb, t, eps)
    assert_encloses(a * b, xa * xb, t, eps)
    assert_encloses(square(a), xa * xa, t, eps)
    assert_encloses(a * a, xa * xa, t, eps)


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 2), d=st.integers(0, 5))
def test_compose_univariate_is_sound(seed: int, dims, n_sym: int, d: int) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (2, 3), int(rng.integers(0, basis.order + 1)), n_sym)
    poly = rng.normal(size=(2, 3, d + 1))
    t, eps = sample_points(rng, a, 50)
    xa = sample_values(rng, a, t, eps)
    truth = sum(poly[..., k] * xa**k for k in range(d + 1))
    assert_encloses(compose_univariate(poly, a), truth, t, eps)
    # one polynomial for every model
    truth1 = sum(poly[0, 0, k] * xa**k for k in range(d + 1))
    assert_encloses(compose_univariate(poly[0, 0], a), truth1, t, eps)


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims, n_sym=st.integers(0, 3))
def test_bound_contains_sampled_values(seed: int, dims, n_sym: int) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (4, 3), basis.order, n_sym)
    t, eps = sample_points(rng, a, 200)
    xa = sample_values(rng, a, t, eps)
    lo, hi = bound(a)
    assert np.all(lo <= xa) and np.all(xa <= hi)


def test_bound_is_exact_for_linear_models() -> None:
    lo = np.array([[0.0, -2.0, 1.0]])
    hi = np.array([[1.0, 3.0, 1.0]])
    x = TaylorModel.from_box(lo, hi, 3)
    y = affine(np.array([[1.0, -2.0, 0.5]]), x)
    blo, bhi = bound(y)
    # exact range: x0 - 2 x1 + 0.5 x2 over the box = [0 - 6 + 0.5, 1 + 4 + 0.5]
    assert -5.5 - 1e-12 <= blo[0, 0] <= -5.5
    assert 5.5 <= bhi[0, 0] <= 5.5 + 1e-12


@PROPERTY
@given(seed=st.integers(0, 2**31), dims=dims)
def test_where_selects_per_model(seed: int, dims) -> None:
    rng, basis = _setup(seed, *dims)
    a = random_tm(rng, basis, (2, 3), basis.order, 2)
    b = random_tm(rng, basis, (2, 3), 1, 1)
    mask = rng.random(size=(2, 3)) < 0.5
    t, eps = sample_points(rng, a, 30)
    out = where(mask, a, b)
    np.testing.assert_allclose(
        evaluate(out, t, eps), np.where(mask, evaluate(a, t, eps), evaluate(b, t, eps[..., :1]))
    )
    np.testing.assert_array_equal(out.rem_hi, np.where(mask, a.rem_hi, b.rem_hi))


def test_degree_tracking_keeps_affine_models_small() -> None:
    x = TaylorModel.from_box(np.zeros((5, 8)), np.ones((5, 8)), 3)
    assert x.degree == 1 and x.coeffs.shape == (5, 8, 9)
    y = affine(np.ones((4, 8)), x, np.zeros(4))
    assert y.degree == 1 and y.coeffs.shape == (5, 4, 9)
    z = y * y
    assert z.degree == 2 and z.coeffs.shape == (5, 4, 45)


def test_numpy_operands_defer_to_taylor_models() -> None:
    x = TaylorModel.from_box(np.array([0.0, 1.0]), np.array([1.0, 2.0]), 2)
    factor = np.array([2.0, -3.0])
    for result in (factor * x, x * factor, np.float64(2.0) * x, factor - x, factor + x):
        assert isinstance(result, TaylorModel)
    np.testing.assert_allclose(evaluate(factor - x, np.zeros(2)), factor - np.array([0.5, 1.5]))
    with pytest.raises(TypeError):
        np.sin(x)


@pytest.mark.parametrize("n_models", [150, 700])
@pytest.mark.parametrize(("deg_a", "deg_b"), [(1, 1), (2, 1), (3, 3)])
def test_large_batches_take_the_same_products(n_models: int, deg_a: int, deg_b: int) -> None:
    """Bigger batches take the other product paths (per pair slot; coefficient-major):
    the same numbers as in small chunks (one gather), and still sound."""
    rng = np.random.default_rng(deg_a * 10 + deg_b)
    basis = MonomialBasis.get(3, 3)
    a = random_tm(rng, basis, (n_models,), deg_a, 2)
    b = random_tm(rng, basis, (n_models,), deg_b, 2)
    big = tm_mul(a, b)
    small = [tm_mul(a[i : i + 10], b[i : i + 10]) for i in range(0, n_models, 10)]
    # (the summation order may differ between the paths: equal up to rounding)
    reference = np.concatenate([s.coeffs for s in small])
    np.testing.assert_allclose(big.coeffs, reference, rtol=1e-13, atol=1e-14)
    t, eps = sample_points(rng, a[None], 20)
    xa = sample_values(rng, a[None], t, eps)
    xb = sample_values(rng, b[None], t, eps)
    assert_encloses(big[None], xa * xb, t, eps)
