"""Symbolic-remainder bookkeeping and the split-domain range bound: sound by sampling."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import MonomialBasis, TaylorModel, bound, evaluate
from shield.reach.symbols import compact_symbols, symbolize_remainder
from shield.reach.tight_bounds import tight_bound


def random_model(seed: int, n_vars: int, order: int, n_models: int, n_symbols: int):
    rng = np.random.default_rng(seed)
    basis = MonomialBasis.get(n_vars, order)
    coeffs = rng.normal(0, 1, (2, n_models, basis.size)) / (1.0 + basis.degrees) ** 2
    symbols = rng.normal(0, 0.1, (2, n_models, n_symbols)) * (rng.uniform(size=n_symbols) > 0.3)
    rem_lo = -rng.uniform(0, 0.05, (2, n_models))
    rem_hi = rng.uniform(0, 0.05, (2, n_models))
    return TaylorModel(coeffs, symbols, rem_lo, rem_hi, basis), rng


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n_vars=st.integers(1, 4), order=st.integers(2, 5))
def test_tight_bound_is_sound_and_no_looser(seed: int, n_vars: int, order: int) -> None:
    tm, rng = random_model(seed, n_vars, order, 3, 4)
    lo, hi = tight_bound(tm)
    plain_lo, plain_hi = bound(tm)
    assert np.all(lo >= plain_lo) and np.all(hi <= plain_hi)
    t = rng.uniform(-1, 1, (400, n_vars))
    t[:4] = np.sign(t[:4])  # some corners
    eps = rng.choice([-1.0, 1.0], size=(400, tm.n_symbols))
    for b in range(2):
        for i in range(3):
            model = tm[b, i]
            values = np.array([evaluate(model, t[j], eps[j]) for j in range(0, 400, 4)])
            assert np.all(values + model.rem_lo >= lo[b, i] - 1e-12)
            assert np.all(values + model.rem_hi <= hi[b, i] + 1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), keep=st.integers(0, 6))
def test_symbolize_then_compact_keep_every_value(seed: int, keep: int) -> None:
    tm, rng = random_model(seed, 2, 3, 3, 6)
    symbolized = symbolize_remainder(tm)
    assert np.all(symbolized.rem_lo == 0) and np.all(symbolized.rem_hi == 0)
    assert symbolized.n_symbols == tm.n_symbols + 3
    # a value with remainder r is the symbolized model at eps_new = (r - mid) / rad
    t = rng.uniform(-1, 1, 2)
    eps = rng.uniform(-1, 1, tm.n_symbols)
    for b in range(2):
        for i in range(3):
            for r in (tm.rem_lo[b, i], tm.rem_hi[b, i], 0.0):
                target = evaluate(tm[b, i], t, eps) + r
                new = symbolized[b, i]
                rad = new.symbols[tm.n_symbols + i]
                base = evaluate(new, t, np.concatenate([eps, np.zeros(3)]))
                needed = (target - base) / rad
                assert abs(needed) <= 1.0 + 1e-12
    compacted = compact_symbols(symbolized, keep)
    assert compacted.n_symbols <= keep
    lo, hi = bound(compacted)
    samples = rng.uniform(-1, 1, (50, symbolized.n_symbols))
    for b in range(2):
        for i in range(3):
            values = [evaluate(symbolized[b, i], t, e) for e in samples]
            assert np.all(np.array(values) >= lo[b, i] - 1e-12)
            assert np.all(np.array(values) <= hi[b, i] + 1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_shared_symbols_keep_one_meaning(seed: int) -> None:
    state, rng = random_model(seed, 2, 2, 3, 4)
    basis = state.basis
    # a control sharing the state's 4 symbols plus 3 of its own (network symbols)
    control = TaylorModel(
        rng.normal(0, 1, (2, 1, basis.size)), rng.normal(0, 1, (2, 1, 7)), -0.01, 0.01, basis
    )
    from shield.reach import concatenate

    def joint_bound(x, u):
        # the sum of every state model with the control depends on the columns' meaning
        return bound(concatenate([x[..., i : i + 1] + u for i in range(3)]))

    before = joint_bound(state, control)
    new_state, new_control = compact_symbols(state, 7, control)
    after = joint_bound(new_state, new_control)
    np.testing.assert_allclose(after[0], before[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(after[1], before[1], rtol=1e-12, atol=1e-12)
    # folding never tightens the joint range
    small_state, small_control = compact_symbols(state, 2, control)
    lo, hi = joint_bound(small_state, small_control)
    assert np.all(lo <= before[0] + 1e-12) and np.all(hi >= before[1] - 1e-12)
    # new remainder symbols come after every column the control uses
    symbolized = symbolize_remainder(new_state, new_control.n_symbols)
    assert symbolized.n_symbols == new_control.n_symbols + 3
    assert np.all(symbolized.symbols[..., new_state.n_symbols : new_control.n_symbols] == 0.0)
