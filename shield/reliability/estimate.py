"""The reliability estimate: probability of failure per demand from OP masses and verdicts.

The paper's reliability sum (eq. pdfeq) weighs each partition's failure by its OP mass,

    pfd = sum_i G(C_i) * (1 - Pr(safe | C_i)),

with a Dirac verdict per cell (verified: 0 failure; otherwise 1). Here the cells overlap
(boxes around samples), and a point is safe as soon as any verified box contains it, so
the sum is taken over the disjoint pieces of the union V of verified boxes:

    pfd = 1 - G(V) = G(covered but not verified) + G(not covered),

i.e. a cell that is not verified counts as failing and the OP mass no cell covers counts as
failing too. Every G(.) is an exact box mass (profile.py), so pfd is an upper bound of the
OP's true failure probability whenever the verdicts are sound.

Confidence: the OP is itself estimated from n missions. A bootstrap over missions resamples
them with replacement and recomputes pfd on the same cells and verdicts; the one-sided
upper bound is the `confidence` quantile of the replicates (and never below pfd). For a KDE
the resampled fit is the same kernels re-weighted by how often each mission was drawn (the
bandwidth is kept at its full-data value), so B replicates cost one matrix product; a GMM is
refitted on each resample with the full-data number of components.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from shield.reliability.partitions import Cells, DisjointPieces, clip_to_support, disjoint_union
from shield.reliability.profile import OperationalProfile, ProfileSettings, fit_profile
from shield.reliability.verdicts import CellResult

__all__ = ["EstimateSettings", "ReliabilityEstimate", "estimate_pfd"]

_PIECE_CHUNK = 2048


@dataclass(frozen=True)
class EstimateSettings:
    """confidence: one-sided level of pfd_upper. bootstrap: number of replicates (0 = none).
    max_pieces_per_box: budget of the disjoint-union split (see partitions.py)."""

    confidence: float = 0.95
    bootstrap: int = 200
    seed: int = 0
    max_pieces_per_box: int = 2048

    def __post_init__(self) -> None:
        if not 0.5 <= self.confidence < 1.0:
            raise ValueError(f"confidence must be in [0.5, 1), got {self.confidence}")
        if self.bootstrap < 0:
            raise ValueError("bootstrap must be >= 0")


@dataclass(frozen=True)
class ReliabilityEstimate:
    """pfd and its bounds. Masses: verified + failing + uncovered = 1 (up to rounding).

    cell_mass (N,): OP mass of each whole cell; cell_credit (N,): the verified mass first
    contributed by each cell (cells in order). prefix_* (N,): the same estimate using only
    the first i+1 cells (for radius cells: the first i+1 missions), for the convergence plot.
    """

    pfd: float
    pfd_upper: float
    pfd_lower: float
    confidence: float
    verified_mass: float
    failing_mass: float
    uncovered_mass: float
    union_complete: bool
    cell_mass: np.ndarray
    cell_credit: np.ndarray
    bootstrap_pfd: np.ndarray
    prefix_pfd: np.ndarray
    prefix_upper: np.ndarray
    prefix_lower: np.ndarray

    @property
    def reliability(self) -> float:
        """1 - pfd: the probability of a safe docking under the OP (lower bound)."""
        return 1.0 - self.pfd


def _component_credit(
    profile: OperationalProfile, pieces: DisjointPieces, n_cells: int, owner_cell: np.ndarray
) -> np.ndarray:
    """(n_cells, K) mass of each cell's pieces under each mixture term."""
    credit = np.zeros((n_cells, profile.n_components))
    for s in range(0, pieces.lo.shape[0], _PIECE_CHUNK):
        c = profile.component_box_masses(
            pieces.lo[s : s + _PIECE_CHUNK], pieces.hi[s : s + _PIECE_CHUNK]
        )
        np.add.at(credit, owner_cell[pieces.owner[s : s + _PIECE_CHUNK]], c)
    return credit


def _union(lo: np.ndarray, hi: np.ndarray, disjoint: bool, budget: int) -> DisjointPieces:
    if disjoint:
        return DisjointPieces(lo, hi, np.arange(lo.shape[0]), True)
    return disjoint_union(lo, hi, max_pieces_per_box=budget)


