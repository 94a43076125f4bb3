"""Typed verdicts of a closed-loop reachability check (never a bare bool).

`Verified`: every property was proven on sound enclosures. `Violated`: a concrete simulated
trajectory breaks a property; it carries that trajectory. `Unknown(reason)`: neither (the
enclosure was too wide or not finite, or integration failed); the reason says which.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = ["Counterexample", "Unknown", "Verdict", "Verified", "Violated", "verdict_name"]


@dataclass(frozen=True)
class Counterexample:
    """A simulated trajectory that violates a property.

    initial_state (n,); times (T,) [s]; states (T, n) in the problem's state order; the
    property's description, the control step (1-based) where it first fails and the margin
    by which it fails (> 0, in the property's units). noise: (steps, n_inputs) the
    observation errors the network saw at each step, when the problem has observation noise.
    """

    initial_state: np.ndarray
    times: np.ndarray
    states: np.ndarray
    property: str
    step: int
    margin: float
    noise: np.ndarray | None = None

    def to_json(self) -> dict:
        """A JSON-ready dict (lists of floats)."""
        return {
            "initial_state": [float(v) for v in self.initial_state],
            "property": self.property,
            "step": int(self.step),
            "margin": float(self.margin),
            "times": [float(t) for t in self.times],
            "states": [[float(v) for v in row] for row in self.states],
            "noise": None
            if self.noise is None
            else [[float(v) for v in row] for row in self.noise],
        }


@dataclass(frozen=True)
class Verified:
    """Every property holds for every trajectory from the initial set (sound enclosures)."""

    name: Literal["verified"] = field(default="verified", init=False)


@dataclass(frozen=True)
class Violated:
    """A concrete simulated trajectory from the initial set violates a property."""

    counterexample: Counterexample
    name: Literal["violated"] = field(default="violated", init=False)


@dataclass(frozen=True)
class Unknown:
    """Neither proven nor refuted; `reason` says what could not be proven or computed."""

    reason: str
    name: Literal["unknown"] = field(default="unknown", init=False)


Verdict = Verified | Violated | Unknown


def verdict_name(verdict: Verdict) -> str:
    """'verified' | 'violated' | 'unknown'."""
    return verdict.name
