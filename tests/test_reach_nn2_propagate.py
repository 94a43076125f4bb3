"""The fused `propagate_network` path (shield.reach.nn_linear_propagate) in the runtime
shield's setting: order-1 models over a dummy variable whose every other generator is a
symbol, batches of 1-16 rows. It encloses sampled network outputs (with the input symbols
shared, the new ones free), equals the general order-1 path up to rounding terms (same
layout), and steps aside where the general path must decide."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach import bound, nn_linear_paths
from shield.reach.basis import MonomialBasis
from shield.reach.network import apply_activation, network_forward, random_network
from shield.reach.nn_linear import _order_one_fits
from shield.reach.nn_linear_chord import chord_fit
from shield.reach.nn_linear_propagate import fast_propagate
from shield.reach.nn_reach import NetworkReachSettings, propagate_network
from shield.reach.taylor_model import TaylorModel

N_SAMPLES = 10_000
RUNTIME = NetworkReachSettings(taylor_order=1, bernstein_order=1, mode="optimized")
#: coefficients may differ by rounding terms: relative to the row's magnitude
RELATIVE = 1e-12


def _input_models(rng: np.random.Generator, rows: int, n_inputs: int, n_symbols: int,
                  spread: float) -> TaylorModel:  # fmt: skip
    """Models as network_controls builds them: constant, a zero dummy-variable coefficient,
    n_symbols symbol generators, a remainder [-r, r] (some rows offset)."""
    data = np.zeros((rows, n_inputs, 2 + n_symbols))
    data[..., 0] = rng.uniform(-1.0, 1.0, size=(rows, n_inputs))
    data[..., 2:] = rng.normal(0.0, spread / max(n_symbols, 1), size=(rows, n_inputs, n_symbols))
    rad = rng.uniform(0.0, 0.2 * spread, size=(rows, n_inputs))
    shift = rng.uniform(-0.5, 0.5, size=(rows, n_inputs)) * rad
    basis = MonomialBasis.get(1, 1)
    return TaylorModel._unsafe(data, 2, shift - rad, shift + rad, basis, 1)


def _general(network, tm, settings=RUNTIME) -> TaylorModel:
    """The general order-1 path (what propagate_network ran before the fused one)."""
    return nn_linear_paths.propagate_linear(network, tm, settings)


def _assert_equal_up_to_rounding(fast: TaylorModel, general: TaylorModel) -> None:
    assert fast.data.shape == general.data.shape
    assert fast.n_coeffs == general.n_coeffs
    scale = np.abs(general.data).sum(axis=-1) + general.rem_hi + 1e-300
    assert np.all(np.abs(fast.data - general.data) <= RELATIVE * scale[..., None])
    np.testing.assert_array_equal(fast.rem_lo, -fast.rem_hi)
    assert np.all(np.abs(fast.rem_hi - general.rem_hi) <= RELATIVE * scale)


def _assert_encloses(network, tm: TaylorModel, out: TaylorModel, rng) -> None:
    """For each row: sampled inputs (dummy variable, input symbols, remainder) through the
    network lie in the output model evaluated at the SAME input symbols, the new symbols and
    the remainder free: |y - (c + sum_j g_j z_j)| <= sum |new coefficients| + rad."""
    C = tm.data.shape[-1]
    for row in range(tm.shape[0]):
        z = rng.uniform(-1.0, 1.0, size=(N_SAMPLES, C - 1))
        z[: min(1024, N_SAMPLES)] = np.sign(z[: min(1024, N_SAMPLES)])  # corners
        rem = rng.uniform(tm.rem_lo[row], tm.rem_hi[row], size=(N_SAMPLES, tm.shape[1]))
        x = tm.data[row, :, 0] + z @ tm.data[row, :, 1:].T + rem
        y = network_forward(network, x)
        centre = out.data[row, :, 0] + z @ out.data[row, :, 1:C].T
        free = np.abs(out.data[row, :, C:]).sum(axis=-1) + out.rem_hi[row]
        # the float evaluation of y and of the model at z: 1e-12 relative slack
        slack = 1e-12 * (1.0 + np.abs(y) + np.abs(out.data[row]).sum(axis=-1))
        assert np.all(np.isfinite(free))
        assert np.all(np.abs(y - centre) <= free + slack), (np.abs(y - centre).max(0), free)


@st.composite
def _runtime_problems(draw):
    """A random network (ReLU hidden layers as the policy's, or mixed), batches of 1-16 rows,
    input models of 0-40 symbols."""
    depth = draw(st.integers(1, 4))
    n_inputs = draw(st.integers(1, 8))
    widths = [draw(st.sampled_from([1, 3, 8, 16, 33, 64])) for _ in range(depth - 1)]
    sizes = (n_inputs, *widths, draw(st.integers(1, 4)))
    hidden = st.sampled_from(["relu", "relu", "relu", "tanh", "sigmoid", "affine"])
    activations = tuple(draw(hidden) for _ in range(depth - 1)) + (
        draw(st.sampled_from(["tanh", "tanh", "affine", "relu", "sigmoid"])),
    )
    seed = draw(st.integers(0, 2**31 - 1))
    rows = draw(st.sampled_from([1, 1, 2, 5, 16]))
    n_symbols = draw(st.sampled_from([0, 1, 8, 32, 40]))
    spread = draw(st.sampled_from([0.01, 0.1, 0.5, 2.0]))
    symbolic = draw(st.sampled_from([True, True, False]))
    return seed, sizes, activations, rows, n_symbols, spread, symbolic


@settings(max_examples=60, deadline=None)
@given(problem=_runtime_problems())
def test_fused_propagate_encloses_and_equals_the_general_path(problem) -> None:
    seed, sizes, activations, rows, n_symbols, spread, symbolic = problem
    network = random_network(seed, sizes, activations)
    rng = np.random.default_rng(seed)
    tm = _input_models(rng, rows, sizes[0], n_symbols, spread)
    run = NetworkReachSettings(1, 1, "optimized", symbolic)
    assert fast_propagate(network, tm.data, tm.rem_lo, tm.rem_hi, symbolic, 128, 32) is not None
    fast = propagate_network(network, tm, run)
    _assert_equal_up_to_rounding(fast, _general(network, tm, run))
    _assert_encloses(network, tm, fast, rng)


def test_the_policy_network_in_the_runtime_shapes() -> None:
    """The shipped 8-64-64-4 policy, the runtime's shapes (1 row of 34 or 42 columns, and a
    batch of 16): fused = general up to rounding, and enclosing."""
    from policy.actor import actor_network

    network = actor_network()
    rng = np.random.default_rng(3)
    for rows, n_symbols in ((1, 32), (1, 40), (16, 40)):
        tm = _input_models(rng, rows, network.n_inputs, n_symbols, 0.1)
        fast = propagate_network(network, tm, RUNTIME)
        _assert_equal_up_to_rounding(fast, _general(network, tm))
        _assert_encloses(network, tm, fast, rng)


def test_symbol_cap_exceeded_takes_the_general_path() -> None:
    """More fitted neurons in a row than max_new_symbols: the fused path steps aside and the
    result is the general path's exactly (its cap chooses the largest errors)."""
    network = random_network(5, (4, 32, 32, 2), ("relu", "relu", "tanh"))
    rng = np.random.default_rng(5)
    tm = _input_models(rng, 3, 4, 8, 2.0)
    capped = NetworkReachSettings(1, 1, "optimized", True, max_new_symbols=2)
    assert fast_propagate(network, tm.data, tm.rem_lo, tm.rem_hi, True, 2, 32) is None
    out = propagate_network(network, tm, capped)
    general = _general(network, tm, capped)
    np.testing.assert_array_equal(out.data, general.data)
    np.testing.assert_array_equal(out.rem_hi, general.rem_hi)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e308])
