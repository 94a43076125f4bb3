"""The whole offline assessment: logs -> OP -> cells -> verdicts -> estimate, + Monte Carlo.

The system under assessment is a `ReliabilitySystem`: a cell verifier (the closed-loop
reachability verifier over the docking horizon) and a failure function for Monte Carlo (the
vectorised simulator), both over the same state vector. `shield.reliability.docking` builds
the BlueROV2 one; tests use small systems whose answers are known.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from shield.reliability.estimate import EstimateSettings, ReliabilityEstimate, estimate_pfd
from shield.reliability.executor import ExecutorSettings, RunReport, run_cells
from shield.reliability.kl import KLPoint, kl_convergence
from shield.reliability.logs import LogReadResult, read_flight_logs
from shield.reliability.montecarlo import MonteCarloResult, monte_carlo
from shield.reliability.partition_estimate import (
    PartitionEstimate,
    PartitionSettings,
    run_partition_estimate,
)
from shield.reliability.partitions import (
    Cells,
    clip_to_support,
    disjoint_union,
    grid_cells,
    radius_cells,
)
from shield.reliability.profile import OperationalProfile, ProfileSettings, fit_profile
from shield.reliability.verdicts import CellResult, CellVerifier, VerifyCells
from shield.reliability.verified_mc import VerifiedMonteCarlo, draw_cells, verified_monte_carlo

__all__ = [
    "REPORTED_ESTIMATES",
    "Assessment",
    "AssessmentSettings",
    "ReliabilitySystem",
    "assess",
    "assess_samples",
    "certified_safe_mass",
]

# What the summary's pfd / pfd_upper can be (the first is the default).
REPORTED_ESTIMATES = ("partitions", "cells", "verified-mc")


class ReliabilitySystem(Protocol):
    """state_names: the d components; verifier: a picklable CellVerifier; failure_fn(x0 (B, d))
    -> (B,) bool from simulation; description: one line for the report."""

    state_names: tuple[str, ...]
    description: str

    @property
    def verifier(self) -> CellVerifier: ...

    def failure_fn(self, states: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class AssessmentSettings:
    """radius: half-width of the cells around samples (scalar or per component). grid: cells
    per active component instead (None = radius cells); grid_margin: how many of the OP's
    largest kernel widths the grid extends beyond the samples. split_budget: verifier boxes
    per cell (1 = no splitting). mc_samples: Monte Carlo runs (0 = none). verified_mc: also
    verify a cell around every Monte Carlo draw (verified_mc.py). partitions: settings of the
    partitions estimate (partition_estimate.py; None = skip it). reported: which estimate the
    summary's pfd / pfd_upper are: "partitions" (OP mass x failure of coarse partitions),
    "cells" (OP mass of verified cells) or "verified-mc"."""

    radius: float | tuple[float, ...] = 0.005
    grid: int | None = None
    grid_margin: float = 3.0
    split_budget: int = 1
    kl_step: int = 50
    mc_samples: int = 1000
    mc_seed: int = 1
    verified_mc: bool = True
    reported: str = "partitions"
    partitions: PartitionSettings | None = field(default_factory=PartitionSettings)
    profile: ProfileSettings = field(default_factory=ProfileSettings)
    estimate: EstimateSettings = field(default_factory=EstimateSettings)
    executor: ExecutorSettings = field(default_factory=ExecutorSettings)

    def __post_init__(self) -> None:
        if self.reported not in REPORTED_ESTIMATES:
            raise ValueError(
                f"AssessmentSettings.reported must be one of {REPORTED_ESTIMATES}, "
                f"got {self.reported!r}"
            )
        if self.reported == "partitions" and self.partitions is None:
            raise ValueError("AssessmentSettings.reported 'partitions' needs partitions settings")


@dataclass(frozen=True)
class Assessment:
    logs: LogReadResult | None
    samples: np.ndarray
    profile: OperationalProfile
    kl: list[KLPoint]
    cells: Cells
    run: RunReport
    estimate: ReliabilityEstimate
    monte_carlo: MonteCarloResult | None
    settings: AssessmentSettings
    system_description: str
    state_names: tuple[str, ...]
    seconds: dict[str, float]
    verified_mc: VerifiedMonteCarlo | None = None
    partitions: PartitionEstimate | None = None
    certified_mass: float | None = None

    @property
    def conservative(self) -> bool:
        """Every verified estimate is at least as pessimistic as Monte Carlo's point estimate,
        and no simulated failure met a proven-safe draw (verified Monte Carlo, sub-cells)."""
        part = self.partitions
        if part is not None and part.contradictions:
            return False
        if self.monte_carlo is None:
            return True
        mc_pfd = self.monte_carlo.pfd
        vmc = self.verified_mc
        return (
            self.estimate.pfd_upper >= mc_pfd
            and (vmc is None or (vmc.pfd_upper >= mc_pfd and vmc.contradictions == 0))
            and (part is None or part.pfd_upper >= mc_pfd)
        )

    @property
    def reported_pfd(self) -> tuple[float, float]:
        """(pfd, pfd_upper) of the estimate chosen by settings.reported."""
        if self.settings.reported == "verified-mc" and self.verified_mc is not None:
            return self.verified_mc.pfd, self.verified_mc.pfd_upper
        if self.settings.reported == "partitions" and self.partitions is not None:
            return self.partitions.pfd, self.partitions.pfd_upper
        return self.estimate.pfd, self.estimate.pfd_upper


def build_cells(
    samples: np.ndarray, profile: OperationalProfile, settings: AssessmentSettings
) -> Cells:
    """Radius cells around the samples, or a grid; cut to the OP's fixed values."""
    if settings.grid is None:
        cells = radius_cells(samples, np.asarray(settings.radius, dtype=np.float64))
    else:
        pad = settings.grid_margin * profile.scales.max(axis=0)
        cells = grid_cells(samples.min(axis=0) - pad, samples.max(axis=0) + pad, settings.grid)
    lo, hi, keep = clip_to_support(cells.lo, cells.hi, profile)
    return Cells(lo[keep], hi[keep], cells.centres[keep], cells.kind, cells.sample_index[keep])


