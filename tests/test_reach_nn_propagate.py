"""Taylor-model propagation through networks: sound on sampled inputs, tighter than IBP."""

from __future__ import annotations

import numpy as np
import pytest

from shield.reach import TaylorModel, affine, bound, evaluate
from shield.reach.interval_propagation import interval_bounds
from shield.reach.network import Layer, Network, network_forward, random_network
from shield.reach.nn_reach import NetworkReachSettings, network_output_bounds, propagate_network

N_SAMPLES = 10_000

# (seed, sizes, activations, half-width): ReLU, tanh, sigmoid, mixed; widths to 256; depth to 4
PROBLEMS = [
    (1, (8, 64, 64, 4), ("relu", "relu", "tanh"), 0.05),
    (2, (4, 32, 32, 32, 2), ("relu", "relu", "relu", "affine"), 0.2),
    (3, (3, 256, 2), ("relu", "affine"), 0.1),
    (4, (2, 20, 20, 1), ("tanh", "tanh", "tanh"), 0.3),
    (5, (2, 20, 20, 1), ("sigmoid", "sigmoid", "sigmoid"), 0.5),
    (6, (5, 48, 48, 48, 48, 3), ("relu", "tanh", "sigmoid", "relu", "affine"), 0.05),
    (7, (6, 128, 128, 1), ("sigmoid", "relu", "tanh"), 0.02),
    (8, (4, 16, 16, 1), ("relu", "relu", "relu"), 1.5),
]


def _samples(lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform samples plus the box's corners along each axis (extremes are likely there)."""
    x = lo + (hi - lo) * rng.uniform(size=(N_SAMPLES, lo.shape[-1]))
    x[: 2 ** min(lo.shape[-1], 10)] = np.where(
        rng.integers(0, 2, size=(2 ** min(lo.shape[-1], 10), lo.shape[-1])).astype(bool), lo, hi
    )
    return x


def _assert_contains(lower: np.ndarray, upper: np.ndarray, outputs: np.ndarray) -> None:
    assert np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)), "non-finite bound"
    # forward evaluation in floats has its own (tiny) rounding: 1e-12 relative slack for it
    slack = 1e-12 * (1.0 + np.abs(outputs))
    assert np.all(outputs >= lower - slack), (outputs.min(axis=0), lower)
    assert np.all(outputs <= upper + slack), (outputs.max(axis=0), upper)


@pytest.mark.parametrize("problem", PROBLEMS, ids=lambda p: f"seed{p[0]}")
@pytest.mark.parametrize("mode", ["optimized", "polar"])
def test_bounds_contain_sampled_outputs(problem, mode: str) -> None:
    seed, sizes, activations, half_width = problem
    network = random_network(seed, sizes, activations)
    rng = np.random.default_rng(100 + seed)
    centre = rng.uniform(-1.0, 1.0, size=(3, sizes[0]))
    lo, hi = centre - half_width, centre + half_width
    settings = NetworkReachSettings(taylor_order=2, bernstein_order=2, mode=mode)
    lower, upper = network_output_bounds(network, lo, hi, settings)
    tm_lower, tm_upper = bound(
        propagate_network(network, TaylorModel.from_box(lo, hi, 2), settings)
    )
    ibp_lower, ibp_upper = interval_bounds(network, lo, hi)
    for box in range(3):
        outputs = network_forward(network, _samples(lo[box], hi[box], rng))
        _assert_contains(lower[box], upper[box], outputs)
        _assert_contains(tm_lower[box], tm_upper[box], outputs)
        _assert_contains(ibp_lower[box], ibp_upper[box], outputs)


@pytest.mark.parametrize(
    ("taylor_order", "bernstein_order", "symbolic", "smooth"),
    [(1, 1, True, "bernstein"), (2, 3, False, "bernstein"), (3, 2, True, "taylor")],
)
def test_other_orders_are_sound(
    taylor_order: int, bernstein_order: int, symbolic: bool, smooth: str
) -> None:
    network = random_network(11, (4, 32, 32, 2), ("relu", "sigmoid", "tanh"))
    rng = np.random.default_rng(11)
    centre = rng.uniform(-1.0, 1.0, size=(2, 4))
    lo, hi = centre - 0.15, centre + 0.15
    for mode in ("optimized", "polar"):
        settings = NetworkReachSettings(taylor_order, bernstein_order, mode, symbolic, smooth)
        lower, upper = network_output_bounds(network, lo, hi, settings)
        for box in range(2):
            _assert_contains(
                lower[box], upper[box], network_forward(network, _samples(lo[box], hi[box], rng))
            )


def test_output_map_and_batch_shapes() -> None:
    base = random_network(12, (3, 10, 2), ("relu", "tanh"))
    network = Network(base.layers, output_offset=[0.5, -1.0], output_scale=[4.0, -2.0])
    rng = np.random.default_rng(12)
    centre = rng.uniform(-1.0, 1.0, size=(2, 5, 3))
    lo, hi = centre - 0.1, centre + 0.1
    settings = NetworkReachSettings()
    lower, upper = network_output_bounds(network, lo, hi, settings)
    assert lower.shape == (2, 5, 2)
    tm = propagate_network(network, TaylorModel.from_box(lo, hi, 2), settings)
    assert tm.shape == (2, 5, 2)
    x = lo[1, 3] + (hi[1, 3] - lo[1, 3]) * rng.uniform(size=(N_SAMPLES, 3))
    outputs = network_forward(network, x)
    _assert_contains(lower[1, 3], upper[1, 3], outputs)
    tm_lo, tm_hi = bound(tm)
    _assert_contains(tm_lo[1, 3], tm_hi[1, 3], outputs)


