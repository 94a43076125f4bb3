"""Bernstein fits of ReLU/tanh/sigmoid: the error interval holds on dense samples."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach.bernstein import bernstein_fit, bernstein_relu, evaluate_fit
from shield.reach.network import apply_activation

ACTS = ("relu", "tanh", "sigmoid")


def _dense_error(fit, activation: str, a: np.ndarray, b: np.ndarray, n: int = 4001):
    s = np.linspace(0.0, 1.0, n)
    y = a[:, None] + (b - a)[:, None] * s[None, :]
    y[:, -1] = b  # hit the end exactly
    return apply_activation(activation, y) - evaluate_fit(fit, y)


@settings(max_examples=80, deadline=None)
@given(
    activation=st.sampled_from(ACTS),
    order=st.integers(1, 10),
    variable=st.sampled_from(("t", "y")),
    error=st.sampled_from(("tight", "sampled")),
    n_cells=st.sampled_from((1, 3, 32)),
    centre=st.floats(-8.0, 8.0),
    widths=st.lists(st.floats(0.0, 12.0), min_size=1, max_size=8),
)
def test_error_interval_contains_dense_samples(
    activation, order, variable, error, n_cells, centre, widths
):
    widths = np.array(widths)
    a = centre - widths * np.linspace(0.1, 0.9, widths.size)
    b = a + widths
    fit = bernstein_fit(activation, a, b, order, variable=variable, error=error, n_cells=n_cells)
    error = _dense_error(fit, activation, a, b)
    assert np.all(np.isfinite(fit.err_lo)) and np.all(np.isfinite(fit.err_hi))
    assert np.all(fit.err_lo <= 0.0) and np.all(fit.err_hi >= 0.0)
    assert np.all(error.min(axis=1) >= fit.err_lo)
    assert np.all(error.max(axis=1) <= fit.err_hi)


@pytest.mark.parametrize("activation", ACTS)
def test_bounds_are_close_to_the_true_error(activation: str) -> None:
    """Sound is not enough: the bound should be within a few percent of the sampled error."""
    rng = np.random.default_rng(1)
    a = -rng.uniform(0.05, 4.0, 500)
    b = rng.uniform(0.05, 4.0, 500)
    fit = bernstein_fit(activation, a, b, 4)
    error = _dense_error(fit, activation, a, b)
    true_width = error.max(axis=1) - error.min(axis=1)
    ratio = (fit.err_hi - fit.err_lo) / true_width
    assert np.median(ratio) < 1.1
    assert np.all(ratio >= 1.0)


def test_relu_fit_is_exactly_bernstein_of_order_one_chord() -> None:
    """Order 1 is the chord: relu(y) - chord(y) in [-(-a b / (b - a)), 0]."""
    a, b = np.array([-1.0, -3.0]), np.array([3.0, 1.0])
    fit = bernstein_relu(a, b, 1, variable="y")
    np.testing.assert_allclose(fit.coeffs[:, 1], b / (b - a), rtol=1e-15)
    np.testing.assert_allclose(-fit.err_lo, -a * b / (b - a), rtol=1e-12)
    assert np.all(fit.err_hi < 1e-12)


@pytest.mark.parametrize("activation", ACTS)
def test_tighter_than_the_paper_rule(activation: str) -> None:
    """The paper's eq. BernErr adds (b - a)/m to the sampled error; our rigorous bound, which
    uses the error's derivative instead, is far smaller at m = 100 samples."""
    rng = np.random.default_rng(2)
    a = -rng.uniform(0.1, 3.0, 200)
    b = rng.uniform(0.1, 3.0, 200)
    fit = bernstein_fit(activation, a, b, 4)
    m = 100
    samples = a[:, None] + (b - a)[:, None] * (np.arange(m) + 0.5) / m
    sampled = np.abs(apply_activation(activation, samples) - evaluate_fit(fit, samples))
    paper_bound = sampled.max(axis=1) + (b - a) / m
    assert np.all(fit.error < paper_bound)


