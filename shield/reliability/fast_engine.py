"""The reliability verifier's fast engine: affine-form closed-loop reach over a whole mission.

Rows are cells (initial boxes, B of them at once). Every control period of a row:

1. command: the policy network on the state's affine form (no observation noise: the Monte
   Carlo baseline runs the policy on the true state, see shield.reliability.docking), from
   step 1 on;
2. `substeps` validated integration steps of the shield's engine (shield.runtime: a priori
   Picard enclosure, second-order end state with an interval remainder, whole-step box).
   Within the period the remainders only become new generators appended after the others:
   the command's generators are the state's columns at the period's start, and compacting
   (which reorders columns) in between would break that correlation (unsound). The state is
   compacted to `max_generators` once, at the end of the period;
3. every integration step's box must be "safe" for the cage test
   (CageCollisionCheck.check_batch), each checked on its own (each encloses its own part of
   the period: tighter than their hull); otherwise the row stops unproven;
4. the end-of-period box is tested for docking (`box_docked`): when every state of it is
   docked the mission is over, as in the simulator (a docked vehicle is frozen there), so the
   row is finished and verified at that step.

A row that is safe at every step of the horizon without docking is verified too: the Monte
Carlo failure is cage contact within the horizon, and a timeout is not one (its docked step is
then -1, and `require_docking=True` makes such a row unproven instead).

This module drives fast_reach's per-step helpers itself (their interface is private to
shield.runtime; see the report of engineer REL2): fast_reach's public entry point always holds
a fixed command over step 1 and has no goal test, which a reliability cell needs.
Soundness is that of fast_reach (rounding through shield.reach.rounding) plus `box_docked`,
whose bounds are padded outward by DOCK_PAD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DOCK_PAD", "FastCellResult", "box_docked", "fast_verify_cells"]

# Outward pad [m, m/s] on every docking bound: covers float rounding (values of order 1, a
# handful of operations: < 1e-15) and the distance between the exact flow the engine encloses
# and the simulator's RK4 trajectory (order 1e-9 over a mission at the simulator's step).
DOCK_PAD = 1e-6
_TRIG_PAD = 1e-12
_NO_COMPACTION = 1 << 30  # a generator budget no form reaches


def _max_abs_cos(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Upper bound of |cos t| over [lo, hi]: 1 if a multiple of pi lies inside, else the
    larger endpoint value (|cos| has no interior maximum between multiples of pi)."""
    contains = np.floor(hi / math.pi) >= np.ceil(lo / math.pi)
    ends = np.maximum(np.abs(np.cos(lo)), np.abs(np.cos(hi))) + _TRIG_PAD
    return np.where(contains, 1.0, np.minimum(ends, 1.0))


