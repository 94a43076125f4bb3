"""The system under assessment: the BlueROV2 docking into the cage under the shipped policy.

- Verifier: closed-loop reachability over `horizon.steps` control periods from each cell,
  the property being that every enclosure is "safe" for the cage collision test
  (shield.plant.box_check). Two engines (`verifier.engine`):
  "affine" (default): shield.reliability.fast_engine, the shield's affine-form engine
  (shield.runtime.fast_reach) batched over the cells; a cell stops verified as soon as its
  whole end-of-period box is docked (the mission ends there, as in the simulator);
  "taylor": shield.reach.closed_loop.reach_batch with Taylor models, which keeps flying a
  docked box (only more pessimistic).
  Neither feeds observation noise to the policy: Monte Carlo runs it on the true state.
- Monte Carlo: the vectorised simulator (shield.plant.simulate) over the same horizon with
  the same policy; a run fails when the body touches a wall (checked after every RK4
  sub-step). Once docked a simulated vehicle is frozen. A timeout is not a failure in either.

Settings come from configs/reliability.toml (validated, errors name file, key and range);
the period and RK4 sub-steps of the simulation from configs/profile.toml. Everything heavy
(the network, the plant) is built lazily in each worker process, once.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DockingSystem",
    "DockingVerifier",
    "ReliabilityConfig",
    "docking_system",
    "load_reliability_config",
]

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "configs" / "reliability.toml"


@dataclass(frozen=True)
class ReliabilityConfig:
    steps: int
    engine: str
    taylor_order: int
    bernstein_order: int
    mode: str
    integration_substeps: int
    max_width_m: float
    search_samples: int
    mc_batch_size: int
    path: str
    max_generators: int = 96
    control_symbols: int = 16
    cells_per_call: int = 64


def load_reliability_config(path: str | Path | None = None) -> ReliabilityConfig:
    """Read and validate configs/reliability.toml (or `path`)."""
    from shield.plant.config_io import ConfigReader

    cfg = ConfigReader.open(DEFAULT_CONFIG if path is None else path)
    return ReliabilityConfig(
        steps=cfg.integer("horizon.steps", lo=1, hi=100_000),
        engine=cfg.choice("verifier.engine", ("affine", "taylor")),
        taylor_order=cfg.integer("verifier.taylor_order", lo=1, hi=8),
        bernstein_order=cfg.integer("verifier.bernstein_order", lo=1, hi=12),
        mode=cfg.choice("verifier.mode", ("optimized", "polar")),
        integration_substeps=_substeps(cfg),
        max_width_m=cfg.number("verifier.max_width_m", lo=0.0, lo_open=True),
        search_samples=cfg.integer("verifier.search_samples", lo=0, hi=100_000),
        mc_batch_size=cfg.integer("montecarlo.batch_size", lo=1, hi=1_000_000),
        path=str(cfg.path),
        max_generators=cfg.integer("verifier.max_generators", lo=1, hi=1024),
        control_symbols=cfg.integer("verifier.control_symbols", lo=0, hi=1024),
    )


def _substeps(cfg: Any) -> int:
    """verifier.integration_substeps: 1..64, a power of two (exact step sizes, affine engine)."""
    value = cfg.integer("verifier.integration_substeps", lo=1, hi=64)
    if value & (value - 1):
        raise cfg.error("verifier.integration_substeps", f"{value} is not a power of two")
    return value


def _file_digest(*paths: Path) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.read_bytes() if p.is_file() else b"<missing>")
    return h.hexdigest()[:16]


@cache
def _problem_parts(config_path: str) -> tuple[Any, Any, ReliabilityConfig]:
    """(ClosedLoopProblem template, ReachSettings, config), built once per process."""
    import torch

    torch.set_num_threads(1)
    from policy.actor import actor_network
    from shield.plant import BlueROVDynamics, CageCollisionCheck, load_cage, load_vehicle
    from shield.plant.profile import load_profile
    from shield.reach.closed_loop import ClosedLoopProblem, ReachSettings
    from shield.reach.properties import SafeSetProperty

    config = load_reliability_config(config_path)
    episode = load_profile()
    problem = ClosedLoopProblem(
        dynamics=BlueROVDynamics(load_vehicle()),
        network=actor_network(),
        network_inputs=tuple(range(8)),
        initial_lo=np.zeros(8),
        initial_hi=np.zeros(8),
        control_period=episode.control_period_s,
        steps=config.steps,
        properties=(SafeSetProperty(CageCollisionCheck(load_cage()), "no cage contact"),),
    )
    settings = ReachSettings(
        taylor_order=config.taylor_order,
        bernstein_order=config.bernstein_order,
        mode=config.mode,
        substeps=config.integration_substeps,
        max_width=config.max_width_m,
        # The verifier's own counterexample search simulates corners point by point and
        # takes minutes per box here; DockingVerifier searches with the vectorised plant
        # simulator instead (the Monte Carlo model), which is what "violated" needs.
        search="never",
        stop_when_unproven=True,
    )
    return problem, settings, config


@dataclass(frozen=True)
class DockingVerifier:
    """CellVerifier: reach_batch over the configured horizon; verdicts are shield.reach's."""

    config_path: str
    fingerprint: str

    def verify_cells(self, lo: np.ndarray, hi: np.ndarray) -> list[Any]:
        """Verified / Unknown from the configured engine; an unknown cell becomes Violated
        when one of `search_samples` simulated starts in it (centre, then seeded uniform
        draws) touches the cage within the horizon."""
        problem, settings, config = _problem_parts(self.config_path)
        if config.engine == "affine":
            verdicts = _affine_verdicts(problem, config, lo, hi)
        else:
            from shield.reach.closed_loop import reach_batch

            verdicts = list(reach_batch(problem, lo, hi, settings).verdicts)
        unknown = [i for i, v in enumerate(verdicts) if type(v).__name__ == "Unknown"]
        if unknown and config.search_samples > 0:
            for i, example in zip(unknown, _search(lo[unknown], hi[unknown], config), strict=True):
                if example is not None:
                    verdicts[i] = example
        return verdicts