def estimate_pfd(
    profile: OperationalProfile,
    cells: Cells,
    results: Sequence[CellResult],
    samples: np.ndarray | None = None,
    profile_settings: ProfileSettings | None = None,
    settings: EstimateSettings | None = None,
) -> ReliabilityEstimate:
    """pfd = 1 - G(union of verified boxes), with a bootstrap bound over the missions.

    samples (n, d): the missions the profile was fitted on (needed for the bootstrap).
    """
    profile_settings = profile_settings or ProfileSettings()
    settings = settings or EstimateSettings()
    n_cells = len(cells)
    if len(results) != n_cells:
        raise ValueError(f"estimate_pfd: {len(results)} results for {n_cells} cells")
    d = cells.lo.shape[1]
    box_lo = [r.verified_lo for r in results]
    box_hi = [r.verified_hi for r in results]
    box_cell = np.concatenate([np.full(b.shape[0], i) for i, b in enumerate(box_lo)] or [[]])
    box_cell = box_cell.astype(int)
    v_lo = np.concatenate(box_lo) if box_lo else np.zeros((0, d))
    v_hi = np.concatenate(box_hi) if box_hi else np.zeros((0, d))
    # On fixed components every box is cut to the point mass (see partitions.py).
    v_lo, v_hi, v_keep = clip_to_support(v_lo, v_hi, profile)
    v_lo, v_hi, box_cell = v_lo[v_keep], v_hi[v_keep], box_cell[v_keep]
    c_lo, c_hi, c_keep = clip_to_support(cells.lo, cells.hi, profile)
    c_owner = np.flatnonzero(c_keep)
    # Sub-boxes of a bisected cell are disjoint, so grid cells' verified boxes are disjoint.
    verified_pieces = _union(v_lo, v_hi, cells.disjoint, settings.max_pieces_per_box)
    covered_pieces = _union(c_lo[c_keep], c_hi[c_keep], cells.disjoint, settings.max_pieces_per_box)

    credit_k = _component_credit(profile, verified_pieces, n_cells, box_cell)
    cover_k = _component_credit(profile, covered_pieces, n_cells, c_owner)
    w = profile.weights
    # Rounding: each piece's mass is sum_k w_k prod_j (Phi(b) - Phi(a)); with ndtr good to
    # 2 ulp of 1, a difference errs by <= 4u, a product of d of them by <= d(4u + u) and the
    # weighted sum over K terms adds <= K u (u = 2^-53). Each piece's credit is lowered by
    # that, so the credited mass stays a lower bound and pfd an upper bound.
    unit = 2.0**-53
    per_piece = (5 * d + profile.n_components + 2) * unit
    pieces_per_cell = np.bincount(box_cell[verified_pieces.owner], minlength=n_cells)
    cell_credit = np.maximum(0.0, credit_k @ w - per_piece * pieces_per_cell)
    verified_mass = float(min(1.0, cell_credit.sum() * (1 - n_cells * unit)))
    covered_mass = float(min(1.0, max(verified_mass, (cover_k @ w).sum())))
    pfd = 1.0 - verified_mass
    prefix_pfd = 1.0 - np.minimum(1.0, np.cumsum(cell_credit))

    rng = np.random.default_rng(settings.seed)
    replicates = _bootstrap_credit(
        profile,
        samples,
        profile_settings,
        settings,
        credit_k,
        verified_pieces,
        box_cell,
        n_cells,
        rng,
    )
    if replicates.shape[0]:
        prefix_b = 1.0 - np.minimum(1.0, np.cumsum(replicates, axis=1))
        boot = prefix_b[:, -1] if n_cells else np.ones(replicates.shape[0])
        prefix_upper = np.maximum(prefix_pfd, np.quantile(prefix_b, settings.confidence, axis=0))
        prefix_lower = np.minimum(
            prefix_pfd, np.quantile(prefix_b, 1.0 - settings.confidence, axis=0)
        )
    else:
        boot = np.zeros(0)
        prefix_upper, prefix_lower = prefix_pfd.copy(), prefix_pfd.copy()
    upper = float(prefix_upper[-1]) if n_cells else 1.0
    lower = float(prefix_lower[-1]) if n_cells else 1.0
    return ReliabilityEstimate(
        pfd=pfd,
        pfd_upper=max(pfd, upper),
        pfd_lower=min(pfd, lower),
        confidence=settings.confidence,
        verified_mass=verified_mass,
        failing_mass=covered_mass - verified_mass,
        uncovered_mass=1.0 - covered_mass,
        union_complete=verified_pieces.complete and covered_pieces.complete,
        cell_mass=profile.box_mass(cells.lo, cells.hi) if n_cells else np.zeros(0),
        cell_credit=cell_credit,
        bootstrap_pfd=boot,
        prefix_pfd=prefix_pfd,
        prefix_upper=prefix_upper,
        prefix_lower=prefix_lower,
    )


def _bootstrap_credit(
    profile: OperationalProfile,
    samples: np.ndarray | None,
    profile_settings: ProfileSettings,
    settings: EstimateSettings,
    credit_k: np.ndarray,
    verified_pieces: DisjointPieces,
    box_cell: np.ndarray,
    n_cells: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(B, n_cells) verified credit of each cell under each bootstrap replicate of the OP."""
    if settings.bootstrap == 0 or samples is None:
        return np.zeros((0, n_cells))
    x = np.asarray(samples, dtype=np.float64)
    n = x.shape[0]
    if profile.method == "kde":
        if profile.n_components != n:
            raise ValueError("estimate_pfd: the KDE must be fitted on the given samples")
        # Resampling missions with replacement = multinomial counts on the kernels.
        counts = rng.multinomial(n, np.full(n, 1.0 / n), size=settings.bootstrap)
        return (counts / n) @ credit_k.T
    fixed = profile.scales[0] == 0
    # Same number of components as the full-data fit (no BIC search per replicate).
    refit = replace(profile_settings, method="gmm", gmm_components=profile.n_components)
    out = np.zeros((settings.bootstrap, n_cells))
    for b in range(settings.bootstrap):
        resample = x[rng.integers(0, n, n)]
        replicate = fit_profile(resample, refit, fixed_dims=fixed)
        out[b] = (
            _component_credit(replicate, verified_pieces, n_cells, box_cell) @ replicate.weights
        )
    return out
