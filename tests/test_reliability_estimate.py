"""pfd from OP masses and verdicts, bootstrap bound, Monte Carlo and Clopper-Pearson, KL."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from shield.reliability.assess import AssessmentSettings, assess_samples
from shield.reliability.estimate import EstimateSettings, estimate_pfd
from shield.reliability.executor import ExecutorSettings
from shield.reliability.kl import kl_convergence, kl_divergence
from shield.reliability.montecarlo import clopper_pearson_upper, monte_carlo
from shield.reliability.partitions import grid_cells, radius_cells
from shield.reliability.profile import OperationalProfile, ProfileSettings, fit_profile
from shield.reliability.reference import ThresholdSystem, true_pfd
from shield.reliability.verdicts import VerifyCells


def _missions(n, seed=0):
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 8))
    x[:, 0] = rng.normal(0.0, 0.2, n)
    x[:, 1] = rng.normal(0.0, 0.1, n)
    x[:, 3] = rng.normal(0.0, 0.05, n)
    return x


SERIAL = ExecutorSettings(kind="serial", progress=False)


def test_all_verified_and_none_verified_give_the_union_mass():
    x = _missions(40)
    profile = fit_profile(x)
    cells = radius_cells(x, 0.05)
    fn = VerifyCells(ThresholdSystem(threshold=10.0).verifier)
    est = estimate_pfd(
        profile, cells, fn(cells.lo, cells.hi), x, settings=EstimateSettings(0.95, 0)
    )
    # Up to the rounding margin taken off the credited mass (estimate.py).
    assert 0.0 < est.failing_mass < 1e-10
    assert est.pfd == pytest.approx(est.uncovered_mass, abs=1e-10)
    assert est.verified_mass + est.failing_mass + est.uncovered_mass == pytest.approx(1.0)
    assert est.cell_credit.sum() <= est.cell_mass.sum() + 1e-12  # overlaps counted once
    fail = VerifyCells(ThresholdSystem(threshold=-10.0).verifier)
    est = estimate_pfd(
        profile, cells, fail(cells.lo, cells.hi), x, settings=EstimateSettings(0.95, 0)
    )
    assert est.pfd == 1.0 and est.reliability == 0.0


def test_interval_estimate_is_at_least_as_conservative_as_monte_carlo():
    system = ThresholdSystem(threshold=0.25)
    settings = AssessmentSettings(
        radius=(0.06, 0.06, 0.0, 0.05, 0, 0, 0, 0),
        mc_samples=4000,
        verified_mc=False,  # tests/test_reliability_verified_mc.py covers that estimate
        executor=SERIAL,
        estimate=EstimateSettings(bootstrap=100),
    )
    a = assess_samples(_missions(300), system, settings)
    exact = true_pfd(a.profile, 0.25)
    assert a.estimate.pfd >= exact  # sound verdicts + exact masses
    assert a.estimate.pfd_upper >= a.estimate.pfd
    assert a.estimate.pfd_upper >= a.monte_carlo.pfd and a.conservative
    assert a.monte_carlo.pfd_upper >= exact  # Clopper-Pearson covers the truth (fixed seed)
    assert abs(a.monte_carlo.pfd - exact) < 4 * math.sqrt(exact * (1 - exact) / 4000)
    # More missions, more coverage: the prefix curve never rises.
    assert np.all(np.diff(a.estimate.prefix_pfd) <= 1e-15)


def test_grid_cells_approach_the_true_pfd_from_above():
    x = _missions(200, seed=3)[:, :2]
    profile = fit_profile(x)
    exact = true_pfd(profile, 0.25)
    fn = VerifyCells(ThresholdSystem(threshold=0.25).verifier)
    previous = 1.0
    for n in (4, 16, 64):
        cells = grid_cells(x.min(0) - 0.6, x.max(0) + 0.6, n)
        est = estimate_pfd(
            profile, cells, fn(cells.lo, cells.hi), x, settings=EstimateSettings(bootstrap=0)
        )
        assert exact <= est.pfd <= previous + 1e-12
        previous = est.pfd
    assert previous - exact < 0.02


def test_bootstrap_band_shrinks_with_more_missions_and_gmm_bootstrap_works():
    widths = []
    for n in (50, 300):
        x = _missions(n, seed=7)
        profile = fit_profile(x)
        cells = radius_cells(x, 0.08)
        results = VerifyCells(ThresholdSystem(0.25).verifier)(cells.lo, cells.hi)
        est = estimate_pfd(profile, cells, results, x, settings=EstimateSettings(bootstrap=200))
        assert est.pfd_lower <= est.pfd <= est.pfd_upper
        widths.append(np.quantile(est.bootstrap_pfd, 0.95) - np.quantile(est.bootstrap_pfd, 0.05))
    assert widths[1] < widths[0]
    x = _missions(80, seed=8)
    gs = ProfileSettings(method="gmm", gmm_max_components=3)
    gmm = fit_profile(x, gs)
    cells = radius_cells(x, 0.08)
    results = VerifyCells(ThresholdSystem(0.25).verifier)(cells.lo, cells.hi)
    est = estimate_pfd(gmm, cells, results, x, gs, EstimateSettings(bootstrap=10))
    assert est.bootstrap_pfd.size == 10 and est.pfd_upper >= est.pfd >= true_pfd(gmm, 0.25)


def test_clopper_pearson_upper_bound():
    # k = 0 has the closed form 1 - (1 - c)^(1/n).
    assert clopper_pearson_upper(0, 50, 0.95) == pytest.approx(1 - 0.05 ** (1 / 50), rel=1e-12)
    assert clopper_pearson_upper(7, 7, 0.95) == 1.0
    for k in (1, 5, 30):
        p = clopper_pearson_upper(k, 100, 0.9)
        # The bound is the p at which seeing <= k failures has probability 1 - c.
        assert stats.binom.cdf(k, 100, p) == pytest.approx(0.1, abs=1e-9)
    ks = np.arange(0, 11)
    assert np.all(np.diff(clopper_pearson_upper(ks, np.full(11, 10), 0.95)) > 0)
    with pytest.raises(ValueError):
        clopper_pearson_upper(3, 2, 0.95)


def test_monte_carlo_counts_failures_of_known_probability():
    p = OperationalProfile(np.ones(1), np.zeros((1, 1)), np.ones((1, 1)), "kde")
    mc = monte_carlo(p, lambda s: s[:, 0] > 1.0, 5000, seed=2, batch_size=700)
    assert mc.n_samples == 5000 and mc.running_failures[-1] == mc.failures
    exact = stats.norm.sf(1.0)
    assert abs(mc.pfd - exact) < 4 * math.sqrt(exact * (1 - exact) / 5000)
    assert mc.pfd < mc.pfd_upper
    n, pfd, upper = mc.running()
    assert n[-1] == 5000 and pfd[-1] == mc.pfd and np.all(upper >= pfd)


def test_kl_of_gaussians_and_convergence():
    p = OperationalProfile(np.ones(1), np.array([[0.0, 1.0]]), np.array([[1.0, 0.5]]), "gmm")
    q = OperationalProfile(np.ones(1), np.array([[0.3, 1.0]]), np.array([[1.5, 0.5]]), "gmm")
    kl, se = kl_divergence(p, q, n_draws=20000)
    # Closed form for one dimension: log(s_q/s_p) + (s_p^2 + (m_p-m_q)^2) / (2 s_q^2) - 1/2.
    exact = math.log(1.5) + (1 + 0.09) / (2 * 2.25) - 0.5
    assert abs(kl - exact) < 4 * se + 1e-3
    assert kl_divergence(p, p)[0] == 0.0
    points = kl_convergence(np.random.default_rng(0).normal(size=(400, 2)), step=50)
    assert [pt.n_samples for pt in points] == [100, 150, 200, 250, 300, 350, 400]
    assert points[-1].kl < points[0].kl
    assert all(pt.kl > -4 * pt.stderr for pt in points)


@settings(max_examples=15, deadline=None)
@given(st.floats(-0.4, 0.4), st.floats(0.005, 0.2), st.integers(0, 3))
def test_interval_pfd_never_undercuts_the_true_pfd(threshold, radius, split):
    x = _missions(60, seed=11)
    profile = fit_profile(x)
    cells = radius_cells(x, radius)
    fn = VerifyCells(ThresholdSystem(threshold).verifier, split_budget=1 + 2 * split)
    est = estimate_pfd(
        profile, cells, fn(cells.lo, cells.hi), x, settings=EstimateSettings(bootstrap=0)
    )
    assert est.pfd >= true_pfd(profile, threshold)
    total = est.verified_mass + est.failing_mass + est.uncovered_mass
    assert total == pytest.approx(1.0, abs=1e-9)
