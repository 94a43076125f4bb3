"""Operational profile: exact box masses, bandwidth rules, GMM, fixed components."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from shield.reliability.profile import (
    OperationalProfile,
    ProfileSettings,
    bandwidth_factor,
    fit_profile,
)
from shield.reliability.profile import _loo_log_likelihood as loo


def _samples(n=60, d=2, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)) * np.array([0.3, 0.1, 0.2][:d]) + np.array([1.0, -0.5, 0.0][:d])


def test_kde_box_mass_equals_numerical_integration_of_its_density():
    kde = fit_profile(_samples(25), ProfileSettings(bandwidth="silverman"))
    lo, hi = np.array([0.8, -0.6]), np.array([1.3, -0.45])

    def density(y, x):
        return float(np.exp(kde.logpdf(np.array([[x, y]])))[0])

    numeric, err = integrate.dblquad(density, lo[0], hi[0], lo[1], hi[1], epsabs=1e-10)
    exact = kde.box_mass(lo[None], hi[None])[0]
    assert err < 1e-8
    assert exact == pytest.approx(numeric, abs=1e-8)
    # ... and is not the density at the centre times the volume.
    centre = density(*(0.5 * (lo + hi))[::-1]) * np.prod(hi - lo)
    assert abs(centre - exact) > 1e-4


def test_gmm_box_mass_equals_numerical_integration():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal([0, 0], 0.1, (150, 2)), rng.normal([1, 0.5], 0.2, (150, 2))])
    gmm = fit_profile(x, ProfileSettings(method="gmm"))
    assert gmm.n_components == 2
    assert sorted(gmm.weights) == pytest.approx([0.5, 0.5], abs=0.02)
    lo, hi = np.array([-0.1, -0.2]), np.array([0.6, 0.4])
    numeric, _ = integrate.dblquad(
        lambda y, x_: float(np.exp(gmm.logpdf(np.array([[x_, y]])))[0]), lo[0], hi[0], lo[1], hi[1]
    )
    assert gmm.box_mass(lo[None], hi[None])[0] == pytest.approx(numeric, abs=1e-7)


def test_far_tail_mass_keeps_its_relative_accuracy():
    p = OperationalProfile(np.ones(1), np.zeros((1, 1)), np.ones((1, 1)), "kde")
    mass = p.box_mass(np.array([[9.0]]), np.array([[10.0]]))[0]
    exact = stats.norm.sf(9.0) - stats.norm.sf(10.0)
    assert mass == pytest.approx(exact, rel=1e-10)


boxes = st.tuples(
    st.floats(-2, 2), st.floats(0, 2), st.floats(-2, 2), st.floats(0, 2), st.floats(0.01, 0.99)
)


@settings(max_examples=60, deadline=None)
@given(boxes)
def test_box_mass_is_additive_bounded_and_total_one(box):
    x0, wx, y0, wy, frac = box
    kde = fit_profile(_samples(40, seed=1))
    lo, hi = np.array([x0, y0]), np.array([x0 + wx, y0 + wy])
    cut = x0 + frac * wx
    left = kde.box_mass(lo[None], np.array([[cut, hi[1]]]))[0]
    right = kde.box_mass(np.array([[cut, lo[1]]]), hi[None])[0]
    whole = kde.box_mass(lo[None], hi[None])[0]
    assert 0.0 <= whole <= 1.0
    assert left + right == pytest.approx(whole, abs=1e-13)
    everything = kde.box_mass(np.full((1, 2), -np.inf), np.full((1, 2), np.inf))[0]
    assert everything == pytest.approx(1.0, abs=1e-14)


def test_bandwidth_rules_and_cross_validation():
    assert bandwidth_factor("scott", 100, 4) == pytest.approx(100 ** (-1 / 8))
    assert bandwidth_factor("silverman", 100, 1) == pytest.approx((4 / 300) ** 0.2)
    x = _samples(120, 2, seed=4)
    sigma = x.std(axis=0, ddof=1)
    scott = fit_profile(x, ProfileSettings(bandwidth="scott"))
    cv = fit_profile(x, ProfileSettings(bandwidth="cv"))
    np.testing.assert_allclose(scott.scales[0], sigma * 120 ** (-1 / 6))
    # Cross-validation maximises the leave-one-out likelihood, so it beats Scott's rule.
    assert loo(x, cv.scales[0]) >= loo(x, scott.scales[0]) - 1e-9


def test_fixed_components_are_point_masses():
    x = np.zeros((50, 3))
    x[:, 0] = _samples(50, 1)[:, 0]
    x[:, 2] = 0.25  # e.g. every mission starts at the same depth
    p = fit_profile(x)
    assert list(p.fixed_dims) == [1, 2] and list(p.active_dims) == [0]
    assert np.all(p.scales[:, 1:] == 0) and p.fixed_values.tolist() == [0.0, 0.25]
    inside = p.box_mass(np.array([[-9, -1, 0.2]]), np.array([[9, 1, 0.25]]))[0]
    missing = p.box_mass(np.array([[-9, -1, 0.26]]), np.array([[9, 1, 0.3]]))[0]
    assert inside == pytest.approx(1.0) and missing == 0.0
    assert np.isneginf(p.logpdf(np.array([[1.0, 0.0, 0.3]])))[0]
    draws = p.sample(200, np.random.default_rng(0))
    assert np.all(draws[:, 2] == 0.25)


def test_samples_follow_the_mixture():
    p = OperationalProfile(
        np.array([0.3, 0.7]), np.array([[0.0], [2.0]]), np.array([[0.1], [0.2]]), "gmm"
    )
    draws = p.sample(20000, np.random.default_rng(1))[:, 0]
    assert np.mean(draws) == pytest.approx(0.3 * 0 + 0.7 * 2, abs=0.02)
    assert np.mean(draws < 1.0) == pytest.approx(0.3, abs=0.015)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.ones((1, 2)), "at least 2"),
        (np.array([[0.0, math.nan], [1, 2]]), "non-finite"),
        (np.ones((5, 2)), "every component is fixed"),
    ],
)
def test_bad_samples_raise_clear_errors(bad, message):
    with pytest.raises(ValueError, match=message):
        fit_profile(bad)


def test_bad_settings_and_boxes_raise():
    with pytest.raises(ValueError, match="bandwidth"):
        ProfileSettings(bandwidth="wide")
    p = fit_profile(_samples(10))
    with pytest.raises(ValueError, match="lo <= hi"):
        p.box_mass(np.array([[1.0, 1.0]]), np.array([[0.0, 2.0]]))