@pytest.mark.parametrize("bernstein_order", [1, 2])
def test_three_case_law_exact_cases(bernstein_order: int) -> None:
    """Stably inactive neurons give exactly 0; stably active ones the input model unchanged
    (order 1 runs the linear fast path, whose affine rounding bound differs by ulps)."""
    network = Network((Layer(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([-5.0, 5.0]), "relu"),))
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    box = TaylorModel.from_box(lo, hi, 2)
    tm = propagate_network(network, box, NetworkReachSettings(bernstein_order=bernstein_order))
    pre = affine(network.layers[0].weight, box, network.layers[0].bias)
    assert np.all(tm.data[0, 0] == 0.0) and tm.rem_lo[0, 0] == 0.0 and tm.rem_hi[0, 0] == 0.0
    np.testing.assert_array_equal(tm.data[0, 1], pre.data[0, 1])
    if bernstein_order == 2:
        assert tm.rem_lo[0, 1] == pre.rem_lo[0, 1] and tm.rem_hi[0, 1] == pre.rem_hi[0, 1]
    else:
        assert -1e-14 < tm.rem_lo[0, 1] <= 0.0 <= tm.rem_hi[0, 1] < 1e-14
    assert tm.coeffs[0, 1, 0] == 5.0


def test_two_by_64_actor_tightness() -> None:
    """Algorithm property: at half-width 0.05 the optimized bounds are >= 10x tighter than
    interval propagation and no wider than the plain POLAR mode (fixed seeded actor)."""
    network = random_network(0, (8, 64, 64, 4), ("relu", "relu", "tanh"))
    rng = np.random.default_rng(0)
    centre = rng.uniform(-1.0, 1.0, size=(20, 8))
    lo, hi = centre - 0.05, centre + 0.05
    optimized = network_output_bounds(network, lo, hi, NetworkReachSettings(mode="optimized"))
    polar = network_output_bounds(network, lo, hi, NetworkReachSettings(mode="polar"))
    ibp = interval_bounds(network, lo, hi)
    width = optimized[1] - optimized[0]
    assert np.mean((ibp[1] - ibp[0]) / width) >= 10.0
    assert np.all(width <= (polar[1] - polar[0]) * (1.0 + 1e-9))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_finite_is_never_a_pass() -> None:
    """Overflowing weights give non-finite bounds (unknown), never finite wrong ones."""
    network = Network(
        (
            Layer(np.full((2, 2), 1e200), np.zeros(2), "relu"),
            Layer(np.full((1, 2), 1e200), np.zeros(1), "affine"),
        )
    )
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    lower, upper = network_output_bounds(network, lo, hi, NetworkReachSettings())
    assert not (np.isfinite(lower).all() and np.isfinite(upper).all())


def test_invalid_inputs() -> None:
    network = random_network(1, (2, 4, 1), ("relu", "affine"))
    with pytest.raises(ValueError, match="lower > upper"):
        network_output_bounds(
            network, np.array([1.0, 0.0]), np.array([0.0, 1.0]), NetworkReachSettings()
        )
    with pytest.raises(ValueError, match="takes 2 inputs"):
        network_output_bounds(network, np.zeros(3), np.ones(3), NetworkReachSettings())
    with pytest.raises(ValueError, match="non-finite"):
        network_output_bounds(network, np.array([np.nan, 0.0]), np.ones(2), NetworkReachSettings())
    with pytest.raises(ValueError, match="mode"):
        NetworkReachSettings(mode="fast")
    with pytest.raises(ValueError, match="bernstein_order"):
        NetworkReachSettings(bernstein_order=0)


@pytest.mark.parametrize("bernstein_order", [1, 2])
@pytest.mark.parametrize("mode", ["optimized", "polar"])
def test_nonlinear_input_models(bernstein_order: int, mode: str) -> None:
    """Input models of degree 2 (as in the closed loop): outputs at sampled domain points
    t lie in the bound of the propagated models."""
    network = random_network(21, (3, 24, 24, 2), ("relu", "tanh", "affine"))
    rng = np.random.default_rng(21)
    centre = rng.uniform(-0.5, 0.5, size=(4, 3))
    box = TaylorModel.from_box(centre - 0.2, centre + 0.2, 3)
    # x_i + 0.3 x_{i+1}^2: a genuinely nonlinear input set
    squares = box * box
    inputs = box + 0.3 * squares[:, [1, 2, 0]]
    assert inputs.degree == 2
    settings = NetworkReachSettings(3, bernstein_order, mode)
    out_lo, out_hi = bound(propagate_network(network, inputs, settings))
    t = rng.uniform(-1.0, 1.0, size=(N_SAMPLES, 3))
    for row in range(4):
        points = evaluate(inputs[row], t[:, None, :])  # (N_SAMPLES, 3) input values
        _assert_contains(out_lo[row], out_hi[row], network_forward(network, points))
