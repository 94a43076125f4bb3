"""Local verdict per cell: the closed-loop verifier over the docking horizon, batched.

A `CellVerifier` is anything with ``verify_cells(lo (B, d), hi (B, d)) -> list[verdict]``
where each verdict is "verified" (every trajectory from the box is safe), "violated" (a real
failing trajectory starts in the box) or "unknown". Verdicts may be strings or the
closed-loop verifier's typed `Verified` / `Violated` / `Unknown` objects (matched by class
name, so this module does not import the verifier).

`VerifyCells` turns one batch of cells into `CellResult`s: a cell that is not verified counts
as failing (as in the paper), except for the parts of it that splitting proves safe: unknown
boxes are bisected along their widest component (relative to the cell's own widths), breadth
first, all sub-boxes of a batch in one verifier call per level, until a budget of verifier
boxes per cell is spent. The verified sub-boxes are credited; the rest of the cell fails.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "CellResult",
    "CellVerifier",
    "VerifyCells",
    "verdict_outcome",
    "verdict_reason",
]

Outcome = Literal["verified", "violated", "unknown"]
Status = Literal["verified", "partial", "violated", "unknown"]


@runtime_checkable
class CellVerifier(Protocol):
    """verify_cells(lo (B, d), hi (B, d)) -> B verdicts; fingerprint names what it verifies
    (problem, settings, versions) so that cached results of another verifier are not reused."""

    fingerprint: str

    def verify_cells(self, lo: np.ndarray, hi: np.ndarray) -> Sequence[Any]: ...


def verdict_outcome(verdict: Any) -> Outcome:
    """'verified' | 'violated' | 'unknown' from a string or a typed verdict object."""
    name = verdict.lower() if isinstance(verdict, str) else type(verdict).__name__.lower()
    if name in ("verified", "safe"):
        return "verified"
    if name in ("violated", "unsafe"):
        return "violated"
    return "unknown"


def verdict_reason(verdict: Any) -> str:
    """What the verifier said beyond the outcome: Unknown's reason, Violated's failure."""
    if isinstance(verdict, str):
        return ""
    reason = getattr(verdict, "reason", "")
    example = getattr(verdict, "counterexample", None)
    if example is not None:
        where = getattr(example, "initial_state", None)
        start = "" if where is None else f" from {np.round(np.asarray(where), 4).tolist()}"
        reason = f"counterexample: {getattr(example, 'property', '?')} fails at step " + (
            f"{getattr(example, 'step', '?')}{start}"
        )
    return str(reason)


@dataclass(frozen=True)
class CellResult:
    """Verdict for one cell. verified_lo/hi (k, d): the boxes inside the cell proven safe
    (the whole cell when status is "verified"); boxes_checked: verifier boxes spent."""

    status: Status
    verified_lo: np.ndarray
    verified_hi: np.ndarray
    boxes_checked: int
    reason: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "verified_lo": self.verified_lo.tolist(),
            "verified_hi": self.verified_hi.tolist(),
            "boxes_checked": self.boxes_checked,
            "reason": self.reason,
        }

    @staticmethod
    def from_json(obj: dict[str, Any], d: int) -> CellResult:
        lo = np.asarray(obj["verified_lo"], dtype=np.float64).reshape(-1, d)
        hi = np.asarray(obj["verified_hi"], dtype=np.float64).reshape(-1, d)
        return CellResult(obj["status"], lo, hi, int(obj["boxes_checked"]), obj.get("reason", ""))

    def same_as(self, other: CellResult) -> bool:
        return (
            self.status == other.status
            and np.array_equal(self.verified_lo, other.verified_lo)
            and np.array_equal(self.verified_hi, other.verified_hi)
        )


def _volume_fraction(lo: np.ndarray, hi: np.ndarray, width: np.ndarray) -> float:
    """Share of a cell of widths `width` (d,) covered by disjoint boxes lo, hi (k, d),
    counting only the components where the cell has a width."""
    if lo.shape[0] == 0:
        return 0.0
    has = width > 0
    return float(np.sum(np.prod((hi[:, has] - lo[:, has]) / width[has], axis=1)))


def _bisect(lo: np.ndarray, hi: np.ndarray, ref_width: np.ndarray):
    """Halve each box (m, d) along its widest component relative to ref_width (m, d)."""
    rel = np.where(ref_width > 0, (hi - lo) / np.where(ref_width > 0, ref_width, 1.0), -1.0)
    axis = np.argmax(rel, axis=1)
    rows = np.arange(lo.shape[0])
    mid = 0.5 * (lo[rows, axis] + hi[rows, axis])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[rows, axis] = mid
    right_lo[rows, axis] = mid
    return np.concatenate([lo, right_lo]), np.concatenate([left_hi, hi])


@dataclass(frozen=True)
class VerifyCells:
    """Picklable cell function for the executors: (lo, hi) (B, d) -> B CellResults.

    split_budget: most verifier boxes per cell, the cell itself included (1 = no splitting).
    """

    verifier: CellVerifier
    split_budget: int = 1
    fingerprint: str = field(init=False)

    def __post_init__(self) -> None:
        if self.split_budget < 1:
            raise ValueError("VerifyCells.split_budget must be >= 1")
        tag = f"{self.verifier.fingerprint}|split={self.split_budget}"
        object.__setattr__(self, "fingerprint", hashlib.sha256(tag.encode()).hexdigest()[:16])

    def _check(self, lo: np.ndarray, hi: np.ndarray) -> tuple[list[Outcome], list[str]]:
        verdicts = list(self.verifier.verify_cells(lo, hi))
        if len(verdicts) != lo.shape[0]:
            raise RuntimeError(
                f"verifier returned {len(verdicts)} verdicts for {lo.shape[0]} boxes"
            )
        return [verdict_outcome(v) for v in verdicts], [verdict_reason(v) for v in verdicts]

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> list[CellResult]:
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        n, d = lo.shape
        width = hi - lo
        verified: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(n)]
        violated = np.zeros(n, bool)
        spent = np.zeros(n, int)
        # Frontier of boxes still to check: owner cell, lo, hi.
        owner, f_lo, f_hi = np.arange(n), lo, hi
        reasons = [""] * n
        while owner.size:
            outcomes, why = self._check(f_lo, f_hi)
            np.add.at(spent, owner, 1)
            unknown = []
            for k, outcome in enumerate(outcomes):
                cell = owner[k]
                if outcome == "verified":
                    verified[cell].append((f_lo[k], f_hi[k]))
                    continue
                if outcome == "violated" and not violated[cell]:
                    violated[cell] = True
                    reasons[cell] = why[k]
                reasons[cell] = reasons[cell] or why[k]
                if outcome == "unknown":
                    unknown.append(k)
            unknown_idx = np.asarray(unknown, dtype=int)
            if unknown_idx.size == 0:
                break
            # A cell whose unknown boxes would, once halved, overrun its budget stops here.
            cells = owner[unknown_idx]
            n_unknown = np.bincount(cells, minlength=n)
            affordable = spent + 2 * n_unknown <= self.split_budget
            unknown_idx = unknown_idx[affordable[cells] & ~violated[cells]]
            if unknown_idx.size == 0:
                break
            f_lo, f_hi = _bisect(f_lo[unknown_idx], f_hi[unknown_idx], width[owner[unknown_idx]])
            owner = np.concatenate([owner[unknown_idx], owner[unknown_idx]])
        results = []
        for i in range(n):
            boxes = verified[i]
            v_lo = np.array([b[0] for b in boxes]).reshape(-1, d)
            v_hi = np.array([b[1] for b in boxes]).reshape(-1, d)
            fraction = _volume_fraction(v_lo, v_hi, width[i])
            if violated[i]:
                status: Status = "violated"
            elif boxes and fraction >= 1.0 - 1e-12:
                status = "verified"
            elif boxes:
                status = "partial"
            else:
                status = "unknown"
            reason = f"{fraction:.3g} of the cell's volume verified in {spent[i]} boxes"
            if reasons[i]:
                reason += f"; {reasons[i]}"
            results.append(CellResult(status, v_lo, v_hi, int(spent[i]), reason))
        return results
