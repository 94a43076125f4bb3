"""The order-1 fast path (shield.reach.nn_linear): plain POLAR mode, fresh symbols, the cap."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import TaylorModel, bound
from shield.reach.bernstein import bernstein_fit
from shield.reach.network import Layer, Network, network_forward, random_network
from shield.reach.nn_linear import (
    LinearModels,
    densify,
    linear_activation,
    linear_affine,
    linear_bound,
    symbol_slots,
)
from shield.reach.nn_reach import NetworkReachSettings, network_output_bounds, propagate_network

N_SAMPLES = 10_000


def _box_models(lo: np.ndarray, hi: np.ndarray) -> LinearModels:
    """Zonotopes of boxes (R, n): G (R, 1 + n, n) with the half-widths on the diagonal."""
    mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo) * (1 + 1e-15)
    G = np.zeros((lo.shape[0], lo.shape[1] + 1, lo.shape[1]))
    G[:, 0] = mid
    G[:, 1:] = rad[:, None, :] * np.eye(lo.shape[1])
    return LinearModels(G, np.zeros_like(mid))


def test_polar_mode_fits_every_neuron_with_the_sampled_error() -> None:
    """Plain POLAR: a stably active ReLU neuron gets the (exact) line plus the sampled error
    bound; a straddling one the chord plus the symmetric sampled error; the optimized mode
    keeps the active neuron unchanged and gives the straddling one the exact chord error."""
    layer = Layer(np.eye(2), np.array([5.0, 0.5]), "relu")
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    pre = linear_affine(layer, _box_models(lo, hi))
    b_lo, b_hi, _ = linear_bound(pre)
    polar = linear_activation("relu", LinearModels(pre.G.copy(), pre.rad), b_lo, b_hi, False, False)
    fit = bernstein_fit("relu", b_lo[0], b_hi[0], 1, variable="y", error="sampled")
    # stably active: slope 1, the remainder is the sampled bound (rounding only here)
    assert polar.G[0, 1, 0] == pytest.approx(1.0, rel=1e-15)
    assert 0.0 < polar.rad[0, 0] < 1e-12
    # straddling: rad covers the symmetric sampled error [-eps, eps] (eps >= the chord's)
    assert polar.rad[0, 1] >= fit.err_hi[1] * (1 - 1e-12)
    optimized = linear_activation(
        "relu", LinearModels(pre.G.copy(), pre.rad), b_lo, b_hi, True, False
    )
    np.testing.assert_array_equal(optimized.G[0, :, 0], pre.G[0, :, 0])
    assert optimized.rad[0, 0] == pre.rad[0, 0]
    assert optimized.rad[0, 1] < 0.6 * polar.rad[0, 1]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n_new=st.integers(1, 12))
def test_fresh_symbols_equal_their_dense_form(seed: int, n_new: int) -> None:
    """The sparse fresh-symbol block through an affine map gives the same models (and the
    same or a larger rounding radius) as its dense columns."""
    rng = np.random.default_rng(seed)
    R, C, N = 3, 4, 16
    G = rng.normal(size=(R, C, N))
    owner = np.stack([rng.permutation(N)[:n_new] for _ in range(R)])
    value = rng.uniform(0.0, 0.3, size=(R, n_new))
    sparse = LinearModels(G, rng.uniform(0, 0.1, (R, N)), owner, value)
    dense = densify(sparse)
    layer = Layer(rng.normal(size=(5, N)), rng.normal(size=5), "relu")
    out_sparse = linear_affine(layer, sparse)
    out_dense = linear_affine(layer, dense)
    np.testing.assert_allclose(out_sparse.G, out_dense.G, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out_sparse.rad, out_dense.rad, rtol=1e-12)
    lo_s, hi_s, _ = linear_bound(sparse)
    lo_d, hi_d, _ = linear_bound(dense)
    np.testing.assert_allclose(lo_s, lo_d, rtol=1e-12)
    np.testing.assert_allclose(hi_s, hi_d, rtol=1e-12)


def test_symbol_slots_keep_the_largest_errors_per_row() -> None:
    index = np.array([0, 1, 2, 3, 5, 6])  # rows 0 (4 models) and 1 (2 models) of N = 4
    score = np.array([0.1, 0.5, 0.3, 0.2, 0.7, 0.1])
    chosen, rank, n_new = symbol_slots(index, score, 2, 4, cap=2)
    assert n_new == 2
    np.testing.assert_array_equal(chosen, [False, True, True, False, True, True])
    assert sorted(rank[chosen][:2].tolist()) == [0, 1] and sorted(rank[chosen][2:]) == [0, 1]
    chosen, rank, n_new = symbol_slots(index, score, 2, 4, cap=None)
    assert n_new == 4 and chosen.all() and rank.tolist() == [0, 1, 2, 3, 0, 1]


@pytest.mark.parametrize("bernstein_order", [1, 2])
@pytest.mark.parametrize("mode", ["optimized", "polar"])
@pytest.mark.parametrize("cap", [1, 3, None])
def test_capped_symbols_are_sound(mode: str, cap: int | None, bernstein_order: int) -> None:
    """A small cap folds the other fitted neurons' errors into intervals: still sound (both
    the bounds path and propagate_network; the fast path at order 1, the generic one at 2),
    and never more than `cap` new symbols a layer."""
    network = random_network(31, (5, 40, 40, 40, 3), ("relu", "relu", "tanh", "affine"))
    rng = np.random.default_rng(31)
    centre = rng.uniform(-1.0, 1.0, size=(3, 5))
    lo, hi = centre - 0.1, centre + 0.1
    settings_ = NetworkReachSettings(1, bernstein_order, mode, max_new_symbols=cap)
    lower, upper = network_output_bounds(network, lo, hi, settings_)
    tm = propagate_network(network, TaylorModel.from_box(lo, hi, 1), settings_)
    tm_lo, tm_hi = bound(tm)
    if cap is not None:
        assert tm.n_symbols <= 3 * cap
    for box in range(3):
        x = lo[box] + (hi[box] - lo[box]) * rng.uniform(size=(N_SAMPLES, 5))
        y = network_forward(network, x)
        for a, b in ((lower[box], upper[box]), (tm_lo[box], tm_hi[box])):
            assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
            assert np.all(y >= a - 1e-12) and np.all(y <= b + 1e-12)


@pytest.mark.parametrize("bernstein_order", [1, 2])
def test_optimized_no_wider_than_plain_polar(bernstein_order: int) -> None:
    """eq. 6 and the exact chord error: the optimized bounds are no wider than plain POLAR's
    on a ReLU actor, a deep mixed network and a wide shallow one."""
    cases = [
        (0, (8, 64, 64, 4), ("relu", "relu", "tanh"), 0.05),
        (6, (5, 48, 48, 48, 3), ("relu", "tanh", "relu", "affine"), 0.05),
        (3, (3, 256, 2), ("relu", "affine"), 0.1),
    ]
    for seed, sizes, activations, half_width in cases:
        network = random_network(seed, sizes, activations)
        centre = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(10, sizes[0]))
        lo, hi = centre - half_width, centre + half_width
        widths = {}
        for mode in ("optimized", "polar"):
            out = network_output_bounds(
                network, lo, hi, NetworkReachSettings(2, bernstein_order, mode)
            )
            widths[mode] = out[1] - out[0]
        assert np.all(widths["optimized"] <= widths["polar"] * (1 + 1e-9)), seed


def test_settings_validate_the_new_fields() -> None:
    with pytest.raises(ValueError, match="max_new_symbols"):
        NetworkReachSettings(max_new_symbols=0)
    with pytest.raises(ValueError, match="sampling_steps"):
        NetworkReachSettings(sampling_steps=0)
    assert NetworkReachSettings(mode="polar").symbol_cap is None
    assert NetworkReachSettings(mode="optimized").symbol_cap == 128
    assert NetworkReachSettings(mode="polar", max_new_symbols=8).symbol_cap == 8


def test_every_neuron_unbounded_is_never_finite() -> None:
    """Non-finite pre-activation bounds in POLAR mode too (every neuron is 'fitted')."""
    network = Network(
        (
            Layer(np.full((2, 2), 1e308), np.zeros(2), "relu"),
            Layer(np.full((1, 2), 1e308), np.zeros(1), "affine"),
        )
    )
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    with np.errstate(all="ignore"):
        lower, upper = network_output_bounds(network, lo, hi, NetworkReachSettings(mode="polar"))
    assert not (np.isfinite(lower).all() and np.isfinite(upper).all())


@pytest.mark.parametrize(("name", "optimized"), [("tanh", True), ("relu", False)])
def test_fitted_neurons_beside_unbounded_ones_keep_their_fit(name: str, optimized: bool) -> None:
    """A layer where one neuron has no finite bound and the others are fitted (every neuron
    is fitted: tanh, or ReLU in POLAR mode): the fitted ones still enclose act(y)."""
    G = np.zeros((1, 2, 3))
    G[0, 0] = [0.0, 0.2, -0.4]  # centres
    G[0, 1] = [1.0, 1.0, 0.5]  # one generator t in [-1, 1]
    pre = LinearModels(G.copy(), np.zeros((1, 3)))  # consumed by linear_activation
    lo, hi, _ = linear_bound(pre)
    lo[0, 0], hi[0, 0] = -np.inf, np.inf
    out = linear_activation(name, pre, lo, hi, optimized, False, all_finite=False)
    t = np.linspace(-1.0, 1.0, 2001)
    for n in (1, 2):
        y = G[0, 0, n] + G[0, 1, n] * t
        exact = np.tanh(y) if name == "tanh" else np.maximum(y, 0.0)
        model = out.G[0, 0, n] + out.G[0, 1, n] * t
        assert np.all(np.abs(exact - model) <= out.rad[0, n] + 1e-15), n
    assert out.rad[0, 0] >= 1.0  # the unbounded one: the activation's whole range