def box_docked(lo: np.ndarray, hi: np.ndarray, cage: Any) -> np.ndarray:
    """bool (B,): every state of each box lo, hi (B, 8) is docked (shield.plant.is_docked).

    Docked: x - hx >= margin, x + hx < L, |y| + hy < W/2, |z| + c < H/2, |(u, v, w)| < v_max
    with hx = a |cos psi| + b |sin psi|, hy = a |sin psi| + b |cos psi|; each bound is taken
    at its worst state of the box and padded by DOCK_PAD.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    a, b, c = cage.body_half_extents
    cos_hi = _max_abs_cos(lo[:, 3], hi[:, 3])
    # |sin t| = |cos(t - pi/2)|
    sin_hi = _max_abs_cos(lo[:, 3] - math.pi / 2, hi[:, 3] - math.pi / 2)
    hx = a * cos_hi + b * sin_hi
    hy = a * sin_hi + b * cos_hi
    y_abs = np.maximum(np.abs(lo[:, 1]), np.abs(hi[:, 1]))
    z_abs = np.maximum(np.abs(lo[:, 2]), np.abs(hi[:, 2]))
    v_abs = np.maximum(np.abs(lo[:, 4:7]), np.abs(hi[:, 4:7]))
    speed = np.sqrt(np.sum(v_abs * v_abs, axis=1))
    pad = DOCK_PAD
    finite = np.all(np.isfinite(lo[:, :7]) & np.isfinite(hi[:, :7]), axis=1)
    return (
        finite
        & (lo[:, 0] - hx - pad >= cage.dock_margin_m)
        & (hi[:, 0] + hx + pad < cage.inner_length_m)
        & (y_abs + hy + pad < cage.inner_width_m / 2)
        & (z_abs + c + pad < cage.inner_height_m / 2)
        & (speed + pad < cage.dock_max_speed_m_s)
    )


@dataclass(frozen=True)
class _EngineParts:
    evaluator: Any
    network_controls: Any
    bounds: Any


def _engine_parts() -> _EngineParts:
    """fast_reach's helpers, in the split layout (fast_step / fast_controls) when present,
    else in the single-module one (engineer FAST is reorganising shield.runtime)."""
    from shield.runtime import fast_reach as fr

    try:
        from shield.runtime.fast_controls import network_controls
        from shield.runtime.fast_step import Evaluator, bounds
    except ImportError:
        return _EngineParts(fr._Evaluator, fr._network_controls, fr._bounds)
    return _EngineParts(Evaluator, network_controls, bounds)


@dataclass(frozen=True)
class FastCellResult:
    """verified (B,) bool; reasons per row ("" when verified); steps_done (B,): periods
    analysed; docked_step (B,): the period at whose end the whole box was docked (-1: never);
    end_lower/end_upper (B, steps, 8): the boxes at the sampling instants after steps
    1..steps (nan after a row stopped), only when asked for (record_boxes=True)."""

    verified: np.ndarray
    reasons: tuple[str, ...]
    steps_done: np.ndarray
    docked_step: np.ndarray
    end_lower: np.ndarray | None = None
    end_upper: np.ndarray | None = None


def fast_verify_cells(
    dynamics: Any,
    network: Any,
    cage_check: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    steps: int,
    period: float,
    settings: Any = None,
    max_width: float = math.inf,
    require_docking: bool = False,
    record_boxes: bool = False,
) -> FastCellResult:
    """Verify cells lo, hi (B, 8) over `steps` control periods of `period` [s].

    settings: shield.runtime.fast_reach.FastReachSettings (substeps, generators, mode).
    cage_check: has check_batch(lo (b, 8), hi (b, 8)) -> (b,) int codes, 0 = safe.
    max_width: a row whose end box is wider than this [state units] stops unproven.
    """
    from shield.runtime import fast_reach as fr

    parts = _engine_parts()
    settings = settings or fr.FastReachSettings()
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    batch, n = lo.shape
    cage = cage_check.cage
    c, g, r = fr._from_box(lo, hi)
    h = period / settings.substeps
    evaluator = parts.evaluator(dynamics)
    # integration order and remainder generators, where this version of the engine has them
    step_options = {
        key: getattr(settings, name)
        for key, name in (("order", "order"), ("keep", "remainder_generators"))
        if hasattr(settings, name)
    }
    reasons = [""] * batch
    verified = np.zeros(batch, dtype=bool)
    docked_step = np.full(batch, -1)
    done = np.zeros(batch, dtype=int)
    end_lower = np.full((batch, steps, n), np.nan) if record_boxes else None
    end_upper = np.full((batch, steps, n), np.nan) if record_boxes else None
    rows = np.arange(batch)
    trend = None
    for step in range(1, steps + 1):
        with np.errstate(all="ignore"):  # an overflowing row is unproven, not an error
            controls = parts.network_controls(network, c, g, r, None, settings)
            # one box per integration step: each encloses its own part of the period, so
            # checking them one by one is sound and much tighter than their hull
            sub_lo = np.empty((rows.size, settings.substeps, n))
            sub_hi = np.empty((rows.size, settings.substeps, n))
            ok_all = np.ones(rows.size, dtype=bool)
            for k in range(settings.substeps):
                end, b_lo, b_hi, ok, trend = fr._step(
                    evaluator,
                    c,
                    g,
                    r,
                    controls,
                    h,
                    settings.validation_tries,
                    trend,
                    **step_options,
                )
                # Within the period the commands' generators are the state's columns at its
                # start: compacting (which reorders columns) would break that correlation, so
                # the remainders only become new columns, appended after the others.
                c, g, r = fr._compact_and_symbolize(*end, _NO_COMPACTION)
                sub_lo[:, k], sub_hi[:, k] = b_lo, b_hi
                ok_all &= ok
            c, g, r = fr._compact_and_symbolize(c, g, r, settings.max_generators)
            end_lo, end_hi = parts.bounds(c, g, r)
        done[rows] = step
        width = end_hi - end_lo
        if end_lower is not None and end_upper is not None:
            end_lower[rows, step - 1], end_upper[rows, step - 1] = end_lo, end_hi
        finite = np.all(np.isfinite(sub_lo) & np.isfinite(sub_hi), axis=(1, 2)) & np.all(
            np.isfinite(width), axis=1
        )
        checkable = ok_all & finite & (np.max(width, axis=1) <= max_width)
        codes = np.ones(rows.size, dtype=int)
        if np.any(checkable):
            pieces = cage_check.check_batch(
                sub_lo[checkable].reshape(-1, n), sub_hi[checkable].reshape(-1, n)
            ).reshape(-1, settings.substeps)
            codes[checkable] = np.max(pieces, axis=1)  # safe only if every piece is safe
        safe = checkable & (codes == 0)
        # a safe period whose end box is wholly docked ends the mission there, verified
        arrived = np.zeros(rows.size, dtype=bool)
        if np.any(safe):
            arrived[safe] = box_docked(end_lo[safe], end_hi[safe], cage)
        for i in np.flatnonzero(~safe):
            b = rows[i]
            if not ok_all[i] or not finite[i]:
                reasons[b] = f"enclosure not validated at step {step}"
            elif not checkable[i]:
                reasons[b] = f"box wider than {max_width:g} at step {step}"
            else:
                reasons[b] = f"cage clearance not proven at step {step}"
        verified[rows[arrived]] = True
        docked_step[rows[arrived]] = step
        keep = safe & ~arrived
        if not np.any(keep):
            rows = rows[:0]
            break
        if not np.all(keep):
            rows = rows[keep]
            c, g, r = c[keep], g[keep], r[keep]
            trend = (trend[0][:, keep], trend[1][:, keep])
    # rows still flying at the horizon: safe at every step, never docked
    for b in rows:
        if require_docking:
            reasons[b] = f"not docked within {steps} steps"
        else:
            verified[b] = True
    return FastCellResult(verified, tuple(reasons), done, docked_step, end_lower, end_upper)
