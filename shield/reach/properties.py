"""Properties of a closed-loop problem, checked soundly on enclosures and exactly on trajectories.

Each property answers two questions:
- `proven(enclosure) -> bool (B,)`: does it hold for every state the enclosure contains
  (the sampling-instant box for goals; the whole-period pieces for `always`, avoid and
  safe-set checks, so the property holds between sampling instants too)? A non-finite
  bound never proves anything.
- `margin_violated(times, states, step_of_sample) -> (B,)`: by how much a concrete
  trajectory violates it (> 0 means violated), used by the counterexample search.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from shield.reach.expressions import Constraint

__all__ = [
    "AlwaysConstraint",
    "AvoidBox",
    "GoalBox",
    "Property",
    "SafeSetCheck",
    "SafeSetProperty",
    "StepEnclosure",
]


@dataclass(frozen=True)
class StepEnclosure:
    """Sound enclosures of control step `step` (1-based) for a batch of B initial boxes.

    lo, hi: (B, n) box at the sampling instant ending the step.
    piece_lo, piece_hi: (B, P, n) boxes of the P integration sub-steps covering the whole
    period (their union encloses every state during the period).
    pieces: the P sub-step Taylor models (each (B, n), over the initial variables and time),
    or an empty tuple when only boxes are known.
    """

    step: int
    lo: np.ndarray
    hi: np.ndarray
    piece_lo: np.ndarray
    piece_hi: np.ndarray
    pieces: tuple[Any, ...] = ()

    @property
    def period_lo(self) -> np.ndarray:
        """(B, n) whole-period box, lower corner."""
        return self.piece_lo.min(axis=1)

    @property
    def period_hi(self) -> np.ndarray:
        """(B, n) whole-period box, upper corner."""
        return self.piece_hi.max(axis=1)


class Property(Protocol):
    """What every property implements (see the module docstring)."""

    description: str

    def proven(self, enclosure: StepEnclosure) -> np.ndarray: ...

    def margin_violated(
        self, times: np.ndarray, states: np.ndarray, step_of_sample: np.ndarray
    ) -> np.ndarray: ...


@runtime_checkable
class SafeSetCheck(Protocol):
    """Generic hook: `check(box_lo (n,), box_hi (n,)) -> "safe" | "unsafe" | "unknown"`.

    "safe" only when no state in the box is unsafe (e.g. the cage collision test).
    """

    def check(
        self, box_lo: np.ndarray, box_hi: np.ndarray
    ) -> Literal["safe", "unsafe", "unknown"]: ...


def _finite(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], dtype=bool)
    for array in arrays:
        ok &= np.all(np.isfinite(array.reshape(array.shape[0], -1)), axis=1)
    return ok


@dataclass(frozen=True)
class GoalBox:
    """The state at the end of control step `at_step` lies in [lo, hi] (inf = unconstrained)."""

    at_step: int
    lo: np.ndarray
    hi: np.ndarray
    description: str = "goal"

    def proven(self, enclosure: StepEnclosure) -> np.ndarray:
        if enclosure.step != self.at_step:
            return np.ones(enclosure.lo.shape[0], dtype=bool)
        inside = np.all((enclosure.lo >= self.lo) & (enclosure.hi <= self.hi), axis=1)
        return inside & _finite(enclosure.lo, enclosure.hi)

    def margin_violated(
        self, times: np.ndarray, states: np.ndarray, step_of_sample: np.ndarray
    ) -> np.ndarray:
        """states (B, T, n); the sample whose step index is at_step and is last of it."""
        hits = np.nonzero(step_of_sample == self.at_step)[0]
        if hits.size == 0:
            return np.full(states.shape[0], -np.inf)
        final = states[:, hits[-1], :]
        outside = np.maximum(self.lo - final, final - self.hi)
        return np.max(np.where(np.isfinite(outside), outside, -np.inf), axis=1)


@dataclass(frozen=True)
class AvoidBox:
    """The state never enters the open box (lo, hi) at any instant."""

    lo: np.ndarray
    hi: np.ndarray
    description: str = "avoid"

    def proven(self, enclosure: StepEnclosure) -> np.ndarray:
        # Disjoint in at least one coordinate, for every sub-step piece.
        apart = (enclosure.piece_hi <= self.lo) | (enclosure.piece_lo >= self.hi)
        return np.all(np.any(apart, axis=2), axis=1) & _finite(
            enclosure.piece_lo, enclosure.piece_hi
        )

    def margin_violated(
        self, times: np.ndarray, states: np.ndarray, step_of_sample: np.ndarray
    ) -> np.ndarray:
        depth = np.minimum(states - self.lo, self.hi - states).min(axis=2)
        return depth.max(axis=1)


@dataclass(frozen=True)
class AlwaysConstraint:
    """g(x) >= 0 at every instant; g compiled from a spec expression over the state names."""

    constraint: Constraint
    state_names: tuple[str, ...]

    @property
    def description(self) -> str:
        return f"always {self.constraint.text}"

    def _evaluate(self, components: Sequence[Any], ops: Any) -> Any:
        return self.constraint.g(dict(zip(self.state_names, components, strict=True)), ops)

    def lower_bound(self, enclosure: StepEnclosure) -> np.ndarray:
        """(B,) a sound lower bound of g over the whole period."""
        from shield.reach import TM_OPS, TaylorModel
        from shield.reach.tight_bounds import tight_bound

        batch = enclosure.lo.shape[0]
        lowest = np.full(batch, np.inf)
        if enclosure.pieces:
            models = list(enclosure.pieces)
        else:
            models = [
                TaylorModel.from_box(enclosure.piece_lo[:, p], enclosure.piece_hi[:, p], 1)
                for p in range(enclosure.piece_lo.shape[1])
            ]
        for model in models:
            n = len(self.state_names)
            value = self._evaluate([model[..., i] for i in range(n)], TM_OPS)
            if isinstance(value, TaylorModel):
                lo, _ = tight_bound(value)
            else:
                lo = np.full(batch, float(value))
            lowest = np.minimum(lowest, np.where(np.isfinite(lo), lo, -np.inf))
        return lowest

    def proven(self, enclosure: StepEnclosure) -> np.ndarray:
        return self.lower_bound(enclosure) >= 0.0

    def margin_violated(
        self, times: np.ndarray, states: np.ndarray, step_of_sample: np.ndarray
    ) -> np.ndarray:
        from shield.reach import NUMPY_OPS

        g = self._evaluate([states[..., i] for i in range(states.shape[-1])], NUMPY_OPS)
        g = np.broadcast_to(np.asarray(g, dtype=float), states.shape[:2])
        return np.max(-g, axis=1)


@dataclass(frozen=True)
class SafeSetProperty:
    """Wraps a SafeSetCheck hook: every whole-period piece must be reported "safe".

    A hook that also has `check_batch(lo (B, n), hi (B, n)) -> codes (B,)` (0 safe,
    1 unknown, 2 unsafe, as shield.plant.box_check.CageCollisionCheck) is called once per
    step for all pieces instead of once per piece."""

    hook: SafeSetCheck
    description: str = "safe set"

    def proven(self, enclosure: StepEnclosure) -> np.ndarray:
        batch, n_pieces = enclosure.piece_lo.shape[:2]
        result = _finite(enclosure.piece_lo, enclosure.piece_hi)
        check_batch = getattr(self.hook, "check_batch", None)
        if check_batch is not None:  # one vectorised call for every piece of every box
            if np.any(result):
                n = enclosure.piece_lo.shape[-1]
                lo = enclosure.piece_lo[result].reshape(-1, n)
                hi = enclosure.piece_hi[result].reshape(-1, n)
                codes = np.asarray(check_batch(lo, hi)).reshape(-1, n_pieces)
                result[result] = np.all(codes == 0, axis=1)
            return result
        for b in range(batch):
            for p in range(n_pieces):
                if not result[b]:
                    break
                answer = self.hook.check(enclosure.piece_lo[b, p], enclosure.piece_hi[b, p])
                result[b] = answer == "safe"
        return result

    def margin_violated(
        self, times: np.ndarray, states: np.ndarray, step_of_sample: np.ndarray
    ) -> np.ndarray:
        batch, samples = states.shape[:2]
        margin = np.full(batch, -np.inf)
        check_batch = getattr(self.hook, "check_batch", None)
        if check_batch is not None:
            flat = states.reshape(-1, states.shape[-1])
            finite = np.all(np.isfinite(flat), axis=1)
            unsafe = np.zeros(flat.shape[0], dtype=bool)
            if np.any(finite):
                unsafe[finite] = np.asarray(check_batch(flat[finite], flat[finite])) == 2
            return np.where(unsafe.reshape(batch, samples).any(axis=1), 1.0, margin)
        for b in range(batch):
            for t in range(samples):
                if self.hook.check(states[b, t], states[b, t]) == "unsafe":
                    margin[b] = 1.0
                    break
        return margin