def _affine_verdicts(problem: Any, config: ReliabilityConfig, lo, hi) -> list[Any]:
    """Verified / Unknown per box from shield.reliability.fast_engine, in batches of
    `cells_per_call` rows (each row's result does not depend on the others in its batch)."""
    from shield.reach.verdict import Unknown, Verified
    from shield.reliability.fast_engine import fast_verify_cells
    from shield.runtime.fast_reach import FastReachSettings

    engine_settings = FastReachSettings(
        substeps=config.integration_substeps,
        max_generators=config.max_generators,
        mode=config.mode,
        control_symbols=config.control_symbols,
    )
    check = problem.properties[0].hook
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    out: list[Any] = []
    for s in range(0, lo.shape[0], config.cells_per_call):
        part = fast_verify_cells(
            problem.dynamics,
            problem.network,
            check,
            lo[s : s + config.cells_per_call],
            hi[s : s + config.cells_per_call],
            problem.steps,
            problem.control_period,
            engine_settings,
            max_width=config.max_width_m,
        )
        for ok, why in zip(part.verified, part.reasons, strict=True):
            out.append(Verified() if ok else Unknown(why))
    return out


def _simulate(states: np.ndarray, config: ReliabilityConfig, record: bool) -> Any:
    from policy.actor import load_actor
    from shield.plant import load_cage, load_vehicle
    from shield.plant.profile import load_profile
    from shield.plant.simulate import simulate

    episode = load_profile()
    return simulate(
        states,
        load_actor().act,
        config.steps,
        load_vehicle(),
        episode.control_period_s,
        episode.substeps,
        load_cage(),
        record=record,
    )


def run_period() -> float:
    """The control period [s] (configs/profile.toml)."""
    from shield.plant.profile import load_profile

    return load_profile().control_period_s


