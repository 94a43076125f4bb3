"""Settings of the runtime shield, from configs/shield.toml (validated on load)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shield.plant.config_io import ConfigReader, repo_config_path
from shield.plant.state import N_COMMANDS, N_STATES

__all__ = ["FallbackCandidate", "ShieldSettings", "load_shield_settings"]


@dataclass(frozen=True)
class FallbackCandidate:
    """A command the shield may send instead of a vetoed proposal (held over the horizon)."""

    name: str
    command: tuple[float, float, float, float]


@dataclass(frozen=True)
class ShieldSettings:
    """See configs/shield.toml for the meaning and units of each field."""

    control_period_s: float = 0.1
    horizon_steps: int = 10
    max_estimate_age_s: float = 0.3
    max_proposal_age_s: float = 0.3
    deadline_ms: float = 80.0
    taylor_order: int = 2
    bernstein_order: int = 3
    mode: str = "optimized"
    substeps: int = 1
    engine: str = "affine"
    max_generators: int = 24
    split_dims: tuple[int, ...] = ()
    observation_noise: tuple[float, ...] = (0.03,) * N_STATES
    age_margin: tuple[float, ...] = (0.3, 0.3, 0.3, 0.3, 0.5, 0.5, 0.5, 1.5)
    fallbacks: tuple[FallbackCandidate, ...] = (FallbackCandidate("neutral", (0.0, 0.0, 0.0, 0.0)),)

    @property
    def noise_array(self) -> np.ndarray:
        return np.asarray(self.observation_noise, dtype=float)


def _split_dims(cfg: ConfigReader) -> tuple[int, ...]:
    raw = cfg.raw("verification.split_dims")
    if (
        not isinstance(raw, list)
        or len(raw) > 4
        or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < N_STATES
                   for d in raw)
    ):  # fmt: skip
        raise cfg.error(
            "verification.split_dims",
            f"must be a list of at most 4 state indices 0..7, got {raw!r}",
        )
    return tuple(raw)


def load_shield_settings(path: str | Path | None = None) -> ShieldSettings:
    """Read and validate configs/shield.toml (or `path`); errors name file, key and range."""
    cfg = ConfigReader.open(path or repo_config_path("shield.toml"))
    fallbacks = []
    raw_fallbacks = cfg.raw("fallback")
    if not isinstance(raw_fallbacks, list) or not raw_fallbacks:
        raise cfg.error("fallback", "must be a non-empty list of [[fallback]] tables")
    for i, entry in enumerate(raw_fallbacks):
        key = f"fallback[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise cfg.error(f"{key}.name", "each fallback needs a name (string)")
        command = ConfigReader(cfg.path, {"c": entry.get("command")}).numbers(
            "c", N_COMMANDS, lo=-1.0, hi=1.0
        )
        fallbacks.append(FallbackCandidate(entry["name"], command))  # type: ignore[arg-type]
    substeps = cfg.integer("verification.substeps", 1, 64)
    if substeps & (substeps - 1):
        raise cfg.error("verification.substeps", f"{substeps} is not a power of two (1, 2, 4, ..)")
    return ShieldSettings(
        control_period_s=cfg.number("timing.control_period_s", 0.0, 10.0, lo_open=True),
        horizon_steps=cfg.integer("timing.horizon_steps", 1, 200),
        max_estimate_age_s=cfg.number("timing.max_estimate_age_s", 0.0, 10.0, lo_open=True),
        max_proposal_age_s=cfg.number("timing.max_proposal_age_s", 0.0, 10.0, lo_open=True),
        deadline_ms=cfg.number("timing.deadline_ms", 0.0, 10_000.0, lo_open=True),
        taylor_order=cfg.integer("verification.taylor_order", 1, 6),
        bernstein_order=cfg.integer("verification.bernstein_order", 1, 10),
        mode=cfg.choice("verification.mode", ("optimized", "polar")),
        substeps=substeps,
        engine=cfg.choice("verification.engine", ("affine", "taylor")),
        max_generators=cfg.integer("verification.max_generators", 1, 256),
        split_dims=_split_dims(cfg),
        observation_noise=cfg.numbers("verification.observation_noise", N_STATES, 0.0, 10.0),
        age_margin=cfg.numbers("verification.age_margin", N_STATES, 0.0, 100.0),
        fallbacks=tuple(fallbacks),
    )
