"""The partitions estimate: the paper's reliability sum over coarse partitions whose failure
is a probability (the partitions themselves, their masses and draws: partition_grid.py).

The paper's reliability sum (eq. pdfeq) is

    pfd = sum_i G(C_i) * (1 - g(C_i)),

with g(C_i) "a probability value" (Pr(safe | C_i)). With cells small enough to verify, every
cell holds ~1e-12 of the 8-dimensional OP and that sum is 1 by construction (estimate.py).
Here the C_i are instead a coarse grid over the OP's region, so each holds real mass, and the
failure of a partition is estimated from verified sub-cells inside it:

- partitions C_i: `grid_cells` over the missions' range widened by `margin` of the OP's
  largest kernel widths (bins per component from configs/reliability.toml [partitions]);
  G(C_i) = the OP's exact box mass. The mass outside every partition, 1 - sum_i G(C_i),
  counts as failure;
- optionally the whole partition is given to the verifier first; proven whole: f_i = 0;
- otherwise n_i draws x_ij from the OP conditioned on C_i (allocation proportional to G(C_i),
  at least `min_subcells` in a partition of mass >= `min_mass`); around each a cell of the
  assessment's radius is verified (splitting within the budget), V(x_ij) = 1 when x_ij lies in
  a box proven safe. The failure of the partition is

      f_i = #{j : V(x_ij) = 0} / n_i        (f_i = 1 when n_i = 0),

  an unbiased estimate of E[1 - V(X) | C_i] >= Pr(fail | C_i) under the fitted OP, because
  V(x) = 1 implies that no trajectory from x fails (a sub-cell that is not verified counts
  as failing, as in the paper);
- pfd = sum_i G(C_i) f_i + (1 - sum_i G(C_i)).

The same draws are simulated (the system's vectorised simulator): mc_i = failures / n_i. A
simulated failure is never proven safe by a sound verifier, so mc_i <= f_i in every partition
(a failed draw that was proven safe is counted in `contradictions`), and the stratified Monte
Carlo estimate sum_i G(C_i) mc_i + uncovered (unsampled partitions as failing) is <= pfd.

pfd_upper: a percentile bootstrap. Each replicate resamples the missions with replacement,
refits the OP on them (same method and fixed components; a KDE's bandwidth rule re-applied,
except "cv", whose full-data factor is kept; a GMM with the full-data number of components)
and takes the replicate masses G*(C_i), jointly with a replicate failure f*_i of each
partition from its k_i unproven of n_i sub-cell verdicts (independent across partitions):

- "beta" (default): f*_i ~ Beta(k_i + 1, n_i - k_i) (f*_i = 1 when k_i = n_i), the
  distribution whose `confidence` quantile is the one-sided Clopper-Pearson bound on f_i; it
  keeps a spread when no sub-cell of a partition failed (0 of n_i), where resampling would not;
- "binomial": resampling the n_i verdicts with replacement, f*_i = Binomial(n_i, f_i) / n_i
  (zero spread in a partition with k_i = 0).

pfd* = sum G*_i f*_i + 1 - sum G*_i, and pfd_upper = max(pfd, the `confidence` quantile of
pfd*). What it is: the sampling uncertainty of the OP fit and of the sub-cell verdicts,
together, as a percentile bootstrap (approximate coverage, not an exact one). What it is not:
a bound that covers a wrong OP model (kernel shape, bandwidth rule), nor the conditional
distribution inside a partition changing with the refit (the draws stay those of the
full-data fit). It is a statistical statement; the only non-statistical one is the certified
mass (OP mass of the union of proven boxes, assess.certified_safe_mass).

Rounding: each G(C_i) is a sum of products of normal CDF differences (profile.py), wrong by
at most (5d + K + 2) u (u = 2^-53; see estimate.py); pfd is raised by that per partition.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shield.reliability.executor import ExecutorSettings, run_cells
from shield.reliability.partition_grid import (
    VERDICT_BOOTSTRAPS,
    Partitions,
    PartitionSettings,
    allocate_subcells,
    bootstrap_masses,
    build_partitions,
    draw_subcells,
    load_partition_settings,
    sample_in_box,
)
from shield.reliability.profile import OperationalProfile, ProfileSettings
from shield.reliability.verdicts import VerifyCells
from shield.reliability.verified_mc import draw_cells, proven_safe

__all__ = [
    "PartitionEstimate",
    "PartitionSettings",
    "Partitions",
    "allocate_subcells",
    "bootstrap_masses",
    "build_partitions",
    "estimate_from_verdicts",
    "load_partition_settings",
    "run_partition_estimate",
    "sample_in_box",
]

_UNIT = 2.0**-53
# Points of the running (pfd vs sub-cells) curve, log-spaced.
_RUNNING_POINTS = 40


@dataclass(frozen=True)
class PartitionEstimate:
    """The partitions estimate and its evidence.

    Per partition (P,): mass G_i, n_sub, unproven, mc_failures, proven_whole, failure f_i,
    mc_rate; whole_status: the whole-partition verdict ("not tried" when skipped).
    Per sub-cell (N,): draws (N, d), owner, safe (proven), failed (simulated).
    running_*: the estimate after the first n sub-cells (global random order).
    """

    pfd: float
    pfd_upper: float
    confidence: float
    uncovered: float
    stratified_mc: float
    contradictions: int
    parts: Partitions
    n_sub: np.ndarray
    unproven: np.ndarray
    mc_failures: np.ndarray
    proven_whole: np.ndarray
    whole_status: tuple[str, ...]
    subcell_status: dict[str, int]
    bootstrap_pfd: np.ndarray
    running_n: np.ndarray
    running_pfd: np.ndarray
    running_upper: np.ndarray
    running_mc: np.ndarray
    draws: np.ndarray = field(repr=False)
    owner: np.ndarray = field(repr=False)
    safe: np.ndarray = field(repr=False)
    failed: np.ndarray = field(repr=False)
    proven_lo: np.ndarray = field(repr=False)  # (k, d) the sub-cells' verified boxes
    proven_hi: np.ndarray = field(repr=False)
    verdict_bootstrap: str = "beta"

    @property
    def failure(self) -> np.ndarray:
        """f_i: 0 when proven whole, unproven / n_i, 1 when nothing was sampled."""
        return _failure(self.n_sub, self.unproven, self.proven_whole)

    @property
    def mc_rate(self) -> np.ndarray:
        """mc_i = simulated failures / n_i (without draws: 1, or 0 when proven whole)."""
        return _mc_rate(self.n_sub, self.mc_failures, self.proven_whole)

    @property
    def n_subcells(self) -> int:
        return int(self.n_sub.sum())


def _failure(n: np.ndarray, k: np.ndarray, proven: np.ndarray) -> np.ndarray:
    rate = np.where(n > 0, k / np.maximum(n, 1), 1.0)
    return np.where(proven, 0.0, rate)


def _mc_rate(n: np.ndarray, k: np.ndarray, proven: np.ndarray) -> np.ndarray:
    """Simulated failures / n_i; without draws 1 (counted as failing), 0 if proven whole."""
    return np.where(n > 0, k / np.maximum(n, 1), np.where(proven, 0.0, 1.0))


def _pfd(mass: np.ndarray, failure: np.ndarray, slack: float) -> np.ndarray:
    """sum_i G_i f_i + (1 - sum_i G_i) + slack, over the last axis; <= 1."""
    # pfd = 1 - sum_i G_i (1 - f_i): the uncovered mass and the failures in one sum
    return np.minimum(1.0, 1.0 - np.sum(mass * (1.0 - failure), axis=-1) + slack)


def estimate_from_verdicts(
    parts: Partitions,
    proven_whole: np.ndarray,
    owner: np.ndarray,
    safe: np.ndarray,
    failed: np.ndarray,
    replicate_masses: np.ndarray,
    confidence: float,
    seed: int = 0,
    n_components: int = 1,
    draws: np.ndarray | None = None,
    whole_status: Sequence[str] | None = None,
    subcell_status: dict[str, int] | None = None,
    proven_boxes: tuple[np.ndarray, np.ndarray] | None = None,
    verdict_bootstrap: str = "beta",
) -> PartitionEstimate:
    """The estimate from the sub-cells' verdicts (safe: proven) and simulated outcomes (failed),
    all (N,) in the global order, owner (N,) their partitions; replicate_masses (B, P)."""
    n_parts = len(parts)
    owner = np.asarray(owner, dtype=int)
    safe = np.asarray(safe, dtype=bool)
    failed = np.asarray(failed, dtype=bool)
    proven = np.asarray(proven_whole, dtype=bool)
    if not (owner.shape == safe.shape == failed.shape) or proven.shape != (n_parts,):
        raise ValueError("estimate_from_verdicts: owner, safe, failed (N,), proven_whole (P,)")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    d = parts.lo.shape[1]
    slack = n_parts * (5 * d + n_components + 2) * _UNIT

    def counts(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per partition, among the first m sub-cells: drawn, not proven, failed in simulation."""
        o = owner[:m]
        return (
            np.bincount(o, minlength=n_parts),
            np.bincount(o, weights=~safe[:m], minlength=n_parts).astype(int),
            np.bincount(o, weights=failed[:m], minlength=n_parts).astype(int),
        )

    n_sub, unproven, mc_failures = counts(owner.size)
    mass = parts.mass
    pfd = float(_pfd(mass, _failure(n_sub, unproven, proven), slack))
    stratified = float(_pfd(mass, _mc_rate(n_sub, mc_failures, proven), 0.0))

    rng = np.random.default_rng(seed)
    g_star = np.asarray(replicate_masses, dtype=np.float64).reshape(-1, n_parts)

    if verdict_bootstrap not in VERDICT_BOOTSTRAPS:
        raise ValueError(f"verdict_bootstrap must be one of {VERDICT_BOOTSTRAPS}")

    def replicates(n: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(B,) pfd* from the replicate masses and replicate failures f*_i."""
        if verdict_bootstrap == "beta":
            # f*_i ~ Beta(k_i + 1, n_i - k_i); all failing (or nothing drawn): 1
            some_safe = k < n
            b = np.where(some_safe, n - k, 1).astype(np.float64)
            f_star = np.where(some_safe, rng.beta(k + 1.0, b, size=g_star.shape), 1.0)
            f_star = np.where(proven, 0.0, f_star)
        else:
            f = _failure(n, k, proven)
            k_star = rng.binomial(n.astype(int), np.where(n > 0, f, 0.0), size=g_star.shape)
            f_star = _failure(n, k_star, proven)
        return _pfd(g_star, f_star, slack)

    boot = replicates(n_sub, unproven) if g_star.shape[0] else np.zeros(0)
    upper = max(pfd, float(np.quantile(boot, confidence))) if boot.size else pfd

    if owner.size:
        points = np.unique(np.geomspace(1, owner.size, _RUNNING_POINTS).astype(int))
    else:
        points = np.zeros(0, dtype=int)
    run_pfd, run_upper, run_mc = [], [], []
    for m in points:
        n_m, k_m, mc_m = counts(int(m))
        p_m = float(_pfd(mass, _failure(n_m, k_m, proven), slack))
        run_pfd.append(p_m)
        b_m = replicates(n_m, k_m) if g_star.shape[0] else np.zeros(0)
        run_upper.append(max(p_m, float(np.quantile(b_m, confidence))) if b_m.size else p_m)
        run_mc.append(float(_pfd(mass, _mc_rate(n_m, mc_m, proven), 0.0)))
    return PartitionEstimate(
        pfd=pfd,
        pfd_upper=upper,
        confidence=confidence,
        uncovered=parts.uncovered,
        stratified_mc=stratified,
        contradictions=int(np.sum(safe & failed)),
        parts=parts,
        n_sub=n_sub,
        unproven=unproven,
        mc_failures=mc_failures,
        proven_whole=proven,
        whole_status=tuple(whole_status or ("not tried",) * n_parts),
        subcell_status=dict(subcell_status or {}),
        bootstrap_pfd=boot,
        running_n=points,
        running_pfd=np.asarray(run_pfd),
        running_upper=np.asarray(run_upper),
        running_mc=np.asarray(run_mc),
        draws=np.zeros((owner.size, d)) if draws is None else np.asarray(draws),
        owner=owner,
        safe=safe,
        failed=failed,
        proven_lo=np.zeros((0, d)) if proven_boxes is None else proven_boxes[0],
        proven_hi=np.zeros((0, d)) if proven_boxes is None else proven_boxes[1],
        verdict_bootstrap=verdict_bootstrap,
    )


def run_partition_estimate(
    profile: OperationalProfile,
    samples: np.ndarray,
    cell_fn: VerifyCells,
    failure_fn: Any,
    radius: float | np.ndarray,
    settings: PartitionSettings,
    profile_settings: ProfileSettings,
    confidence: float,
    bootstrap: int,
    bootstrap_seed: int,
    executor: ExecutorSettings,
) -> PartitionEstimate:
    """Partitions, whole-partition verdicts, sub-cells through the executor (and its cache),
    their simulation, and the estimate with its bootstrap bound."""
    parts = build_partitions(profile, samples, settings.bins, settings.margin)
    proven = np.zeros(len(parts), bool)
    whole_status: list[str] = ["not tried"] * len(parts)
    if settings.verify_whole and len(parts):
        # one verifier box per partition: proven whole, f_i = 0 exactly
        whole = run_cells(VerifyCells(cell_fn.verifier, 1), parts.lo, parts.hi, executor)
        whole_status = [r.status for r in whole.results]
        proven = np.array([s == "verified" for s in whole_status])
    counts = allocate_subcells(parts.mass, settings)
    draws, owner = draw_subcells(profile, parts, counts, np.random.default_rng(settings.seed))
    safe = np.ones(draws.shape[0], bool)  # a draw in a proven partition is proven
    todo = ~proven[owner]
    statuses: Counter[str] = Counter()
    d = profile.n_dims
    boxes = (np.zeros((0, d)), np.zeros((0, d)))
    if todo.any():
        lo, hi = draw_cells(draws[todo], radius, profile)
        run = run_cells(cell_fn, lo, hi, executor)
        safe[todo] = proven_safe(draws[todo], run.results)
        statuses.update(r.status for r in run.results)
        boxes = (
            np.concatenate([boxes[0], *(r.verified_lo for r in run.results)]),
            np.concatenate([boxes[1], *(r.verified_hi for r in run.results)]),
        )
    failed = np.zeros(draws.shape[0], bool)
    if draws.shape[0]:
        failed = np.asarray(failure_fn(draws), dtype=bool).reshape(-1)
        if failed.shape[0] != draws.shape[0]:
            raise RuntimeError(f"failure_fn returned {failed.shape[0]} values for {len(draws)}")
    rng = np.random.default_rng(bootstrap_seed)
    g_star = bootstrap_masses(
        profile, samples, profile_settings, parts.lo, parts.hi, bootstrap, rng
    )
    return estimate_from_verdicts(
        parts,
        proven,
        owner,
        safe,
        failed,
        g_star,
        confidence,
        seed=bootstrap_seed + 1,
        n_components=profile.n_components,
        draws=draws,
        whole_status=whole_status,
        subcell_status=dict(statuses),
        proven_boxes=boxes,
        verdict_bootstrap=settings.verdict_bootstrap,
    )