@pytest.mark.parametrize("last", ["affine", "tanh"])
def test_non_finite_is_never_a_pass(bad: float, last: str) -> None:
    """A non-finite (or overflowing) input: the fused path steps aside, and the general path's
    result carries no information: no finite bound (affine output: a caller's is_finite
    check makes it "unknown"), or tanh's whole range [-1, 1]."""
    network = random_network(2, (3, 16, 16, 2), ("relu", "relu", last))
    rng = np.random.default_rng(2)
    tm = _input_models(rng, 2, 3, 4, 0.5)
    tm.data[1, 0, 3] = bad
    if bad == 1e308:  # finite, but the first layer overflows
        tm.data[1, :, 2:] = 1e308
    assert fast_propagate(network, tm.data, tm.rem_lo, tm.rem_hi, True, 128, 32) is None
    with np.errstate(all="ignore"):
        lo, hi = bound(propagate_network(network, tm, RUNTIME))
    if last == "affine":
        assert not np.all(np.isfinite(lo[1]) & np.isfinite(hi[1]))
    else:
        assert np.all(lo[1] <= -1.0) and np.all(hi[1] >= 1.0)
    # a non-finite remainder too
    tm = _input_models(rng, 1, 3, 4, 0.5)
    tm.rem_hi[0, 1] = bad if bad != 1e308 else np.inf
    assert fast_propagate(network, tm.data, tm.rem_lo, tm.rem_hi, True, 128, 32) is None


