"""Verified Monte Carlo: Monte Carlo's own draws, each proven safe by its cell or failing."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from shield.reliability.assess import AssessmentSettings, assess_samples
from shield.reliability.estimate import EstimateSettings
from shield.reliability.executor import ExecutorSettings
from shield.reliability.reference import ThresholdSystem
from shield.reliability.report import summary
from shield.reliability.verdicts import CellResult
from shield.reliability.verified_mc import proven_safe

SERIAL = ExecutorSettings(kind="serial", progress=False)
RADIUS = (0.06, 0.06, 0.0, 0.05, 0, 0, 0, 0)


def _missions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 8))
    x[:, 0] = rng.uniform(-0.5, 0.5, n)
    x[:, 1] = rng.uniform(-0.3, 0.3, n)
    x[:, 3] = rng.uniform(-0.2, 0.2, n)
    return x


def _settings(**changes) -> AssessmentSettings:
    base = AssessmentSettings(
        radius=RADIUS, mc_samples=1000, executor=SERIAL, estimate=EstimateSettings(bootstrap=50)
    )
    return replace(base, **changes)


def test_verified_mc_counts_exactly_the_draws_the_exact_verifier_cannot_prove():
    threshold = 0.2
    a = assess_samples(_missions(300), ThresholdSystem(threshold), _settings())
    v, mc = a.verified_mc, a.monte_carlo
    # the reference verifier proves a cell iff its x upper end is <= threshold
    expected = int(np.sum(mc.states[:, 0] + RADIUS[0] > threshold))
    assert v.n_samples == mc.n_samples == 1000 and v.unproven == expected
    assert v.pfd == expected / 1000
    # on the same draws every simulated failure is unproven: never below Monte Carlo
    assert v.pfd >= mc.pfd and v.binomial_upper >= mc.pfd_upper and v.contradictions == 0
    assert v.pfd_upper >= v.binomial_upper and a.conservative
    assert v.bootstrap_pfd.size == 50 and np.all((v.bootstrap_pfd >= 0) & (v.bootstrap_pfd <= 1))
    # it is the informative one here: the 8-D cell masses are far smaller than the OP
    assert v.pfd < 0.5 < a.estimate.pfd


def test_summary_keeps_its_keys_and_reports_the_chosen_estimate():
    system = ThresholdSystem(0.2)
    keys = {"missions", "cells", "pfd", "pfd_upper", "mc_samples", "mc_pfd", "mc_pfd_upper"}
    cells = assess_samples(_missions(120), system, _settings(mc_samples=300, reported="cells"))
    assert set(summary(cells)) == keys and summary(cells)["pfd"] == cells.estimate.pfd
    default = assess_samples(_missions(120), system, _settings(mc_samples=300))
    assert set(summary(default)) == keys and summary(default)["pfd"] == default.partitions.pfd
    chosen = assess_samples(
        _missions(120), system, _settings(mc_samples=300, reported="verified-mc")
    )
    s = summary(chosen)
    assert set(s) == keys
    assert (s["pfd"], s["pfd_upper"]) == (chosen.verified_mc.pfd, chosen.verified_mc.pfd_upper)
    off = assess_samples(_missions(120), system, _settings(mc_samples=300, verified_mc=False))
    assert off.verified_mc is None


def test_proven_safe_uses_the_verified_sub_boxes_of_each_draws_own_cell():
    lo = np.zeros((1, 2))
    half = CellResult("partial", lo, np.array([[0.5, 1.0]]), 3)
    whole = CellResult("verified", lo, np.ones((1, 2)), 1)
    violated = CellResult("violated", lo, np.ones((1, 2)), 1)
    unknown = CellResult("unknown", np.zeros((0, 2)), np.zeros((0, 2)), 1)
    points = np.array([[0.25, 0.5], [0.75, 0.5], [0.75, 0.5], [0.2, 0.2], [0.2, 0.2]])
    got = proven_safe(points, [half, half, whole, violated, unknown])
    np.testing.assert_array_equal(got, [True, False, True, False, False])


@dataclass(frozen=True)
class _LyingVerifier:
    """Proves every cell, while the system fails everywhere: an unsound verifier."""

    fingerprint: str = "lying"

    def verify_cells(self, lo, hi):
        return ["verified"] * lo.shape[0]


@dataclass(frozen=True)
class _LyingSystem:
    state_names: tuple[str, ...] = ThresholdSystem().state_names
    description: str = "every mission fails, every cell is 'verified'"

    @property
    def verifier(self):
        return _LyingVerifier()

    def failure_fn(self, states):
        return np.ones(states.shape[0], bool)


def test_a_verifier_that_contradicts_the_simulator_is_caught():
    a = assess_samples(_missions(60), _LyingSystem(), _settings(mc_samples=100))
    assert a.verified_mc.contradictions == 100 and a.verified_mc.pfd == 0.0
    assert not a.conservative


def test_reported_verified_mc_needs_monte_carlo(tmp_path, capsys):
    from shield.cli import main

    code = main(
        ["reliability", str(tmp_path), "--estimate", "verified-mc", "--mc-samples", "0", "--json"]
    )
    assert code == 2 and "--estimate verified-mc" in capsys.readouterr().err


@pytest.mark.parametrize("n", [1, 7])
def test_running_figures_end_at_the_totals(n):
    a = assess_samples(_missions(40), ThresholdSystem(0.0), _settings(mc_samples=n))
    k, p, up = a.verified_mc.running()
    assert k[-1] == n and p[-1] == a.verified_mc.pfd and up[-1] == a.verified_mc.binomial_upper
