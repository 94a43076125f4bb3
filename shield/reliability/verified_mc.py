"""Verified Monte Carlo: the Monte Carlo draws themselves, each proven safe or counted failing.

The cell-mass estimate (estimate.py) credits only the OP mass of verified boxes. In the
docking state space (8 components) the boxes the verifier can prove over a whole mission are
a few millimetres wide, so their union holds a negligible share of the OP's mass and that
estimate stays at pfd ~ 1 however many cells verify. This estimate keeps the verifier's
guarantee and Monte Carlo's sampling instead:

- take the Monte Carlo draws x_1..x_m from the fitted OP (the same states, in the same
  order, that the simulator flew);
- around each draw put a cell of the assessment's radius and verify it (splitting within the
  budget); V(x_j) = 1 when x_j lies in a box proven safe (the whole cell or one of its
  verified sub-boxes);
- pfd_v = #{j : V(x_j) = 0} / m, one-sided Clopper-Pearson upper bound at `confidence`.

V is a deterministic function of the draw (a cell is verified the same way in any batch), and
V(x) = 1 implies that no trajectory from x fails, so E[1 - V(X)] >= pfd under the OP and the
bound is a valid upper confidence bound on it. On the same draws every simulated failure is
unproven, so pfd_v >= Monte Carlo's pfd and its bound >= Monte Carlo's bound, always; a draw
that both failed in simulation and was verified would contradict the verifier's soundness and
is counted (`contradictions`, reported).

The OP's own uncertainty: for a KDE each draw came from one mission's kernel; a bootstrap over
missions re-weights the draws by how often their mission was resampled (self-normalised
importance weights), and `pfd_upper` is the larger of the binomial bound and the
`confidence` quantile of those replicates (for a GMM only the binomial bound).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shield.reliability.montecarlo import MonteCarloResult, clopper_pearson_upper
from shield.reliability.partitions import clip_to_support, radius_cells
from shield.reliability.profile import OperationalProfile
from shield.reliability.verdicts import CellResult

__all__ = ["VerifiedMonteCarlo", "draw_cells", "proven_safe", "verified_monte_carlo"]


@dataclass(frozen=True)
class VerifiedMonteCarlo:
    """n_samples draws; unproven: how many were not proven safe; pfd = unproven / n;
    pfd_upper: see the module doc; binomial_upper: Clopper-Pearson alone; contradictions:
    draws that failed in simulation although proven safe (0 for a sound verifier);
    statuses: cell statuses of the draws' cells; bootstrap_pfd (B,) replicates."""

    n_samples: int
    unproven: int
    pfd: float
    pfd_upper: float
    binomial_upper: float
    confidence: float
    contradictions: int
    statuses: dict[str, int]
    bootstrap_pfd: np.ndarray
    running_unproven: np.ndarray

    def running(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n (m,), pfd (m,), binomial upper (m,)) after each draw."""
        n = np.arange(1, self.n_samples + 1)
        k = self.running_unproven
        return n, k / n, clopper_pearson_upper(k, n, self.confidence)


def draw_cells(
    draws: np.ndarray, radius: float | np.ndarray, profile: OperationalProfile
) -> tuple[np.ndarray, np.ndarray]:
    """Cells (m, d) of half-width `radius` around the draws, cut to the OP's fixed values."""
    cells = radius_cells(draws, np.asarray(radius, dtype=np.float64))
    lo, hi, _ = clip_to_support(cells.lo, cells.hi, profile)
    return lo, hi


def proven_safe(points: np.ndarray, results: Sequence[CellResult]) -> np.ndarray:
    """(m,) bool: point j lies in one of the verified boxes of its own cell's result j."""
    out = np.zeros(points.shape[0], dtype=bool)
    for j, r in enumerate(results):
        if r.status == "violated" or r.verified_lo.shape[0] == 0:
            continue
        inside = np.all((r.verified_lo <= points[j]) & (points[j] <= r.verified_hi), axis=1)
        out[j] = bool(np.any(inside))
    return out


def verified_monte_carlo(
    mc: MonteCarloResult,
    results: Sequence[CellResult],
    profile: OperationalProfile,
    bootstrap: int = 200,
    seed: int = 0,
) -> VerifiedMonteCarlo:
    """The estimate from Monte Carlo's draws (mc.states) and their cells' results (in order)."""
    if mc.states is None or mc.failed is None:
        raise ValueError("verified_monte_carlo: the Monte Carlo result has no recorded draws")
    if len(results) != mc.n_samples:
        raise ValueError(f"verified_monte_carlo: {len(results)} results for {mc.n_samples} draws")
    safe = proven_safe(mc.states, results)
    unproven = ~safe
    k = int(unproven.sum())
    m = mc.n_samples
    binomial = clopper_pearson_upper(k, m, mc.confidence)
    boot = np.zeros(0)
    if bootstrap > 0 and profile.method == "kde" and mc.components is not None:
        n = profile.n_components
        rng = np.random.default_rng(seed)
        counts = rng.multinomial(n, np.full(n, 1.0 / n), size=bootstrap)  # (B, n missions)
        # draw j came from kernel k_j (weight 1/n): its replicate weight is counts[k_j]
        weights = counts[:, mc.components].astype(np.float64)
        total = weights.sum(axis=1)
        boot = np.where(total > 0, weights @ unproven / np.maximum(total, 1.0), 1.0)
    upper = binomial
    if boot.size:
        upper = max(upper, float(np.quantile(boot, mc.confidence)))
    return VerifiedMonteCarlo(
        n_samples=m,
        unproven=k,
        pfd=k / m,
        pfd_upper=float(upper),
        binomial_upper=float(binomial),
        confidence=mc.confidence,
        contradictions=int(np.sum(safe & mc.failed)),
        statuses=dict(Counter(r.status for r in results)),
        bootstrap_pfd=boot,
        running_unproven=np.cumsum(unproven),
    )