def _box_rng(lo: np.ndarray, hi: np.ndarray) -> np.random.Generator:
    """A generator seeded by a box's exact bounds: the same draws in any batch."""
    words = np.frombuffer(np.concatenate([lo, hi]).astype(np.float64).tobytes(), np.uint32)
    return np.random.default_rng([int(w) for w in words])


def _search(lo: np.ndarray, hi: np.ndarray, config: ReliabilityConfig) -> list[Any]:
    """Per box (B, 8): a Violated verdict with a simulated colliding trajectory, or None."""
    from shield.reach.verdict import Counterexample, Violated

    k = config.search_samples
    # Draws seeded by each box's own bounds, so a box gets the same ones in any batch.
    u = np.stack([_box_rng(a, b).uniform(size=(k, 8)) for a, b in zip(lo, hi, strict=True)])
    starts = lo[:, None, :] + (hi - lo)[:, None, :] * u
    starts[:, 0] = 0.5 * (lo + hi)
    flat = starts.reshape(-1, 8)
    collided = _simulate(flat, config, record=False).collided.reshape(lo.shape[0], k)
    out: list[Any] = []
    for b in range(lo.shape[0]):
        hits = np.flatnonzero(collided[b])
        if hits.size == 0:
            out.append(None)
            continue
        run = _simulate(starts[b, hits[0]][None], config, record=True)
        step = int(run.collision_step[0])
        states = run.states[0, : step + 1]
        example = Counterexample(
            starts[b, hits[0]].copy(),
            run_period() * np.arange(states.shape[0]),
            states,
            "no cage contact (simulated, RK4)",
            max(step, 1),
            1.0,
        )
        out.append(Violated(example))
    return out


@dataclass(frozen=True)
class DockingSystem:
    config_path: str
    state_names: tuple[str, ...] = ("x", "y", "z", "psi", "u", "v", "w", "r")

    @property
    def description(self) -> str:
        config = load_reliability_config(self.config_path)
        return (
            f"BlueROV2 docking under the shipped TD3 actor; failure = cage contact within "
            f"{config.steps} control periods (a mission ends once docked); verifier: "
            + (
                f"affine engine, {config.integration_substeps} substeps, "
                f"{config.max_generators} generators, {config.mode} mode"
                if config.engine == "affine"
                else f"Taylor models, {config.mode} mode, Taylor order {config.taylor_order}, "
                f"Bernstein order {config.bernstein_order}"
            )
            + "; no observation noise"
        )

    @property
    def verifier(self) -> DockingVerifier:
        digest = _file_digest(
            Path(self.config_path),
            REPO / "policy" / "weights" / "actor.pt",
            REPO / "configs" / "bluerov2.toml",
            REPO / "configs" / "cage.toml",
            REPO / "configs" / "profile.toml",
            # the engines' code: a changed engine must not reuse cached verdicts
            REPO / "shield" / "reliability" / "fast_engine.py",
            *sorted((REPO / "shield" / "runtime").glob("*.py")),
            *sorted((REPO / "shield" / "reach").glob("*.py")),
        )
        return DockingVerifier(self.config_path, f"docking:{digest}")

    def failure_fn(self, states: np.ndarray) -> np.ndarray:
        """(B, 8) initial states -> (B,) True where the simulated mission touches the cage."""
        config = load_reliability_config(self.config_path)
        x = np.asarray(states, dtype=np.float64)
        failed = np.zeros(x.shape[0], bool)
        for s in range(0, x.shape[0], config.mc_batch_size):
            chunk = x[s : s + config.mc_batch_size]
            failed[s : s + chunk.shape[0]] = _simulate(chunk, config, record=False).collided
        return failed


def docking_system(config_path: str | Path | None = None) -> DockingSystem:
    """The default system of `rovshield reliability`."""
    path = Path(DEFAULT_CONFIG if config_path is None else config_path)
    load_reliability_config(path)  # fail early, with the file and key, on a bad config
    return DockingSystem(str(path))
