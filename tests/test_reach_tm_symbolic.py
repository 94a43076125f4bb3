"""Symbolic remainders: symbolize re-centres exactly; absorbing symbols stays sound."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import (
    MonomialBasis,
    TaylorModel,
    absorb_symbols,
    affine,
    bound,
    drop_symbols,
    evaluate,
    shrink_symbols,
    symbolize,
)
from tests.test_reach_tm_strategies import assert_encloses, random_tm, sample_points

PROPERTY = settings(max_examples=30, deadline=None)


@PROPERTY
@given(seed=st.integers(0, 2**31), n_sym=st.integers(0, 3), order=st.integers(1, 3))
def test_symbolize_represents_every_member(seed: int, n_sym: int, order: int) -> None:
    rng = np.random.default_rng(seed)
    tm = random_tm(rng, MonomialBasis.get(2, order), (4, 3), order, n_sym)
    sym = symbolize(tm, compact=False, min_radius=0.0)
    assert sym.n_symbols == n_sym + 3
    assert np.all(sym.rem_lo == 0.0) and np.all(sym.rem_hi == 0.0)
    t, eps = sample_points(rng, tm, 40)
    frac = rng.uniform(0, 1, size=(40, 4, 3))
    r = tm.rem_lo + frac * (tm.rem_hi - tm.rem_lo)
    value = evaluate(tm, t, eps) + r
    # the member with remainder point r is the new model at eps_new = (r - mid) / rad
    mid = 0.5 * (tm.rem_lo + tm.rem_hi)
    rad = sym.symbols[..., n_sym:][..., np.arange(3), np.arange(3)]
    with np.errstate(invalid="ignore", divide="ignore"):
        eps_new = np.where(rad > 0, (r - mid) / np.where(rad > 0, rad, 1.0), 0.0)
    assert np.all(np.abs(eps_new) <= 1.0)
    eps_full = np.concatenate([np.broadcast_to(eps, (40, 4, 1, n_sym)), eps_new[:, :, None, :]], -1)
    np.testing.assert_allclose(evaluate(sym, t, eps_full), value, rtol=1e-12, atol=1e-12)


def test_symbolize_is_compact() -> None:
    x = TaylorModel.from_box(np.zeros((5, 4)), np.ones((5, 4)), 2)
    y = x * x
    # products of degree-1 models up to order 2 have only rounding allowances as remainder
    sym = symbolize(y)
    assert sym.n_symbols == 0
    np.testing.assert_array_equal(sym.rem_hi, y.rem_hi)
    basis = MonomialBasis.get(2, 2)
    lo = np.tile([0.0, -0.1, 0.0, 0.0], (5, 1))
    z = TaylorModel(np.zeros((5, 4, 3)), None, lo, -2 * lo, basis)
    sz = symbolize(z)
    assert sz.n_symbols == 1
    assert np.all(sz.symbols[..., 1, 0] >= 0.15) and np.all(sz.symbols[..., [0, 2, 3], 0] == 0)


def test_symbols_carry_through_affine_layers_exactly() -> None:
    """An affine map of a symbolized model keeps the dependency: W x - W x = 0 exactly-ish."""
    basis = MonomialBasis.get(2, 2)
    tm = TaylorModel(np.zeros((1, 2, 3)), None, -np.ones((1, 2)), np.ones((1, 2)), basis)
    W = np.array([[1.0, 2.0], [1.0, 2.0]])
    plain = affine(np.array([[1.0, -1.0]]), affine(W, tm))
    symbolic = affine(np.array([[1.0, -1.0]]), affine(W, symbolize(tm)))
    lo_p, hi_p = bound(plain)
    lo_s, hi_s = bound(symbolic)
    assert hi_p[0, 0] >= 6.0
    assert hi_s[0, 0] < 1e-12 and lo_s[0, 0] > -1e-12


@PROPERTY
@given(seed=st.integers(0, 2**31), keep=st.integers(0, 4))
def test_absorbing_symbols_is_sound(seed: int, keep: int) -> None:
    rng = np.random.default_rng(seed)
    tm = random_tm(rng, MonomialBasis.get(2, 3), (3, 2), 3, 4)
    t, eps = sample_points(rng, tm, 40)
    truth = evaluate(tm, t, eps)
    dropped = drop_symbols(tm)
    assert dropped.n_symbols == 0
    assert_encloses(dropped, truth, t, eps[..., :0])
    partial = absorb_symbols(tm, [1, 3])
    assert_encloses(partial, truth, t, eps[..., [0, 2]])
    shrunk = shrink_symbols(tm, keep)
    assert shrunk.n_symbols == min(keep, 4)
    lo, hi = bound(shrunk)
    assert np.all(lo <= truth + 1e-12) and np.all(truth <= hi + 1e-12)
