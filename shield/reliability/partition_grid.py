"""Partitions for the partitions estimate: the grid, its masses, draws inside a partition,
and the OP refitted on resampled missions (see partition_estimate.py for the estimate).

Settings come from the [partitions] table of configs/reliability.toml (validated; errors name
the file, the key and the allowed range).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.special import ndtr, ndtri

from shield.reliability.partitions import clip_to_support, grid_cells
from shield.reliability.profile import OperationalProfile, ProfileSettings, fit_profile

__all__ = [
    "VERDICT_BOOTSTRAPS",
    "PartitionSettings",
    "Partitions",
    "allocate_subcells",
    "bootstrap_masses",
    "build_partitions",
    "draw_subcells",
    "load_partition_settings",
    "sample_in_box",
]

STATE_NAMES = ("x", "y", "z", "psi", "u", "v", "w", "r")
VERDICT_BOOTSTRAPS = ("beta", "binomial")


@dataclass(frozen=True)
class PartitionSettings:
    """bins: grid cells per state component (d,). margin: OP kernel widths (the largest per
    component) the grid extends beyond the missions' range. subcells: sub-cells allocated in
    proportion to the partitions' masses; min_subcells: at least that many in a partition of
    mass >= min_mass. verify_whole: give each whole partition to the verifier first. seed:
    of the conditional draws; the bootstrap uses EstimateSettings' seed. verdict_bootstrap:
    how the bootstrap draws a partition's failure, "beta" or "binomial" (module doc)."""

    bins: tuple[int, ...] = (2, 3, 1, 3, 1, 1, 1, 1)
    margin: float = 4.0
    subcells: int = 1000
    min_subcells: int = 20
    min_mass: float = 1e-3
    verify_whole: bool = True
    seed: int = 2
    verdict_bootstrap: str = "beta"

    def __post_init__(self) -> None:
        if self.verdict_bootstrap not in VERDICT_BOOTSTRAPS:
            raise ValueError(
                f"PartitionSettings.verdict_bootstrap must be one of {VERDICT_BOOTSTRAPS}, "
                f"got {self.verdict_bootstrap!r}"
            )
        if not self.bins or any(int(b) != b or b < 1 for b in self.bins):
            raise ValueError(f"PartitionSettings.bins must be integers >= 1, got {self.bins}")
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"PartitionSettings.margin must be >= 0, got {self.margin}")
        if self.subcells < 0 or self.min_subcells < 0:
            raise ValueError("PartitionSettings.subcells and min_subcells must be >= 0")
        if not 0.0 <= self.min_mass <= 1.0:
            raise ValueError(f"PartitionSettings.min_mass must be in [0, 1], got {self.min_mass}")


def load_partition_settings(
    path: str | Path | None = None, state_names: Sequence[str] = STATE_NAMES
) -> PartitionSettings:
    """The [partitions] table of configs/reliability.toml (or `path`), validated; errors name
    the file, the key and the allowed range."""
    from shield.plant.config_io import ConfigReader
    from shield.reliability.docking import DEFAULT_CONFIG

    cfg = ConfigReader.open(DEFAULT_CONFIG if path is None else path)
    table = cfg.raw("partitions.bins")
    if not isinstance(table, dict) or set(table) != set(state_names):
        raise cfg.error(
            "partitions.bins", f"must be a table with exactly the keys {tuple(state_names)}"
        )
    bins = tuple(cfg.integer(f"partitions.bins.{name}", lo=1, hi=64) for name in state_names)
    total = int(np.prod(bins))
    if total > 4096:
        raise cfg.error("partitions.bins", f"{total} partitions; allowed at most 4096")
    return PartitionSettings(
        bins=bins,
        margin=cfg.number("partitions.margin_kernel_widths", lo=0.0, hi=20.0),
        subcells=cfg.integer("partitions.subcells", lo=0, hi=10_000_000),
        min_subcells=cfg.integer("partitions.min_subcells", lo=0, hi=100_000),
        min_mass=cfg.number("partitions.min_mass", lo=0.0, hi=1.0),
        verify_whole=cfg.flag("partitions.verify_whole"),
        seed=cfg.integer("partitions.seed", lo=0, hi=2**32 - 1),
        verdict_bootstrap=cfg.choice("partitions.verdict_bootstrap", VERDICT_BOOTSTRAPS),
    )


@dataclass(frozen=True)
class Partitions:
    """lo, hi (P, d) the partitions (cut to the OP's fixed values); mass (P,) their exact OP
    masses; uncovered = max(0, 1 - sum(mass)); bins (d,) cells per component."""

    lo: np.ndarray
    hi: np.ndarray
    mass: np.ndarray
    uncovered: float
    bins: tuple[int, ...]

    def __len__(self) -> int:
        return self.lo.shape[0]


