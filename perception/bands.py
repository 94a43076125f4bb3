"""Interval widths and coverage by distance band (how far the vehicle's nose is from the cage).

The shield needs the interval tight where the clearance is small: in front of the opening and
inside the cage. `band_table` splits the evaluated estimates by the true nose position
x_nose = x + half body length (cage frame; the opening is at x = 0, the cage at x > 0) and
reports per band: frames, valid estimates, joint coverage with its one-sided 95 %
Clopper-Pearson lower bound, and the median full width of each state's interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BANDS", "Band", "band_table", "coverage_lower_bound"]

STATE_NAMES = ("x", "y", "z", "psi", "u", "v", "w", "r")


@dataclass(frozen=True)
class Band:
    """Estimates whose true nose position x_nose [m] is in [lo, hi)."""

    name: str
    lo: float
    hi: float
    means: str


BANDS = (
    Band("far", -np.inf, -2.0, "nose more than 2 m in front of the opening"),
    Band("front_1_2m", -2.0, -1.0, "nose 1-2 m in front of the opening"),
    Band("front_0_1m", -1.0, 0.0, "nose 0-1 m in front of the opening"),
    Band("inside", 0.0, np.inf, "nose past the opening (inside the cage)"),
    Band("inside_entry", 0.0, 0.5, "nose 0-0.5 m past the opening (entering; docked from ~0.51 m)"),
    Band("inside_deep", 0.5, np.inf, "nose over 0.5 m in (camera within 0.3 m of the back wall)"),
    Band("near", -1.2, np.inf, "nose within 1.2 m of the opening, or inside (the shield's need)"),
)


def coverage_lower_bound(contained: int, total: int, confidence: float = 0.95) -> float | None:
    """One-sided Clopper-Pearson lower confidence bound on a rate from contained / total."""
    if total <= 0:
        return None
    if contained <= 0:
        return 0.0
    from scipy.stats import beta

    # P(X >= contained | p = lower) = 1 - confidence
    return float(beta.ppf(1.0 - confidence, contained, total - contained + 1))


def _medians(widths: np.ndarray) -> dict:
    return {
        name: (float(np.median(widths[:, i])) if len(widths) else None)
        for i, name in enumerate(STATE_NAMES)
    }


def band_table(
    frame_nose_x: np.ndarray,
    frame_valid: np.ndarray,
    nose_x: np.ndarray,
    contained: np.ndarray,
    widths: np.ndarray,
) -> list[dict]:
    """One row per band (BANDS order).

    frame_nose_x (F,), frame_valid (F,) bool: every frame's true nose x [m] and whether its
    estimate was valid; nose_x (N,), contained (N, 8) bool, widths (N, 8): the valid
    estimates' true nose x, per-state containment and full widths (upper - lower).
    """
    frame_nose_x = np.asarray(frame_nose_x, dtype=np.float64).reshape(-1)
    frame_valid = np.asarray(frame_valid, dtype=bool).reshape(-1)
    nose_x = np.asarray(nose_x, dtype=np.float64).reshape(-1)
    contained = np.asarray(contained, dtype=bool).reshape(-1, 8)
    widths = np.asarray(widths, dtype=np.float64).reshape(-1, 8)
    rows = []
    for band in BANDS:
        in_frames = (frame_nose_x >= band.lo) & (frame_nose_x < band.hi)
        mask = (nose_x >= band.lo) & (nose_x < band.hi)
        joint = contained[mask].all(axis=1)
        rows.append(
            {
                "band": band.name,
                "means": band.means,
                "frames": int(in_frames.sum()),
                "valid": int((in_frames & frame_valid).sum()),
                "estimates": int(mask.sum()),
                "misses": int((~joint).sum()),
                "joint_coverage": float(joint.mean()) if len(joint) else None,
                "joint_coverage_lower_95": coverage_lower_bound(int(joint.sum()), len(joint)),
                "width_median": _medians(widths[mask]),
            }
        )
    return rows