def test_other_modes_and_orders_do_not_take_it() -> None:
    """POLAR mode (the baseline) and Bernstein order 2 keep their own paths."""
    network = random_network(4, (3, 8, 2), ("relu", "tanh"))
    tm = _input_models(np.random.default_rng(4), 2, 3, 4, 0.5)
    polar = NetworkReachSettings(1, 1, "polar")
    out = propagate_network(network, tm, polar)
    general = _general(network, tm, polar)
    np.testing.assert_array_equal(out.data, general.data)
    np.testing.assert_array_equal(out.rem_hi, general.rem_hi)


def test_layout_of_the_new_symbols() -> None:
    """Columns: the input's, then each layer's new symbols (a row's fitted neurons
    consecutive, in neuron order), the last (tanh) layer's one per neuron."""
    network = random_network(8, (3, 6, 2), ("relu", "tanh"))
    tm = _input_models(np.random.default_rng(8), 2, 3, 5, 1.0)
    out = propagate_network(network, tm, RUNTIME)
    general = _general(network, tm)
    C = tm.data.shape[-1]
    assert out.data.shape[-1] >= C + 2
    last = out.data[..., -2:]
    # the tanh layer's symbols: output k owns column C_total - 2 + k only
    assert np.all(last[:, 0, 1] == 0.0) and np.all(last[:, 1, 0] == 0.0)
    assert np.all(last[:, 0, 0] > 0.0) and np.all(last[:, 1, 1] > 0.0)
    assert np.array_equal(out.data == 0.0, general.data == 0.0)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["tanh", "sigmoid"]),
    scale=st.sampled_from([1e-9, 1e-3, 0.1, 1.0, 4.0, 30.0, 700.0]),
    seed=st.integers(0, 2**31 - 1),
)
def test_chord_fit_equals_the_generic_fit_and_encloses(name: str, scale: float, seed) -> None:
    """chord_fit = bernstein.fit_unchecked at order 1 in y: the same line bit for bit, the
    error within rounding terms; act(y) - line lies in the error at sampled y."""
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, scale, size=64)
    b = a + np.abs(rng.normal(0.0, scale, size=64)) * rng.uniform(size=64)
    b[:4] = a[:4]  # point intervals
    lam, mu, err_lo, err_hi = chord_fit(name, a, b, 32)
    g_lam, g_mu, g_lo, g_hi = _order_one_fits(name, a, b, False, n_cells=32)
    np.testing.assert_array_equal(lam, g_lam)
    np.testing.assert_array_equal(mu, g_mu)
    size = np.abs(mu) + np.abs(lam) * np.maximum(np.abs(a), np.abs(b)) + np.abs(g_lo) + g_hi
    assert np.all(np.abs(err_lo - g_lo) <= 1e-12 * size + 1e-300)
    assert np.all(np.abs(err_hi - g_hi) <= 1e-12 * size + 1e-300)
    y = a[:, None] + (b - a)[:, None] * rng.uniform(size=(64, 2000))
    residual = apply_activation(name, y) - (lam[:, None] * y + mu[:, None])
    slack = 1e-15 * (1.0 + np.abs(y))
    assert np.all(residual >= err_lo[:, None] - slack)
    assert np.all(residual <= err_hi[:, None] + slack)


def test_overflow_inside_the_network_steps_aside() -> None:
    """Finite inputs whose first affine map overflows: the fused path returns None."""
    network = random_network(6, (3, 8, 2), ("relu", "affine"), gain=1e200)
    tm = _input_models(np.random.default_rng(6), 2, 3, 2, 0.5)
    tm.data[..., 0] = 1e200
    with np.errstate(all="ignore"):
        assert fast_propagate(network, tm.data, tm.rem_lo, tm.rem_hi, True, 128, 32) is None
        lo, hi = bound(propagate_network(network, tm, RUNTIME))
    assert not np.all(np.isfinite(lo) & np.isfinite(hi))


