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

__all__ = ["AgedInterval", "age_forms", "age_held", "age_interval", "age_intervals"]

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
    """Boxes (B, k) as forms of B rows: mid + rad_i eps_(first + i) (layout of fast_step:
    c (k, B), g (k, B, width), r (k, B))."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    rows, k = lo.shape
    g = np.zeros((k, rows, width))
    g[np.arange(k), :, first + np.arange(k)] = rad.T
    return mid.T.copy(), g, np.zeros((k, rows))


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
    aged = age_intervals(
        dynamics,
        np.asarray(lo, dtype=float)[None],
        np.asarray(hi, dtype=float)[None],
        np.array([float(age)]),
        np.asarray(command_lo, dtype=float)[None],
        np.asarray(command_hi, dtype=float)[None],
    )
    return aged[0]


def age_intervals(
    dynamics: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    ages: np.ndarray,
    command_lo: np.ndarray,
    command_hi: np.ndarray,
) -> list[AgedInterval | None]:
    """age_interval for B boxes at once: lo, hi (B, n), ages (B,) [s], command boxes (B, m);
    one entry per row, None where no enclosure is proven."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    ages = np.asarray(ages, dtype=float)
    rows, n = lo.shape
    out: list[AgedInterval | None] = [None] * rows
    moving = np.flatnonzero(ages > 0.0)
    for b in np.flatnonzero(ages <= 0.0):
        out[b] = AgedInterval(lo[b], hi[b], lo[b], hi[b])
    if moving.size == 0:
        return out
    command_lo = np.asarray(command_lo, dtype=float)[moving]
    command_hi = np.asarray(command_hi, dtype=float)[moving]
    lo, hi, ages = lo[moving], hi[moving], ages[moving]
    m = command_lo.shape[1]
    evaluator = fast_step.Evaluator(dynamics)
    x = _box_forms(lo, hi, 0, n + m)
    u = _box_forms(command_lo, command_hi, n, n + m)
    end, window_lo, window_hi, proven = age_forms(evaluator, x, u, ages)
    end_lo, end_hi = fast_step.bounds(*end)
    # both enclose the end state: keep their intersection
    end_lo, end_hi = np.maximum(end_lo, window_lo), np.minimum(end_hi, window_hi)
    for b in np.flatnonzero(proven):
        out[moving[b]] = AgedInterval(end_lo[:, b], end_hi[:, b], window_lo[:, b],
                                      window_hi[:, b])  # fmt: skip
    return out


def age_forms(
    evaluator: fast_step.Evaluator, x: fast_step.Forms, u: fast_step.Forms, ages: np.ndarray
) -> tuple[fast_step.Forms, np.ndarray, np.ndarray, np.ndarray]:
    """The any-switching enclosure (module docstring) on affine forms of B rows.

    x (n states) and u (m commands): forms in fast_step's layout (c (k, B), g (k, B, W),
    r (k, B)) over the same W generators; u encloses every command that may act (a row's
    generators of u must be its own: they stand for a command varying in time, so the end
    form's dependence on them is read as "some value in [-1, 1]", which holds because the
    mean over time of f(x(s), u(s)) lies in the convex set the form spans for fixed x0).
    ages (B,) [s], > 0. Returns (end forms x(T) = x0 + T f(P, U), window lo, hi (n, B):
    every state over [0, T] (P), proven (B,)); rows not proven hold meaningless values.
    """
    n = x[0].shape[0]
    ages = np.asarray(ages, dtype=float)
    f_lo, f_hi = fast_step.bounds(*evaluator.plain.stacked(*fast_step.cat(x, u)))
    age_column = np.broadcast_to(ages, (n, ages.size))
    pending = np.ones(ages.size, dtype=bool)
    proven_all = np.zeros(ages.size, dtype=bool)
    end_c, end_g, end_r = (np.zeros_like(x[0]), np.zeros((n, ages.size, x[1].shape[-1])),
                           np.zeros_like(x[0]))  # fmt: skip
    window_lo, window_hi = np.full((n, ages.size), -np.inf), np.full((n, ages.size), np.inf)
    with np.errstate(all="ignore"):  # an overflowing guess is simply not proven
        for _ in range(TRIES):
            slack = WIDEN * (f_hi - f_lo) + 1e-9 * (1.0 + np.abs(f_lo) + np.abs(f_hi))
            guess_lo, guess_hi = f_lo - slack, f_hi + slack
            # P = X0 + [0, T] F
            offset_lo = np.minimum(0.0, rounding.mul_down(age_column, guess_lo))
            offset_hi = np.maximum(0.0, rounding.mul_up(age_column, guess_hi))
            enclosure = fast_step.plus_interval(x, offset_lo, offset_hi)
            image = evaluator.plain.stacked(*fast_step.cat(enclosure, u))
            image_lo, image_hi = fast_step.bounds(*image)
            finite = np.all(np.isfinite(image_lo) & np.isfinite(image_hi), axis=0)
            proven = pending & finite & np.all((image_lo >= guess_lo) & (image_hi <= guess_hi),
                                               axis=0)  # fmt: skip
            if np.any(proven):
                end = fast_step.added(x, fast_step.scaled(image, np.array(age_column)))
                e_lo, e_hi = fast_step.bounds(*enclosure)
                end_c[:, proven], end_g[:, proven], end_r[:, proven] = (
                    end[0][:, proven], end[1][:, proven], end[2][:, proven])  # fmt: skip
                window_lo[:, proven], window_hi[:, proven] = e_lo[:, proven], e_hi[:, proven]
                proven_all |= proven
            pending &= ~proven & finite
            if not np.any(pending):
                break
            # epsilon inflation: the next guess is the image itself, widened (a contraction
            # for short ages; the hull with the old guess would feed its own growth)
            f_lo = np.where(pending, image_lo, f_lo)
            f_hi = np.where(pending, image_hi, f_hi)
    return (end_c, end_g, end_r), window_lo, window_hi, proven_all


HELD_ORDER = 3  # fast_step's order-3 validated step: within ~1 % of simulated widths at 0.09 s


def age_held(
    dynamics: Any, lo: np.ndarray, hi: np.ndarray, age: float, command: np.ndarray
) -> AgedInterval | None:
    """Like age_interval for ONE command held exactly over `age` [s]: fast_step's validated
    Taylor step (its a-priori enclosure and integral remainder; much tighter than the
    any-switching bound, which needs it for time-varying commands); None when not proven."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if age <= 0.0:
        return AgedInterval(lo, hi, lo, hi)
    n = lo.shape[0]
    command = np.asarray(command, dtype=float)
    evaluator = fast_step.Evaluator(dynamics)
    x = _box_forms(lo[None], hi[None], 0, n)
    u = (command[:, None].copy(), np.zeros((command.size, 1, n)), np.zeros((command.size, 1)))
    with np.errstate(all="ignore"):
        end, box_lo, box_hi, ok, _ = fast_step.integrate_step(
            evaluator, x, u, float(age), TRIES, None, HELD_ORDER, n
        )
        end_lo, end_hi = fast_step.bounds(*end)
    if not (ok[0] and np.all(np.isfinite(box_lo)) and np.all(np.isfinite(box_hi))):
        return None
    return AgedInterval(end_lo[:, 0], end_hi[:, 0], box_lo[:, 0], box_hi[:, 0])
