"""Ageing a state interval: where the vehicle can be `age` seconds after it was in a box.

The shield decides at `now` from an estimate stamped earlier, and its command takes effect
at some unknown moment up to the actuation latency L after `now` (compute, bus, driver,
autopilot); until then the commands sent before act. So the verification starts from the
state at now + L, and the whole window from the estimate's stamp to now + L must be clear
of the cage. Both come from one a-priori enclosure that holds for ANY command u(t) in a box
U (piecewise continuous, switching at unknown times):

    if P = X0 + [0, T] F and f(P, U) lies in F, every solution from X0 stays in P over
    [0, T] (Picard; the same argument as fast_step's step 2, for time-varying u), and
        x(T) = x0 + int_0^T f(x(s), u(s)) ds  in  x0 + T f(P, U)
    where f(P, U) is evaluated on affine forms in the box's own symbols, so the end box keeps
    the correlation between x0 and the drift (much tighter than P itself).

Everything is outward rounded (shield.reach.rounding through the fast_step helpers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.runtime import fast_step

__all__ = ["AgedInterval", "age_interval"]

WIDEN = 0.1  # every guess F: the last image widened by 10 % (plus a tiny absolute epsilon)
TRIES = 8


@dataclass(frozen=True)
class AgedInterval:
    """end_lo/end_hi (n,): the state at the end of the age; window_lo/window_hi (n,): every
    state over the whole age (the a-priori enclosure P)."""

    end_lo: np.ndarray
    end_hi: np.ndarray
    window_lo: np.ndarray
    window_hi: np.ndarray


def _box_forms(lo: np.ndarray, hi: np.ndarray, first: int, width: int) -> fast_step.Forms:
    """A box (k,) as forms of one row: mid + rad_i eps_(first + i) (layout of fast_step)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    k = lo.shape[0]
    g = np.zeros((k, 1, width))
    g[np.arange(k), 0, first + np.arange(k)] = rad
    return mid[:, None], g, np.zeros((k, 1))


def age_interval(
    dynamics: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    age: float,
    command_lo: np.ndarray,
    command_hi: np.ndarray,
) -> AgedInterval | None:
    """Enclose the state `age` seconds [s] after it was in [lo, hi] (n,), for any commands
    in [command_lo, command_hi] (m,) acting meanwhile; None when no enclosure is proven
    (the age is too long for the speeds)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if age <= 0.0:
        return AgedInterval(lo, hi, lo, hi)
    n, m = lo.shape[0], np.asarray(command_lo).shape[0]
    evaluator = fast_step.Evaluator(dynamics)
    x = _box_forms(lo, hi, 0, n + m)
    u = _box_forms(np.asarray(command_lo, float), np.asarray(command_hi, float), n, n + m)
    f_lo, f_hi = (b[:, 0] for b in fast_step.bounds(*evaluator.plain.stacked(*fast_step.cat(x, u))))
    with np.errstate(all="ignore"):  # an overflowing guess is simply not proven
        for _ in range(TRIES):
            slack = WIDEN * (f_hi - f_lo) + 1e-9 * (1.0 + np.abs(f_lo) + np.abs(f_hi))
            guess_lo, guess_hi = f_lo - slack, f_hi + slack
            # P = X0 + [0, T] F
            offset_lo = np.minimum(0.0, rounding.mul_down(age, guess_lo))
            offset_hi = np.maximum(0.0, rounding.mul_up(age, guess_hi))
            enclosure = fast_step.plus_interval(x, offset_lo[:, None], offset_hi[:, None])
            image = evaluator.plain.stacked(*fast_step.cat(enclosure, u))
            image_lo, image_hi = (b[:, 0] for b in fast_step.bounds(*image))
            if not (np.all(np.isfinite(image_lo)) and np.all(np.isfinite(image_hi))):
                return None
            if np.all(image_lo >= guess_lo) and np.all(image_hi <= guess_hi):
                end = fast_step.added(x, fast_step.scaled(image, float(age)))
                end_lo, end_hi = fast_step.bounds(*end)
                window_lo, window_hi = fast_step.bounds(*enclosure)
                # both enclose the end state: keep their intersection
                end_lo, end_hi = np.maximum(end_lo, window_lo), np.minimum(end_hi, window_hi)
                return AgedInterval(end_lo[:, 0], end_hi[:, 0], window_lo[:, 0], window_hi[:, 0])
            # epsilon inflation: the next guess is the image itself, widened (a contraction
            # for short ages; the hull with the old guess would feed its own growth)
            f_lo, f_hi = image_lo, image_hi
    return None
