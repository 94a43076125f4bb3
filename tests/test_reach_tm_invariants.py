"""Invariant checks of the public constructor, and non-finite handling of bound()."""

from __future__ import annotations

import numpy as np
import pytest

from shield.reach import (
    MonomialBasis,
    TaylorModel,
    TaylorModelError,
    affine,
    bound,
    concatenate,
    is_finite,
    stack,
)

BASIS = MonomialBasis.get(2, 3)


def test_nan_coefficients_are_rejected() -> None:
    with pytest.raises(TaylorModelError, match="coeffs contains non-finite"):
        TaylorModel([np.nan, 0.0, 0.0], None, 0.0, 0.0, BASIS)


def test_infinite_symbols_and_remainders_are_rejected() -> None:
    with pytest.raises(TaylorModelError, match="symbols contains non-finite"):
        TaylorModel([0.0, 0.0, 0.0], [np.inf], 0.0, 0.0, BASIS)
    with pytest.raises(TaylorModelError, match="rem_hi contains non-finite"):
        TaylorModel([0.0, 0.0, 0.0], None, 0.0, np.inf, BASIS)


def test_remainder_must_contain_zero() -> None:
    with pytest.raises(TaylorModelError, match="contain zero"):
        TaylorModel([0.0, 0.0, 0.0], None, 0.1, 0.2, BASIS)
    with pytest.raises(TaylorModelError, match="contain zero"):
        TaylorModel([0.0, 0.0, 0.0], None, 0.1, -0.1, BASIS)


def test_bad_shapes_are_rejected() -> None:
    with pytest.raises(TaylorModelError, match="not a degree prefix"):
        TaylorModel([0.0, 0.0], None, 0.0, 0.0, BASIS)
    with pytest.raises(TaylorModelError, match="symbols shape"):
        TaylorModel(np.zeros((2, 3)), np.zeros((3, 1)), 0.0, 0.0, BASIS)
    with pytest.raises(TaylorModelError, match="remainder shape"):
        TaylorModel(np.zeros((2, 3)), None, np.zeros(3), 0.0, BASIS)
    with pytest.raises(TaylorModelError, match="basis"):
        TaylorModel([0.0], None, 0.0, 0.0, None)
    with pytest.raises(ValueError, match="does not fit"):
        affine(np.ones((2, 3)), TaylorModel.from_box(np.zeros(2), np.ones(2), 2))


def test_from_box_rejects_bad_boxes() -> None:
    with pytest.raises(TaylorModelError, match="lo > hi at index"):
        TaylorModel.from_box(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 2)
    with pytest.raises(TaylorModelError, match="finite"):
        TaylorModel.from_box(np.array([0.0, np.nan]), np.array([1.0, 1.0]), 2)
    with pytest.raises(TaylorModelError, match="same shape"):
        TaylorModel.from_box(np.zeros(2), np.ones(3), 2)


def test_from_box_encloses_the_box() -> None:
    lo = np.array([[0.1, -0.3, 1e-300], [2.0, 2.0, -7.7]])
    hi = np.array([[0.2, 0.7, 3e-300], [2.0, 2.5, 1e10]])
    x = TaylorModel.from_box(lo, hi, 2)
    blo, bhi = bound(x)
    assert np.all(blo <= lo) and np.all(bhi >= hi)


def test_different_bases_do_not_mix() -> None:
    a = TaylorModel.from_box(np.zeros(2), np.ones(2), 2)
    b = TaylorModel.from_box(np.zeros(2), np.ones(2), 3)
    with pytest.raises(ValueError, match="different bases"):
        _ = a + b


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_finite_bound_never_looks_like_a_pass() -> None:
    data = np.array([[1.0, np.inf, 0.0], [np.nan, 0.0, 0.0], [1.0, 0.5, 0.0]])
    tm = TaylorModel._unsafe(data, 3, np.zeros(3), np.zeros(3), BASIS, 1)
    lo, hi = bound(tm)
    np.testing.assert_array_equal(is_finite(lo, hi), [False, False, True])
    assert lo[0] == -np.inf and hi[0] == np.inf and lo[1] == -np.inf and hi[1] == np.inf
    # An overflow inside arithmetic also ends as an unusable bound, not a pass.
    big = TaylorModel([1e300, 1e300, 0.0], None, 0.0, 0.0, BASIS)
    lo, hi = bound(big * big)
    assert not is_finite(lo, hi)
    assert not (hi < 0.0) and not (lo > 0.0)


def test_indexing_stacking_concatenation() -> None:
    x = TaylorModel.from_box(np.zeros((3, 2)), np.ones((3, 2)), 3)
    y = x * x
    assert x[1].shape == (2,) and x[..., 0].shape == (3,)
    s = stack([x[..., 0], y[..., 1]], axis=-1)
    assert s.shape == (3, 2) and s.degree == 2
    c = concatenate([x, y], axis=-1)
    assert c.shape == (3, 4)
    np.testing.assert_array_equal(c[..., 2].coeffs, y[..., 0].coeffs)
    np.testing.assert_array_equal(c[..., 0].coeffs[..., :3], x[..., 0].coeffs)


def test_views_constant_and_layout_helpers() -> None:
    c = TaylorModel.constant(np.array([1.5, -2.0]), BASIS, n_symbols=3)
    assert c.degree == 0 and c.n_symbols == 3 and c.shape == (2,)
    np.testing.assert_array_equal(c.full_coeffs(), [[1.5] + [0.0] * 9, [-2.0] + [0.0] * 9])
    np.testing.assert_array_equal(c.linear_part(), np.zeros((2, 2)))
    x = TaylorModel.from_box(np.array([0.0, 2.0]), np.array([1.0, 4.0]), 3)
    np.testing.assert_array_equal(x.linear_part(), [[0.5, 0.0], [0.0, 1.0]])
    with pytest.raises(TaylorModelError, match="must be finite"):
        TaylorModel.constant(np.array([np.inf]), BASIS)


def test_weight_cache_only_for_read_only_weights() -> None:
    x = TaylorModel.from_box(-np.ones(3), np.ones(3), 2)
    x = TaylorModel(x.coeffs, None, -0.1, 0.1, x.basis)
    W = np.array([[1.0, -2.0, 0.5]])
    first = affine(W, x)
    W[0, 1] = 3.0  # a writable matrix may change: never served from the cache
    second = affine(W, x)
    frozen = W.copy()
    frozen.setflags(write=False)
    third = affine(frozen, x)
    assert second.rem_hi[0] > first.rem_hi[0]
    np.testing.assert_array_equal(second.coeffs, third.coeffs)
    np.testing.assert_array_equal(second.rem_hi, third.rem_hi)