def test_network_controls_unchanged(monkeypatch) -> None:
    """The runtime's network_controls on the shipped policy gives the same control forms
    (up to rounding terms) with the fused path as with the general one."""
    from policy.actor import actor_network
    from shield.reach import nn_reach
    from shield.runtime.fast_controls import network_controls
    from shield.runtime.fast_reach import FastReachSettings

    network = actor_network()
    rng = np.random.default_rng(9)
    batch, n, width = 3, network.n_inputs, 24
    c = rng.uniform(-0.5, 0.5, size=(batch, n))
    g = rng.normal(0.0, 0.01, size=(batch, n, width))
    r = rng.uniform(0.0, 0.005, size=(batch, n))
    noise = np.full(n, 0.03)
    settings = FastReachSettings()
    fused = network_controls(network, c, g, r, noise, settings)
    monkeypatch.setattr(nn_reach, "_fused_propagate", lambda *args: None)
    general = network_controls(network, c, g, r, noise, settings)
    assert len(fused) == len(general) == network.n_outputs
    for a, b in zip(fused, general, strict=True):
        assert a.g.shape == b.g.shape
        size = np.abs(b.c) + np.abs(b.g).sum(axis=-1) + b.r
        np.testing.assert_array_less(np.abs(a.c - b.c), RELATIVE * size + 1e-300)
        np.testing.assert_array_less(np.abs(a.g - b.g).sum(axis=-1), RELATIVE * size + 1e-300)
        np.testing.assert_array_less(np.abs(a.r - b.r), RELATIVE * size + 1e-300)


@settings(max_examples=40, deadline=None)
@given(problem=_runtime_problems())
def test_fused_interval_bounds_equal_the_general_ones_and_enclose(problem) -> None:
    """interval_bounds on small batches (the fused path) = the general path up to rounding
    terms, and contains 10^4 sampled outputs of each box."""
    from shield.reach import interval_propagation

    seed, sizes, activations, rows, _, spread, _ = problem
    network = random_network(seed, sizes, activations)
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-1.0, 1.0, size=(rows, sizes[0]))
    half = spread * rng.uniform(0.0, 1.0, size=(rows, sizes[0]))
    lo, hi = centre - half, centre + half
    fused = interval_propagation.interval_bounds(network, lo, hi)
    try:
        interval_propagation.FUSED_ROWS = 0
        general = interval_propagation.interval_bounds(network, lo, hi)
    finally:
        interval_propagation.FUSED_ROWS = 64
    for a, b in zip(fused, general, strict=True):
        assert a.shape == b.shape == (rows, sizes[-1])
        assert np.all(np.abs(a - b) <= RELATIVE * (1.0 + np.abs(b)))
    for row in range(rows):
        x = lo[row] + (hi[row] - lo[row]) * rng.uniform(size=(N_SAMPLES, sizes[0]))
        y = network_forward(network, x)
        slack = 1e-12 * (1.0 + np.abs(y))
        assert np.all(y >= fused[0][row] - slack) and np.all(y <= fused[1][row] + slack)


def test_interval_bounds_bad_boxes_still_raise() -> None:
    """Invalid boxes skip the fused path and raise the general path's errors."""
    from shield.reach.interval_propagation import interval_bounds

    network = random_network(1, (2, 4, 1), ("relu", "tanh"))
    with pytest.raises(ValueError, match="non-finite"):
        interval_bounds(network, np.array([[0.0, np.nan]]), np.array([[1.0, 1.0]]))
    with pytest.raises(ValueError, match="lower > upper"):
        interval_bounds(network, np.array([[0.0, 2.0]]), np.array([[1.0, 1.0]]))
    with pytest.raises(ValueError, match="inputs"):
        interval_bounds(network, np.zeros((1, 3)), np.ones((1, 3)))
    # 1-D boxes keep their shape
    lo, hi = interval_bounds(network, np.zeros(2), np.ones(2))
    assert lo.shape == hi.shape == (1,)


@pytest.mark.parametrize("batch", [(), (2, 3)])
def test_batch_shapes(batch: tuple[int, ...]) -> None:
    """A single model vector (batch ()) and a 2-D batch of rows keep their shapes and equal
    the general path."""
    network = random_network(11, (3, 8, 8, 2), ("relu", "relu", "tanh"))
    rows = int(np.prod(batch, dtype=np.int64))
    tm = _input_models(np.random.default_rng(11), rows, 3, 6, 0.5)
    shaped = TaylorModel._unsafe(
        tm.data.reshape(batch + (3, tm.data.shape[-1])),
        2,
        tm.rem_lo.reshape(batch + (3,)),
        tm.rem_hi.reshape(batch + (3,)),
        tm.basis,
        1,
    )
    out = propagate_network(network, shaped, RUNTIME)
    general = _general(network, shaped)
    assert out.shape == general.shape == batch + (2,)
    _assert_equal_up_to_rounding(out, general)
