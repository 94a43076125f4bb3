"""The operational profile of initial states and the episode settings (configs/profile.toml)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shield.plant.config_io import ConfigReader, repo_config_path
from shield.plant.state import N_STATES

__all__ = ["OperationalProfile", "load_profile", "DEFAULT_PROFILE_CONFIG", "SECTIONS"]

DEFAULT_PROFILE_CONFIG = repo_config_path("profile.toml")

_KEYS = ("x_m", "y_m", "z_m", "psi_rad", "u_m_s", "v_m_s", "w_m_s", "r_rad_s")
_LIMITS = (5.0, 5.0, 5.0, 3.14, 2.0, 2.0, 2.0, 2.0)


@dataclass(frozen=True)
class OperationalProfile:
    """Uniform box of initial states, lo/hi (8,) in STATE_NAMES order, and episode settings."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    control_period_s: float
    substeps: int
    max_steps: int

    def sample(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
        """n initial states (n, 8), or one (8,) when n is None."""
        shape = (N_STATES,) if n is None else (n, N_STATES)
        return rng.uniform(np.asarray(self.lo), np.asarray(self.hi), size=shape)


SECTIONS = ("initial_state", "training_initial_state")


def load_profile(
    path: str | Path | None = None, section: str = "initial_state"
) -> OperationalProfile:
    """Load and validate configs/profile.toml (errors name file, key and allowed range).

    section: "initial_state" (the operational profile: evaluation, Monte Carlo, the shield's
    missions) or "training_initial_state" (the narrower box the policy was trained on).
    """
    if section not in SECTIONS:
        raise ValueError(f"profile section must be one of {SECTIONS}, got {section!r}")
    cfg = ConfigReader.open(DEFAULT_PROFILE_CONFIG if path is None else path)
    cfg.choice(f"{section}.distribution", ("uniform",))
    lo, hi = [], []
    for key, limit in zip(_KEYS, _LIMITS, strict=True):
        full = f"{section}.{key}"
        low, high = cfg.numbers(full, 2, lo=-limit, hi=limit)
        if low > high:
            raise cfg.error(full, f"lower bound {low} exceeds upper bound {high}")
        lo.append(low)
        hi.append(high)
    return OperationalProfile(
        lo=tuple(lo),
        hi=tuple(hi),
        control_period_s=cfg.number("episode.control_period_s", lo=0.001, hi=1.0),
        substeps=cfg.integer("episode.substeps", lo=1, hi=100),
        max_steps=cfg.integer("episode.max_steps", lo=1, hi=100000),
    )
