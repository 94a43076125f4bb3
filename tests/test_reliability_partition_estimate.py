"""The partitions estimate: OP mass of coarse partitions x the share of sub-cells not proven."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reliability.assess import AssessmentSettings, assess_samples
from shield.reliability.estimate import EstimateSettings
from shield.reliability.executor import ExecutorSettings
from shield.reliability.partition_estimate import (
    Partitions,
    PartitionSettings,
    allocate_subcells,
    bootstrap_masses,
    build_partitions,
    estimate_from_verdicts,
    load_partition_settings,
    sample_in_box,
)
from shield.reliability.partitions import grid_cells
from shield.reliability.profile import OperationalProfile, ProfileSettings, fit_profile
from shield.reliability.reference import ThresholdSystem, true_pfd
from shield.reliability.report import summary

# the same threshold system and missions as the verified Monte Carlo tests
from tests.test_reliability_verified_mc import RADIUS, SERIAL, _missions


@st.composite
def _verdicts(draw):
    """Partitions with masses summing to <= 1, sub-cells with verdicts and simulated
    outcomes where a simulated failure is never proven safe (a sound verifier)."""
    n_parts = draw(st.integers(1, 6))
    raw = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n_parts, max_size=n_parts)))
    covered = draw(st.floats(0.5, 1.0))
    mass = covered * raw / raw.sum() if raw.sum() > 0 else np.zeros(n_parts)
    n_sub = draw(st.integers(0, 60))
    owner = np.array(draw(st.lists(st.integers(0, n_parts - 1), min_size=n_sub, max_size=n_sub)))
    safe = np.array(draw(st.lists(st.booleans(), min_size=n_sub, max_size=n_sub)), dtype=bool)
    fail_if_unsafe = draw(st.lists(st.booleans(), min_size=n_sub, max_size=n_sub))
    failed = ~safe & np.array(fail_if_unsafe, dtype=bool)
    proven = np.array(draw(st.lists(st.booleans(), min_size=n_parts, max_size=n_parts)))
    # a partition proven whole has only proven (and so never failing) sub-cells
    in_proven = proven[owner.astype(int)] if n_sub else np.zeros(0, bool)
    safe, failed = safe | in_proven, failed & ~in_proven
    lo = np.arange(n_parts, dtype=float)[:, None] * np.ones((1, 2))
    parts = Partitions(lo, lo + 1.0, mass, max(0.0, 1.0 - mass.sum()), (n_parts, 1))
    return parts, proven, owner.astype(int), safe, failed


@settings(max_examples=150, deadline=None)
@given(
    case=_verdicts(),
    replicates=st.integers(0, 30),
    seed=st.integers(0, 1000),
    how=st.sampled_from(["beta", "binomial"]),
)
def test_partition_sum_properties(case, replicates, seed, how):
    parts, proven, owner, safe, failed = case
    rng = np.random.default_rng(seed)
    # replicate masses: the full-data masses jittered, still summing to <= 1
    jitter = parts.mass * rng.uniform(0.8, 1.2, size=(replicates, len(parts)))
    g_star = jitter / np.maximum(1.0, jitter.sum(axis=1, keepdims=True))
    e = estimate_from_verdicts(
        parts, proven, owner, safe, failed, g_star, 0.9, seed, verdict_bootstrap=how
    )
    assert abs(parts.mass.sum() + e.uncovered - 1.0) <= 1e-12
    # f_i >= mc_i in every partition: a colliding start is never proven safe
    assert np.all(e.failure >= e.mc_rate) and e.contradictions == 0
    assert np.all(e.failure[proven] == 0.0)
    assert np.all(e.failure[(e.n_sub == 0) & ~proven] == 1.0)
    # pfd is the paper's sum plus the uncovered mass (plus the rounding allowance)
    direct = float(np.sum(parts.mass * e.failure) + e.uncovered)
    assert direct - 1e-12 <= e.pfd <= min(1.0, direct + 1e-12)
    assert e.stratified_mc <= e.pfd + 1e-12 and e.pfd <= e.pfd_upper <= 1.0
    assert e.bootstrap_pfd.size == replicates and np.all(e.bootstrap_pfd <= 1.0)
    # the running curve ends at the totals and never undercuts its own stratified MC
    if owner.size:
        assert e.running_n[-1] == owner.size and e.running_pfd[-1] == e.pfd
        assert np.all(e.running_upper >= e.running_pfd)
        assert np.all(e.running_mc <= e.running_pfd + 1e-12)


def test_a_failure_proven_safe_is_counted_as_a_contradiction():
    parts = Partitions(np.zeros((1, 1)), np.ones((1, 1)), np.array([1.0]), 0.0, (1,))
    safe, failed = np.ones(3, bool), np.array([True, False, False])
    e = estimate_from_verdicts(parts, np.zeros(1, bool), np.zeros(3, int), safe, failed, [], 0.9)
    assert e.contradictions == 1 and e.mc_rate[0] > e.failure[0]


def test_the_beta_bootstrap_keeps_a_spread_where_no_sub_cell_failed():
    parts = Partitions(np.zeros((2, 1)), np.ones((2, 1)), np.array([0.5, 0.5]), 0.0, (2,))
    owner = np.repeat([0, 1], 30)
    safe = np.ones(60, bool)
    safe[30:36] = False  # partition 1: 6 of 30 not proven; partition 0: all proven
    g_star = np.tile(parts.mass, (400, 1))  # no OP uncertainty: only the verdicts'
    args = (parts, np.zeros(2, bool), owner, safe, np.zeros(60, bool), g_star, 0.95)
    beta = estimate_from_verdicts(*args, verdict_bootstrap="beta")
    binomial = estimate_from_verdicts(*args, verdict_bootstrap="binomial")
    assert beta.pfd == binomial.pfd and abs(beta.pfd - 0.1) < 1e-12
    assert binomial.pfd_upper > binomial.pfd and beta.pfd_upper > binomial.pfd_upper
    # the Beta replicates' mean is (k + 1) / (n + 1) per partition: above the point estimate
    assert abs(beta.bootstrap_pfd.mean() - 0.5 * (1 / 31 + 7 / 31)) < 0.01


def _profile_2d() -> OperationalProfile:
    means = np.array([[0.0, 0.0], [1.0, -0.5]])
    scales = np.array([[0.3, 0.2], [0.5, 0.1]])
    return OperationalProfile(np.array([0.3, 0.7]), means, scales, "kde")


@pytest.mark.parametrize("box", [((-0.2, -0.4), (0.6, 0.1)), ((1.8, -0.6), (2.4, -0.3))])
def test_conditional_draws_stay_in_the_box_and_match_rejection_sampling(box):
    profile = _profile_2d()
    lo, hi = np.array(box[0]), np.array(box[1])
    draws = sample_in_box(profile, lo, hi, 4000, np.random.default_rng(1))
    assert np.all((draws >= lo) & (draws <= hi))
    # reference: draws from the whole OP, kept when inside the box
    ref = profile.sample(400_000, np.random.default_rng(2))
    ref = ref[np.all((ref >= lo) & (ref <= hi), axis=1)]
    assert ref.shape[0] > 500
    se = np.sqrt(draws.var(axis=0) / 4000 + ref.var(axis=0) / ref.shape[0])
    np.testing.assert_array_less(np.abs(draws.mean(axis=0) - ref.mean(axis=0)), 5 * se)


def test_conditional_draws_far_in_the_tail_keep_their_precision():
    profile = OperationalProfile(np.ones(1), np.zeros((1, 1)), np.ones((1, 1)), "kde")
    draws = sample_in_box(profile, np.array([9.0]), np.array([9.5]), 2000, np.random.default_rng(0))
    # truncated normal on [9, 9.5]: mean ~ 9 + 1/9.1, and every draw finite and inside
    assert np.all(np.isfinite(draws)) and np.all((draws >= 9.0) & (draws <= 9.5))
    assert abs(draws.mean() - 9.108) < 0.01


def test_partitions_cover_the_op_and_their_masses_add_up():
    x = _missions(200)
    profile = fit_profile(x)
    parts = build_partitions(profile, x, (3, 2, 1, 2, 1, 1, 1, 1), margin=4.0)
    assert len(parts) == 12  # z, u, v, w, r are fixed in these missions: one bin each
    assert abs(parts.mass.sum() + parts.uncovered - 1.0) < 1e-12
    assert 0.0 <= parts.uncovered < 1e-3
    narrow = build_partitions(profile, x, (3, 2, 1, 2, 1, 1, 1, 1), margin=0.0)
    assert narrow.uncovered > 10 * parts.uncovered  # the margin is what keeps it small


def test_grid_takes_cells_per_component():
    grid = grid_cells(np.zeros(3), np.array([1.0, 2.0, 0.0]), (2, 3, 5))
    assert len(grid) == 6  # the last component has no width: one cell
    assert np.allclose(np.unique(grid.hi[:, 1]), [2 / 3, 4 / 3, 2.0])
    with pytest.raises(ValueError, match="n_per_dim"):
        grid_cells(np.zeros(2), np.ones(2), (2, 0))


@settings(max_examples=100, deadline=None)
@given(
    raw=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20),
    total=st.integers(0, 5000),
    minimum=st.integers(0, 50),
)
def test_allocation_is_proportional_with_a_floor(raw, total, minimum):
    mass = np.array(raw) / max(1.0, sum(raw))
    s = PartitionSettings(subcells=total, min_subcells=minimum, min_mass=0.01)
    n = allocate_subcells(mass, s)
    assert np.all(n[mass == 0] == 0)
    assert np.all(n[mass >= 0.01] >= minimum)
    assert np.all(np.abs(n - total * mass) <= np.maximum(0.5, minimum) + 1e-9)


def test_bootstrap_refits_the_op_on_resampled_missions():
    x = _missions(150)
    profile = fit_profile(x)
    parts = build_partitions(profile, x, (2, 2, 1, 1, 1, 1, 1, 1), margin=4.0)
    g = bootstrap_masses(
        profile, x, ProfileSettings(), parts.lo, parts.hi, 60, np.random.default_rng(0)
    )
    assert g.shape == (60, 4) and np.all(g.sum(axis=1) <= 1.0 + 1e-12)
    assert np.all(g.std(axis=0) > 0)  # the OP's own uncertainty is in the replicates
    assert np.all(np.abs(g.mean(axis=0) - parts.mass) < 4 * g.std(axis=0) + 1e-3)
    gmm = fit_profile(x, ProfileSettings(method="gmm", gmm_max_components=2))
    g2 = bootstrap_masses(
        gmm, x, ProfileSettings(method="gmm"), parts.lo, parts.hi, 5, np.random.default_rng(0)
    )
    assert g2.shape == (5, 4) and np.all(g2.std(axis=0) > 0)


def test_partitions_estimate_on_the_reference_system():
    threshold = 0.2
    a = assess_samples(
        _missions(300),
        ThresholdSystem(threshold),
        AssessmentSettings(
            radius=RADIUS,
            mc_samples=2000,
            executor=SERIAL,
            estimate=EstimateSettings(bootstrap=100),
            partitions=PartitionSettings(bins=(2, 2, 1, 2, 1, 1, 1, 1), subcells=800),
        ),
    )
    p, mc = a.partitions, a.monte_carlo
    exact = true_pfd(a.profile, threshold)
    # partitions wholly below the threshold are proven whole (f = 0, sub-cells not verified)
    below = p.parts.hi[:, 0] <= threshold
    assert below.any() and np.array_equal(p.proven_whole, below)
    assert sum(p.subcell_status.values()) == int(p.n_sub[~below].sum())
    # every draw is proven iff its cell's x end is below the threshold (exact verifier)
    unproven = p.draws[:, 0] + RADIUS[0] > threshold
    np.testing.assert_array_equal(~p.safe, unproven)
    assert p.contradictions == 0 and np.all(p.failure >= p.mc_rate)
    assert p.stratified_mc <= p.pfd <= p.pfd_upper
    # at least as conservative as Monte Carlo, and above the truth
    assert p.pfd >= mc.pfd and p.pfd_upper >= mc.pfd_upper and p.pfd >= exact
    assert a.conservative
    assert summary(a)["pfd"] == p.pfd and summary(a)["pfd_upper"] == p.pfd_upper
    assert a.certified_mass >= p.parts.mass[below].sum() * (1 - 1e-9)


def test_partition_settings_from_the_config(tmp_path):
    from shield.plant.config_io import ConfigError
    from shield.reliability.docking import DEFAULT_CONFIG

    assert load_partition_settings().bins == PartitionSettings().bins
    bad = tmp_path / "r.toml"
    bad.write_text(DEFAULT_CONFIG.read_text().replace("psi = 3, ", ""))
    with pytest.raises(ConfigError, match="partitions.bins"):
        load_partition_settings(bad)
    bad.write_text(DEFAULT_CONFIG.read_text().replace("x = 2,", "x = 0,"))
    with pytest.raises(ConfigError, match=r"partitions\.bins\.x.*out of range"):
        load_partition_settings(bad)


def test_docking_partitions_over_whole_missions_agree_with_simulation():
    """The shipped system: no colliding start is proven safe, f_i >= mc_i, and the proven
    sub-cells' boxes, re-simulated from many starts, never touch the cage."""
    import torch

    torch.set_num_threads(1)
    from policy.actor import load_actor
    from shield.plant import load_cage, load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate
    from shield.reliability.docking import docking_system
    from shield.reliability.montecarlo import monte_carlo
    from shield.reliability.partition_estimate import run_partition_estimate
    from shield.reliability.verdicts import VerifyCells
    from tests.test_reliability_fast_engine import _points

    system = docking_system()
    x = load_profile().sample(np.random.default_rng(7), 60)
    profile = fit_profile(x)
    p = run_partition_estimate(
        profile,
        x,
        VerifyCells(system.verifier, 1),
        system.failure_fn,
        np.full(8, 0.004),
        PartitionSettings(bins=(1, 3, 1, 3, 1, 1, 1, 1), subcells=72, min_subcells=4),
        ProfileSettings(),
        0.95,
        50,
        0,
        SERIAL,
    )
    assert p.failed.any() and p.safe.sum() >= 20  # both kinds occur: the checks bite
    assert p.contradictions == 0 and not np.any(p.safe & p.failed)
    assert np.all(p.failure >= p.mc_rate) and p.stratified_mc <= p.pfd <= p.pfd_upper
    mc = monte_carlo(profile, system.failure_fn, 400, seed=1)
    assert p.pfd >= mc.pfd and p.pfd_upper >= mc.pfd_upper  # at least as conservative
    rng = np.random.default_rng(5)
    for lo, hi in list(zip(p.proven_lo, p.proven_hi, strict=True))[:8]:
        starts = _points(lo, hi, rng, 40)
        sim = simulate(starts, load_actor().act, 200, load_vehicle(), 0.1, 5, load_cage())
        assert not sim.collided.any(), "a proven sub-cell's start touched the cage"


def test_the_pool_and_the_cache_give_the_same_estimate(tmp_path):
    from shield.reliability.partition_estimate import run_partition_estimate
    from shield.reliability.verdicts import VerifyCells

    x = _missions(80)
    profile = fit_profile(x)
    system = ThresholdSystem(0.2)
    part = PartitionSettings(bins=(2, 2, 1, 1, 1, 1, 1, 1), subcells=200)

    def run(executor):
        return run_partition_estimate(
            profile,
            x,
            VerifyCells(system.verifier, 4),
            system.failure_fn,
            np.asarray(RADIUS),
            part,
            ProfileSettings(),
            0.95,
            40,
            0,
            executor,
        )

    serial = run(SERIAL)
    cached = ExecutorSettings(
        kind="local", workers=2, chunk_size=32, cache_dir=tmp_path, progress=False
    )
    pool, again = run(cached), run(cached)
    for other in (pool, again):
        assert (other.pfd, other.pfd_upper) == (serial.pfd, serial.pfd_upper)
        np.testing.assert_array_equal(other.safe, serial.safe)
    assert any(tmp_path.iterdir())  # the sub-cells went through the cache
