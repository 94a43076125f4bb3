"""Refinement by splitting the initial set when the verdict is unknown.

Rounds of `reach_batch`: every box still unknown is bisected along its widest dimension
(relative to the initial box's widths) and the halves are verified together in the next
round, until every leaf is verified or the budget (total boxes analysed) would be exceeded.
The counterexample search runs once, on the whole initial box, when the result is not
verified.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from shield.reach.closed_loop import ClosedLoopProblem, ReachSettings, reach_batch
from shield.reach.simulate import search_counterexample
from shield.reach.verdict import Unknown, Verdict, Verified, Violated

__all__ = ["SplitResult", "reach_with_splitting", "split_widest"]


@dataclass(frozen=True)
class SplitResult:
    """Verdict over the whole initial box, per-step hulls of the leaves' boxes.

    lower, upper: (K+1, n) hull over the final partition of the sampling-instant boxes
    (K = the fewest steps any leaf completed). leaves_lo/hi: (L, n) the final partition;
    leaf_verified: (L,) bool. boxes_analysed counts every reach_batch box.
    """

    verdict: Verdict
    lower: np.ndarray
    upper: np.ndarray
    leaves_lo: np.ndarray
    leaves_hi: np.ndarray
    leaf_verified: np.ndarray
    boxes_analysed: int
    seconds: float


def split_widest(
    lo: np.ndarray, hi: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bisect boxes (B, n) along their widest dimension relative to `scale` (n,).

    Returns (2B, n) boxes: the lower halves, then the upper halves.
    """
    relative = np.where(scale > 0, (hi - lo) / np.where(scale > 0, scale, 1.0), -1.0)
    dim = np.argmax(relative, axis=1)
    rows = np.arange(lo.shape[0])
    mid = 0.5 * (lo[rows, dim] + hi[rows, dim])
    lower_hi = hi.copy()
    lower_hi[rows, dim] = mid
    upper_lo = lo.copy()
    upper_lo[rows, dim] = mid
    return np.concatenate([lo, upper_lo]), np.concatenate([lower_hi, hi])


def reach_with_splitting(
    problem: ClosedLoopProblem, settings: ReachSettings, budget: int
) -> SplitResult:
    """Verify `problem`, splitting unknown boxes within `budget` boxes analysed in total."""
    started = time.perf_counter()
    quiet = replace(settings, search="never")
    scale = problem.initial_hi - problem.initial_lo
    pending_lo, pending_hi = problem.initial_lo[None].copy(), problem.initial_hi[None].copy()
    leaves_lo, leaves_hi, verified, lowers, uppers = [], [], [], [], []
    analysed = 0
    first_reason = ""
    while pending_lo.shape[0]:
        batch = reach_batch(problem, pending_lo, pending_hi, quiet)
        analysed += pending_lo.shape[0]
        unknown = np.array([not isinstance(v, Verified) for v in batch.verdicts])
        if not first_reason and np.any(unknown):
            first_reason = str(batch.verdicts[int(np.argmax(unknown))].reason)
        can_split = np.any(scale > 0) and analysed + 2 * int(unknown.sum()) <= budget + 1
        keep = ~unknown if can_split else np.ones_like(unknown)
        for b in np.nonzero(keep)[0]:
            leaves_lo.append(pending_lo[b])
            leaves_hi.append(pending_hi[b])
            verified.append(not unknown[b])
            lowers.append(batch.lower[b])
            uppers.append(batch.upper[b])
        if not can_split or not np.any(unknown):
            break
        pending_lo, pending_hi = split_widest(pending_lo[unknown], pending_hi[unknown], scale)
    steps = min(low.shape[0] for low in lowers)
    lower = np.min([low[:steps] for low in lowers], axis=0)
    upper = np.max([up[:steps] for up in uppers], axis=0)
    verified_arr = np.array(verified)
    verdict: Verdict
    if np.all(verified_arr):
        verdict = Verified()
    else:
        verdict = Unknown(
            f"{int((~verified_arr).sum())} of {verified_arr.size} sub-boxes unproven "
            f"({analysed} analysed, budget {budget}); first: {first_reason}"
        )
        if settings.search != "never":
            example = search_counterexample(
                problem, problem.initial_lo, problem.initial_hi, settings.search_samples,
                settings.seed,
            )  # fmt: skip
            if example is not None:
                verdict = Violated(example)
    return SplitResult(
        verdict=verdict,
        lower=lower,
        upper=upper,
        leaves_lo=np.array(leaves_lo),
        leaves_hi=np.array(leaves_hi),
        leaf_verified=verified_arr,
        boxes_analysed=analysed,
        seconds=time.perf_counter() - started,
    )
