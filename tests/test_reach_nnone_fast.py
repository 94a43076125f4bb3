"""The fused fast path of optimized-mode bounds (shield.reach.nn_linear_fast): sound on sampled
inputs, never wider than the general order-1 path (up to rounding terms), and it steps aside
(returns None) where the general path must decide."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import nn_linear_fast, nn_linear_paths
from shield.reach.interval_propagation import interval_bounds
from shield.reach.network import Layer, Network, network_forward, random_network
from shield.reach.nn_reach import NetworkReachSettings, network_output_bounds
from tests.test_reach_nn_propagate import PROBLEMS, _assert_contains, _samples

OPTIMIZED = NetworkReachSettings(taylor_order=2, bernstein_order=1, mode="optimized")
POLAR = NetworkReachSettings(taylor_order=2, bernstein_order=1, mode="polar")


def _fast(network: Network, lo: np.ndarray, hi: np.ndarray, cap: int | None = 128):
    return nn_linear_fast.fast_output_bounds(network, lo, hi, True, cap, 32)


def _assert_inside(inner: tuple, outer: tuple) -> None:
    """inner within outer up to rounding terms (the two paths round differently)."""
    slack_lo = 1e-12 * (1.0 + np.abs(outer[0]))
    slack_hi = 1e-12 * (1.0 + np.abs(outer[1]))
    assert np.all(inner[0] >= outer[0] - slack_lo)
    assert np.all(inner[1] <= outer[1] + slack_hi)


@st.composite
def _problems(draw):
    """A random network (ReLU, tanh, sigmoid, mixed; widths to 256; depth to 4) and boxes."""
    depth = draw(st.integers(1, 4))
    n_inputs = draw(st.integers(1, 8))
    widths = [draw(st.sampled_from([1, 3, 8, 16, 33, 64])) for _ in range(depth - 1)]
    if depth > 1 and draw(st.booleans()):
        widths[draw(st.integers(0, depth - 2))] = 256
    sizes = (n_inputs, *widths, draw(st.integers(1, 4)))
    hidden = st.sampled_from(["relu", "relu", "tanh", "sigmoid", "affine"])
    activations = tuple(draw(hidden) for _ in range(depth - 1)) + (
        draw(st.sampled_from(["tanh", "affine", "relu", "sigmoid"])),
    )
    seed = draw(st.integers(0, 2**31 - 1))
    n_boxes = draw(st.sampled_from([1, 1, 2, 5]))
    half_width = draw(st.sampled_from([0.01, 0.05, 0.2, 1.0]))
    symbolic = draw(st.sampled_from([True, True, False]))
    return seed, sizes, activations, n_boxes, half_width, symbolic


@settings(max_examples=80, deadline=None)
@given(problem=_problems())
def test_fast_path_is_sound_and_inside_the_general_path(problem) -> None:
    """One box and small batches: the fast path is taken, contains 10^4 sampled outputs of
    each box, lies inside the general order-1 path's bounds; the POLAR mode (same problem)
    is sound too and not narrower."""
    seed, sizes, activations, n_boxes, half_width, symbolic = problem
    network = random_network(seed, sizes, activations)
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-1.0, 1.0, size=(n_boxes, sizes[0]))
    lo, hi = centre - half_width, centre + half_width
    fast = nn_linear_fast.fast_output_bounds(network, lo, hi, symbolic, None, 32)
    assert fast is not None
    uncapped = NetworkReachSettings(2, 1, "optimized", symbolic, max_new_symbols=None)
    general = nn_linear_paths.bounds_linear(network, lo, hi, uncapped)
    _assert_inside(fast, general)
    through_api = network_output_bounds(network, lo, hi, uncapped)
    np.testing.assert_array_equal(through_api[0], fast[0])
    np.testing.assert_array_equal(through_api[1], fast[1])
    polar = network_output_bounds(network, lo, hi, POLAR)
    for box in range(n_boxes):
        outputs = network_forward(network, _samples(lo[box], hi[box], rng))
        _assert_contains(fast[0][box], fast[1][box], outputs)
        _assert_contains(polar[0][box], polar[1][box], outputs)
    # ReLU-only hidden layers, symbolic remainders (the default, as POLAR's): eq. 6 and the
    # exact chord error are never wider than POLAR (with interval remainders they can be:
    # POLAR keeps every neuron's error as a symbol)
    if symbolic and set(activations[:-1]) <= {"relu"}:
        width = fast[1] - fast[0]
        assert np.all(width <= (polar[1] - polar[0]) * (1 + 1e-9) + 1e-12)


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: f"seed{p[0]}")
@pytest.mark.parametrize("mode", ["optimized", "polar"])
def test_soundness_problems_at_order_one(problem, mode: str) -> None:
    """The soundness-test problems (ReLU, tanh, sigmoid, mixed; widths to 256; depth to 4) at
    Bernstein order 1, where the optimized mode takes the fast path: 10^4 sampled outputs of
    each of 3 boxes lie in the bounds."""
    seed, sizes, activations, half_width = problem
    network = random_network(seed, sizes, activations)
    rng = np.random.default_rng(200 + seed)
    centre = rng.uniform(-1.0, 1.0, size=(3, sizes[0]))
    lo, hi = centre - half_width, centre + half_width
    settings = NetworkReachSettings(2, 1, mode)
    lower, upper = network_output_bounds(network, lo, hi, settings)
    if mode == "optimized":
        fast = _fast(network, lo, hi)
        assert fast is not None
        np.testing.assert_array_equal(lower, fast[0])
    for box in range(3):
        outputs = network_forward(network, _samples(lo[box], hi[box], rng))
        _assert_contains(lower[box], upper[box], outputs)


@pytest.mark.parametrize("width", [64, 256])
def test_actor_bounds_equal_the_general_path(width: int) -> None:
    """The benchmark actors, 200 boxes in several chunks: the fast bounds are the general
    path's up to rounding terms (1e-12 relative), at least 10x tighter than interval
    propagation, and no wider than the POLAR mode."""
    network = random_network(0, (8, width, width, 4), ("relu", "relu", "tanh"))
    rng = np.random.default_rng(width)
    centre = rng.uniform(-1.0, 1.0, size=(200, 8))
    lo, hi = centre - 0.05, centre + 0.05
    fast = network_output_bounds(network, lo, hi, OPTIMIZED)
    general = nn_linear_paths.bounds_linear(network, lo, hi, OPTIMIZED)
    np.testing.assert_allclose(fast[0], general[0], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(fast[1], general[1], rtol=1e-12, atol=1e-13)
    ibp = interval_bounds(network, lo, hi)
    width_fast = fast[1] - fast[0]
    assert np.mean((ibp[1] - ibp[0]) / width_fast) >= 10.0
    polar = network_output_bounds(network, lo, hi, POLAR)
    assert np.all(width_fast <= (polar[1] - polar[0]) * (1 + 1e-9))
    # one box alone: the same bound (BLAS may sum in another order: ulps)
    one = network_output_bounds(network, lo[:1], hi[:1], OPTIMIZED)
    np.testing.assert_allclose(one[0], fast[0][:1], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(one[1], fast[1][:1], rtol=1e-13, atol=1e-14)


def test_batch_shapes_and_output_map() -> None:
    """(*batch, n) boxes, a single box (n,), and the POLAR output map u = s (y - o)."""
    base = random_network(12, (3, 10, 2), ("relu", "tanh"))
    network = Network(base.layers, output_offset=[0.5, -1.0], output_scale=[4.0, -2.0])
    rng = np.random.default_rng(12)
    centre = rng.uniform(-1.0, 1.0, size=(2, 5, 3))
    lo, hi = centre - 0.1, centre + 0.1
    lower, upper = network_output_bounds(network, lo, hi, OPTIMIZED)
    assert lower.shape == upper.shape == (2, 5, 2)
    single = network_output_bounds(network, lo[1, 3], hi[1, 3], OPTIMIZED)
    assert single[0].shape == (2,)
    np.testing.assert_allclose(single[0], lower[1, 3], rtol=1e-13, atol=1e-14)
    outputs = network_forward(network, _samples(lo[1, 3], hi[1, 3], rng))
    _assert_contains(lower[1, 3], upper[1, 3], outputs)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("activation", ["relu", "tanh", "sigmoid", "affine"])
def test_non_finite_bounds_leave_it_to_the_general_path(activation: str) -> None:
    """Overflowing weights: the fast path declines; the result is non-finite, never a pass."""
    network = Network(
        (
            Layer(np.full((2, 2), 1e200), np.zeros(2), activation),
            Layer(np.full((2, 2), 1e200), np.zeros(2), "relu"),
            Layer(np.full((1, 2), 1e200), np.zeros(1), "affine"),
        )
    )
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    assert _fast(network, lo, hi) is None
    lower, upper = network_output_bounds(network, lo, hi, OPTIMIZED)
    assert not (np.isfinite(lower).all() and np.isfinite(upper).all())


def test_invalid_boxes_raise_through_the_general_path() -> None:
    network = random_network(1, (2, 4, 1), ("relu", "affine"))
    bad = [
        (np.array([1.0, 0.0]), np.array([0.0, 1.0]), "lower > upper"),
        (np.zeros(3), np.ones(3), "takes 2 inputs"),
        (np.array([np.nan, 0.0]), np.ones(2), "non-finite"),
        (np.array([-np.inf, 0.0]), np.ones(2), "non-finite"),
        (np.zeros((0, 2)), np.zeros((0, 2)), None),
    ]
    for lo, hi, message in bad:
        assert _fast(network, lo, hi) is None
        if message is not None:
            with pytest.raises(ValueError, match=message):
                network_output_bounds(network, lo, hi, OPTIMIZED)


def test_symbol_cap_leaves_it_to_the_general_path() -> None:
    """More straddling neurons in a box than the cap: the fast path declines and the general
    path (which keeps the largest errors as symbols) gives a sound bound."""
    network = random_network(5, (4, 64, 64, 2), ("relu", "relu", "affine"))
    rng = np.random.default_rng(5)
    centre = rng.uniform(-1.0, 1.0, size=(1, 4))
    lo, hi = centre - 0.5, centre + 0.5
    assert _fast(network, lo, hi, cap=2) is None
    capped = NetworkReachSettings(2, 1, "optimized", max_new_symbols=2)
    lower, upper = network_output_bounds(network, lo, hi, capped)
    _assert_contains(lower[0], upper[0], network_forward(network, _samples(lo[0], hi[0], rng)))


def test_three_case_law_on_the_fast_path() -> None:
    """Stably inactive neurons give exactly 0, stably active ones the input unchanged (up to
    the rounding radius), straddling ones the chord with the exact error: the bound of
    relu(x - 5), relu(x + 5), relu(x) over x in [-1, 1]."""
    network = Network(
        (
            Layer(np.ones((3, 1)), np.array([-5.0, 5.0, 0.0]), "relu"),
            Layer(np.eye(3), np.zeros(3), "affine"),
        )
    )
    lower, upper = network_output_bounds(network, np.array([[-1.0]]), np.array([[1.0]]), OPTIMIZED)
    # exactly 0 (the next map's rounding floor adds a few subnormals: ETA multiples)
    assert -1e-300 < lower[0, 0] <= 0.0 <= upper[0, 0] < 1e-300
    assert abs(lower[0, 1] - 4.0) < 1e-12 and abs(upper[0, 1] - 6.0) < 1e-12
    # chord of relu on [-1, 1]: (y + 1) / 2 minus [0, 1/2]: range [0 - 1/2, 1] -> [-0.5, 1]
    assert abs(lower[0, 2] + 0.5) < 1e-12 and abs(upper[0, 2] - 1.0) < 1e-12