@pytest.mark.parametrize("activation", ACTS)
def test_sampled_bound_is_the_papers_rule_with_the_true_lipschitz_constant(activation) -> None:
    """error="sampled" (plain POLAR): symmetric, at least the largest sampled error at the m
    cell centres (the paper's max term), at most that plus the true Lipschitz step
    L (b - a) / (2 m) with L = sup |act' - q'| (order 1: q' = lam, a constant)."""
    rng = np.random.default_rng(5)
    a = -rng.uniform(0.05, 4.0, 300)
    b = rng.uniform(0.05, 4.0, 300)
    m = 16
    fit = bernstein_fit(activation, a, b, 1, variable="y", error="sampled", n_cells=m)
    np.testing.assert_array_equal(fit.err_lo, -fit.err_hi)
    centres = a[:, None] + (b - a)[:, None] * (np.arange(m) + 0.5) / m
    sampled = np.abs(apply_activation(activation, centres) - evaluate_fit(fit, centres)).max(1)
    lam = fit.coeffs[:, 1]
    y = np.linspace(a, b, 2001).T
    slope = np.gradient(apply_activation(activation, y), axis=1) / np.gradient(y, axis=1)
    lipschitz = np.abs(slope - lam[:, None]).max(axis=1)
    assert np.all(fit.err_hi >= sampled)
    # the true-Lipschitz step, plus 2 % of it for act''s range over the fit's slightly wider
    # domain and the rounding terms
    assert np.all(fit.err_hi <= sampled + 1.02 * lipschitz * (b - a) / (2 * m) + 1e-12)


def test_sampled_relu_bound_of_stable_neurons_is_only_rounding() -> None:
    """A stable ReLU neuron's Bernstein fit is exact (the line itself or 0): its sampled
    error has no Lipschitz step, only rounding; the exact chord error of a straddling one is
    narrower than the sampled symmetric one."""
    a, b = np.array([0.5, -3.0, -1.0]), np.array([2.0, -0.5, 3.0])
    fit = bernstein_fit("relu", a, b, 1, variable="y", error="sampled")
    assert np.all(fit.err_hi[:2] < 1e-14)
    tight = bernstein_fit("relu", a, b, 1, variable="y")
    assert tight.err_hi[2] - tight.err_lo[2] < 0.6 * (fit.err_hi[2] - fit.err_lo[2])


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="a <= b"):
        bernstein_fit("relu", np.array([1.0]), np.array([0.0]), 3)
    with pytest.raises(ValueError, match="order"):
        bernstein_fit("relu", np.array([0.0]), np.array([1.0]), 0)
    with pytest.raises(ValueError, match="finite"):
        bernstein_fit("tanh", np.array([np.nan]), np.array([1.0]), 3)
    with pytest.raises(ValueError, match="no Bernstein fit"):
        bernstein_fit("affine", np.array([0.0]), np.array([1.0]), 3)
    with pytest.raises(ValueError, match="error must be"):
        bernstein_fit("relu", np.array([0.0]), np.array([1.0]), 3, error="paper")
    with pytest.raises(ValueError, match="n_cells"):
        bernstein_fit("relu", np.array([0.0]), np.array([1.0]), 3, n_cells=0)


@settings(max_examples=40, deadline=None)
@given(
    activation=st.sampled_from(ACTS),
    lows=st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=6),
    widths=st.lists(st.floats(0.0, 30.0), min_size=6, max_size=6),
)
def test_fast_path_order_one_fits_are_sound(activation, lows, widths) -> None:
    """The linear fast path's chords (shield.reach.nn_linear) hold on dense samples."""
    from shield.reach.nn_linear import _order_one_fits

    a = np.array(lows)
    b = a + np.array(widths[: a.size])
    checks = [(a, b, False)]
    straddle = (a < 0.0) & (b > 0.0)
    if activation == "relu" and straddle.any():
        checks.append((a[straddle], b[straddle], True))
    checks.append((a, b, "sampled"))
    for lo, hi, straddling in checks:
        if straddling == "sampled":
            lam, mu, err_lo, err_hi = _order_one_fits(activation, lo, hi, False, sampled=True)
        else:
            lam, mu, err_lo, err_hi = _order_one_fits(activation, lo, hi, straddling)
        y = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 2001)[None, :]
        error = apply_activation(activation, y) - (lam[:, None] * y + mu[:, None])
        assert np.all(error.min(axis=1) >= err_lo) and np.all(error.max(axis=1) <= err_hi)