def build_partitions(
    profile: OperationalProfile,
    samples: np.ndarray,
    bins: Sequence[int],
    margin: float,
) -> Partitions:
    """A grid over the missions' range widened by `margin` kernel widths, with its masses."""
    x = np.asarray(samples, dtype=np.float64)
    if len(bins) != profile.n_dims:
        raise ValueError(f"partition bins: need {profile.n_dims} values, got {len(bins)}")
    pad = margin * profile.scales.max(axis=0)
    grid = grid_cells(x.min(axis=0) - pad, x.max(axis=0) + pad, np.asarray(bins, dtype=int))
    lo, hi, keep = clip_to_support(grid.lo, grid.hi, profile)
    lo, hi = lo[keep], hi[keep]
    mass = profile.box_mass(lo, hi)
    return Partitions(lo, hi, mass, max(0.0, 1.0 - float(mass.sum())), tuple(int(b) for b in bins))


def sample_in_box(
    profile: OperationalProfile, lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator
) -> np.ndarray:
    """(n, d) exact draws from the OP conditioned on the box [lo, hi] (d,) of positive mass.

    The conditioned mixture is the mixture of the terms truncated to the box, with weights
    w_k P_k(box) / G(box); each active component of a term is an independent truncated normal,
    drawn by inverting its CDF (in the upper tail through the mirrored CDF, so that a box far
    out keeps its precision).
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    term_mass = profile.component_box_masses(lo[None], hi[None])[0] * profile.weights
    total = term_mass.sum()
    if not total > 0:
        raise ValueError("sample_in_box: the box has no OP mass")
    k = rng.choice(profile.n_components, size=n, p=term_mass / total)
    a = profile.active_dims
    mu, s = profile.means[k][:, a], profile.scales[k][:, a]
    za, zb = (lo[a] - mu) / s, (hi[a] - mu) / s
    u = rng.uniform(size=za.shape)
    upper = za > 0
    # upper tail: z = -Phi^-1(U(Phi(-zb), Phi(-za))); elsewhere z = Phi^-1(U(Phi(za), Phi(zb)))
    p_lo = np.where(upper, ndtr(-zb), ndtr(za))
    p_hi = np.where(upper, ndtr(-za), ndtr(zb))
    z = ndtri(p_lo + (p_hi - p_lo) * u)
    z = np.clip(np.where(upper, -z, z), za, zb)
    out = np.empty((n, profile.n_dims))
    out[:, a] = mu + s * z
    out[:, profile.fixed_dims] = profile.fixed_values
    return np.clip(out, lo, hi)


def allocate_subcells(mass: np.ndarray, settings: PartitionSettings) -> np.ndarray:
    """(P,) sub-cells per partition: round(subcells * G_i), at least min_subcells where
    G_i >= min_mass (and never any in a partition without mass)."""
    m = np.asarray(mass, dtype=np.float64)
    counts = np.rint(settings.subcells * m).astype(int)
    floor = np.where((m >= settings.min_mass) & (m > 0), settings.min_subcells, 0)
    return np.where(m > 0, np.maximum(counts, floor), 0)


def draw_subcells(
    profile: OperationalProfile, parts: Partitions, counts: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Draws (N, d) from the OP conditioned on each partition (counts[i] in partition i) and
    their owner partitions (N,), in a random global order (the running curve's order)."""
    d = profile.n_dims
    draws = [
        sample_in_box(profile, parts.lo[i], parts.hi[i], int(c), rng)
        for i, c in enumerate(counts)
        if c > 0
    ]
    owner = np.repeat(np.arange(len(parts)), counts)
    x = np.concatenate(draws) if draws else np.zeros((0, d))
    order = rng.permutation(x.shape[0])
    return x[order], owner[order]


def _refit_settings(
    profile: OperationalProfile, samples: np.ndarray, settings: ProfileSettings
) -> ProfileSettings:
    if profile.method == "gmm":
        return replace(settings, method="gmm", gmm_components=profile.n_components)
    if settings.bandwidth == "cv":
        # Keep the full-data factor: a leave-one-out search per replicate costs O(n^2) each.
        a = profile.active_dims
        sigma = np.std(samples[:, a], axis=0, ddof=1)
        ratio = profile.scales[0, a] / np.where(sigma > 0, sigma, 1.0)
        return replace(settings, method="kde", bandwidth=float(np.median(ratio)))
    return replace(settings, method="kde")


def bootstrap_masses(
    profile: OperationalProfile,
    samples: np.ndarray,
    profile_settings: ProfileSettings,
    lo: np.ndarray,
    hi: np.ndarray,
    replicates: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(B, P) masses of the boxes lo, hi (P, d) under OPs refitted on resampled missions."""
    x = np.asarray(samples, dtype=np.float64)
    n = x.shape[0]
    refit = _refit_settings(profile, x, profile_settings)
    fixed = profile.scales[0] == 0
    out = np.empty((replicates, lo.shape[0]))
    for b in range(replicates):
        replicate = fit_profile(x[rng.integers(0, n, n)], refit, fixed_dims=fixed)
        out[b] = replicate.box_mass(lo, hi)
    return out
