"""A reference system with an exactly known answer, to check the pipeline end to end.

State: the 8 docking-state components. Failure: the initial surge position is past a
threshold, x > threshold. Its verifier is exact on boxes (verified when hi_x <= threshold,
violated when lo_x > threshold, unknown when the box straddles it), and the true pfd under
an OP is the OP mass of the half-space, which `true_pfd` computes exactly. The interval
estimate must come out >= true_pfd, and Monte Carlo must scatter around it:

    rovshield reliability LOGS --system shield.reliability.reference:threshold_system
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shield.reliability.profile import OperationalProfile

__all__ = ["ThresholdSystem", "ThresholdVerifier", "threshold_system", "true_pfd"]

STATE_NAMES = ("x", "y", "z", "psi", "u", "v", "w", "r")


@dataclass(frozen=True)
class ThresholdVerifier:
    threshold: float = 0.3

    @property
    def fingerprint(self) -> str:
        return f"reference-threshold:{self.threshold!r}"

    def verify_cells(self, lo: np.ndarray, hi: np.ndarray) -> list[str]:
        """One verdict per box (B, 8): 'verified' | 'violated' | 'unknown'."""
        return [
            "verified" if h <= self.threshold else "violated" if lo_ > self.threshold else "unknown"
            for lo_, h in zip(lo[:, 0], hi[:, 0], strict=True)
        ]


@dataclass(frozen=True)
class ThresholdSystem:
    threshold: float = 0.3
    state_names: tuple[str, ...] = STATE_NAMES

    @property
    def description(self) -> str:
        return f"reference system: failure iff x > {self.threshold} m (exact verifier)"

    @property
    def verifier(self) -> ThresholdVerifier:
        return ThresholdVerifier(self.threshold)

    def failure_fn(self, states: np.ndarray) -> np.ndarray:
        """(B, 8) -> (B,) bool."""
        return np.asarray(states)[:, 0] > self.threshold


def threshold_system() -> ThresholdSystem:
    return ThresholdSystem()


def true_pfd(profile: OperationalProfile, threshold: float) -> float:
    """OP mass of {x > threshold}, exactly."""
    lo = np.full((1, profile.n_dims), -np.inf)
    hi = np.full((1, profile.n_dims), np.inf)
    lo[0, 0] = threshold
    return float(profile.box_mass(lo, hi)[0])