def assess_samples(
    samples: np.ndarray,
    system: ReliabilitySystem,
    settings: AssessmentSettings = AssessmentSettings(),
    logs: LogReadResult | None = None,
) -> Assessment:
    """Assess from initial states (n, d) in mission order."""
    x = np.asarray(samples, dtype=np.float64)
    d = len(system.state_names)
    if x.ndim != 2 or x.shape[1] != d:
        raise ValueError(f"samples must be (n, {d}) for {system.state_names}, got {x.shape}")
    if x.shape[0] < 2:
        raise ValueError(f"need at least 2 missions to fit an operational profile, got {len(x)}")
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    profile = fit_profile(x, settings.profile)
    kl = kl_convergence(x, settings.profile, step=settings.kl_step)
    seconds["profile"] = time.perf_counter() - t

    t = time.perf_counter()
    cells = build_cells(x, profile, settings)
    fn = VerifyCells(system.verifier, settings.split_budget)
    run = run_cells(fn, cells.lo, cells.hi, settings.executor)
    seconds["verify"] = time.perf_counter() - t

    t = time.perf_counter()
    estimate = estimate_pfd(profile, cells, run.results, x, settings.profile, settings.estimate)
    seconds["estimate"] = time.perf_counter() - t

    mc = None
    if settings.mc_samples > 0:
        t = time.perf_counter()
        mc = monte_carlo(
            profile,
            system.failure_fn,
            settings.mc_samples,
            settings.mc_seed,
            settings.estimate.confidence,
        )
        seconds["monte_carlo"] = time.perf_counter() - t
    vmc = None
    if mc is not None and settings.verified_mc:
        t = time.perf_counter()
        d_lo, d_hi = draw_cells(mc.states, np.asarray(settings.radius), profile)
        draw_run = run_cells(fn, d_lo, d_hi, settings.executor)
        vmc = verified_monte_carlo(
            mc, draw_run.results, profile, settings.estimate.bootstrap, settings.estimate.seed
        )
        seconds["verified_mc"] = time.perf_counter() - t
    part = None
    if settings.partitions is not None:
        t = time.perf_counter()
        part = run_partition_estimate(
            profile,
            x,
            fn,
            system.failure_fn,
            np.asarray(settings.radius, dtype=np.float64),
            settings.partitions,
            settings.profile,
            settings.estimate.confidence,
            settings.estimate.bootstrap,
            settings.estimate.seed,
            settings.executor,
        )
        seconds["partitions"] = time.perf_counter() - t
    t = time.perf_counter()
    certified = certified_safe_mass(profile, run.results, part, settings.estimate)
    seconds["certified_mass"] = time.perf_counter() - t
    return Assessment(
        logs,
        x,
        profile,
        kl,
        cells,
        run,
        estimate,
        mc,
        settings,
        system.description,
        tuple(system.state_names),
        seconds,
        vmc,
        part,
        certified,
    )


def certified_safe_mass(
    profile: OperationalProfile,
    mission_results: Sequence[CellResult],
    part: PartitionEstimate | None,
    settings: EstimateSettings,
) -> float:
    """OP mass of the union of every box proven safe: the mission cells' verified boxes, the
    partitions proven whole and the sub-cells' verified boxes (exact, rounded down; see
    estimate.py). Given the fitted OP this is not statistical: every state in it is proven."""
    results = list(mission_results)
    if part is not None:
        for lo, hi, ok in zip(part.parts.lo, part.parts.hi, part.proven_whole, strict=True):
            if ok:
                results.append(CellResult("verified", lo[None], hi[None], 1))
        results.append(CellResult("partial", part.proven_lo, part.proven_hi, 1))
    d = profile.n_dims
    lo = np.concatenate([np.zeros((0, d)), *(r.verified_lo for r in results)])
    hi = np.concatenate([np.zeros((0, d)), *(r.verified_hi for r in results)])
    lo, hi, keep = clip_to_support(lo, hi, profile)
    if not keep.any():
        return 0.0
    pieces = disjoint_union(lo[keep], hi[keep], max_pieces_per_box=settings.max_pieces_per_box)
    # Each piece's mass is rounded down by its worst-case rounding error (see estimate.py), so
    # the certified mass stays a lower bound; an incomplete union only drops pieces.
    unit = 2.0**-53
    per_piece = (5 * d + profile.n_components + 2) * unit
    masses = np.concatenate(
        [
            profile.box_mass(pieces.lo[s : s + 2048], pieces.hi[s : s + 2048])
            for s in range(0, pieces.lo.shape[0], 2048)
        ]
    )
    total = float(np.sum(np.maximum(0.0, masses - per_piece)))
    return min(1.0, total * (1 - masses.size * unit))


def assess(
    paths: Sequence[str | Path],
    system: ReliabilitySystem,
    settings: AssessmentSettings = AssessmentSettings(),
) -> Assessment:
    """Read the flight logs and assess the missions found in them."""
    logs = read_flight_logs(paths)
    if len(logs.missions) < 2:
        problems = "; ".join(f"{p.path}: {p.detail}" for p in logs.problems) or "none reported"
        raise ValueError(
            f"found {len(logs.missions)} mission(s) in the logs, need at least 2 "
            f"(problems: {problems})"
        )
    return assess_samples(logs.initial_states(), system, settings, logs)
