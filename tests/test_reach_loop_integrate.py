"""Validated integrator: enclosures contain the exact flow (closed forms), stay tight, and
refuse (IntegrationError) rather than guess when the remainder cannot be validated."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from shield.reach import TaylorModel
from shield.reach.closed_loop import initial_models
from shield.reach.integrate import (
    IntegrationError,
    IntegrationSettings,
    discrete_step,
    integrate_period,
)
from shield.reach.symbols import compact_symbols, symbolize_remainder

RNG = np.random.default_rng(7)
SLACK = 1e-12  # the enclosures are sound in exact arithmetic; closed forms use libm


def compact(tm, control):
    tm, control = compact_symbols(tm, 2, control)
    return symbolize_remainder(tm, control.n_symbols), control


def no_control(x):
    return TaylorModel.constant(np.zeros(x.shape[:-1] + (1,)), x.basis, 0)


def samples(lo: np.ndarray, hi: np.ndarray, n: int = 300) -> np.ndarray:
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(lo.size, -1).T
    return np.concatenate([corners, lo + RNG.uniform(0, 1, (n, lo.size)) * (hi - lo)])


def run_periods(rhs, lo, hi, period, periods, order=5, substeps=4):
    """Yield (t_start, end box, [(t0, h, lo, hi) per sub-step]) for each period."""
    x = initial_models(lo[None], hi[None], order)
    t = 0.0
    for _ in range(periods):
        flow = integrate_period(
            rhs, x, no_control(x), period, IntegrationSettings(substeps=substeps), compact
        )
        pieces, t_piece = [], t
        for piece in flow.substeps:
            pieces.append((t_piece, piece.duration, piece.lo[0], piece.hi[0]))
            t_piece += piece.duration
        x = flow.end
        from shield.reach import bound

        end_lo, end_hi = bound(x)
        t += period
        yield t, end_lo[0], end_hi[0], pieces


def check_inside(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, what: str) -> None:
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)), what
    below = points < lo - SLACK
    above = points > hi + SLACK
    assert not np.any(below | above), f"{what}: {points[np.any(below | above, axis=1)][:3]}"


def rotation(x0: np.ndarray, t: float) -> np.ndarray:
    # x' = y, y' = -x: x(t) = x0 cos t + y0 sin t, y(t) = -x0 sin t + y0 cos t
    c, s = np.cos(t), np.sin(t)
    return np.stack([x0[:, 0] * c + x0[:, 1] * s, -x0[:, 0] * s + x0[:, 1] * c], axis=1)


def test_harmonic_oscillator_contains_exact_flow_and_is_tight() -> None:
    lo, hi = np.array([0.9, -0.1]), np.array([1.1, 0.1])
    points = samples(lo, hi)
    for t, end_lo, end_hi, pieces in run_periods(lambda s, c, ops: [s[1], -s[0]], lo, hi, 0.5, 12):
        exact = rotation(points, t)
        check_inside(exact, end_lo, end_hi, f"end box at t={t}")
        # tight: the true bounding box of the rotated box (its corners are extremes)
        true_width = np.ptp(rotation(points[:4], t), axis=0)
        assert np.all(end_hi - end_lo <= 1.02 * true_width + 1e-9), (t, end_hi - end_lo)
        for t0, h, p_lo, p_hi in pieces:
            for fraction in (0.0, 0.3, 0.77, 1.0):
                check_inside(rotation(points, t0 + fraction * h), p_lo, p_hi, f"t={t0}+{fraction}h")


def test_quadratic_decay_contains_exact_flow() -> None:
    lo, hi = np.array([0.8]), np.array([1.2])
    points = samples(lo, hi)

    def exact(x0: np.ndarray, t: float) -> np.ndarray:
        # x' = -x^2: x(t) = x0 / (1 + x0 t)
        return x0 / (1.0 + x0 * t)

    for t, end_lo, end_hi, pieces in run_periods(
        lambda s, c, ops: [-ops.power(s[0], 2)], lo, hi, 0.4, 8
    ):
        check_inside(exact(points, t), end_lo, end_hi, f"end t={t}")
        true_width = float(np.ptp(exact(points[:2], t)))
        assert end_hi[0] - end_lo[0] <= 1.1 * true_width, (t, end_hi - end_lo, true_width)
        for t0, h, p_lo, p_hi in pieces:
            for fraction in (0.0, 0.5, 1.0):
                check_inside(exact(points, t0 + fraction * h), p_lo, p_hi, f"piece t={t0}")


def test_blow_up_is_refused_not_guessed() -> None:
    # x' = x^2 from x0 = 1 blows up at t = 1: no enclosure of [0, 2] exists.
    x = initial_models(np.array([[1.0]]), np.array([[1.0]]), 4)
    with pytest.raises(IntegrationError, match="not validated"):
        integrate_period(
            lambda s, c, ops: [ops.power(s[0], 2)],
            x,
            no_control(x),
            2.0,
            IntegrationSettings(substeps=1, max_halvings=3),
        )


def test_stiff_decay_halves_the_substep_and_stays_sound() -> None:
    lo, hi = np.array([0.9]), np.array([1.1])
    points = samples(lo, hi)
    for t, end_lo, end_hi, pieces in run_periods(
        lambda s, c, ops: [s[0] * -30.0], lo, hi, 0.5, 2, order=4, substeps=1
    ):
        assert len(pieces) > 1  # the single 0.5 s step could not be validated
        check_inside(points * np.exp(-30.0 * t), end_lo, end_hi, f"t={t}")


def test_discrete_step_matches_map() -> None:
    lo, hi = np.array([[0.0, 1.0]]), np.array([[0.5, 2.0]])
    x = initial_models(lo, hi, 3)
    u = TaylorModel.constant(np.array([[0.25]]), x.basis, 0)
    out = discrete_step(lambda s, c, ops: [s[0] * 0.5 + s[1] * c[0], s[0] * s[1]], x, u)
    from shield.reach import bound

    out_lo, out_hi = bound(out)
    pts = samples(lo[0], hi[0])
    mapped = np.stack([0.5 * pts[:, 0] + 0.25 * pts[:, 1], pts[:, 0] * pts[:, 1]], axis=1)
    check_inside(mapped, out_lo[0], out_hi[0], "discrete map")
    # the linear component is exact; the bilinear one is bounded term by term
    assert np.isclose(out_lo[0, 0], mapped[:, 0].min(), atol=1e-9)
    assert np.isclose(out_hi[0, 0], mapped[:, 0].max(), atol=1e-9)
    assert out_hi[0, 1] - out_lo[0, 1] <= 1.3 * np.ptp(mapped[:, 1])


@settings(max_examples=25, deadline=None)
@given(
    a=st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4),
    b=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
    centre=st.lists(st.floats(-2.0, 2.0), min_size=2, max_size=2),
    radius=st.lists(st.floats(0.0, 0.5), min_size=2, max_size=2),
    u=st.floats(-1.0, 1.0),
)
def test_random_linear_systems_contain_exact_flow(a, b, centre, radius, u) -> None:
    A, B = np.array(a).reshape(2, 2), np.array(b)
    lo, hi = np.array(centre) - radius, np.array(centre) + radius
    x = initial_models(lo[None], hi[None], 4)
    control = TaylorModel.constant(np.array([[u]]), x.basis, 0)

    def rhs(s, c, ops):
        # x' = A x + B u
        return [
            s[0] * A[0, 0] + s[1] * A[0, 1] + c[0] * B[0],
            s[0] * A[1, 0] + s[1] * A[1, 1] + c[0] * B[1],
        ]

    period = 0.5
    flow = integrate_period(rhs, x, control, period, IntegrationSettings(substeps=2), compact)
    from shield.reach import bound

    end_lo, end_hi = bound(flow.end)
    points = samples(lo, hi, 60)

    def exact(t: float) -> np.ndarray:
        # augmented matrix exponential: [x; 1]' = [[A, B u], [0, 0]] [x; 1]
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2] = A, B * u
        E = expm(M * t)
        return points @ E[:2, :2].T + E[:2, 2]

    check_inside(exact(period), end_lo[0], end_hi[0], "end box")
    start = 0.0
    for piece in flow.substeps:
        for fraction in (0.0, 0.5, 1.0):
            check_inside(
                exact(start + fraction * piece.duration), piece.lo[0], piece.hi[0], "piece"
            )
        start += piece.duration
    width = np.ptp(exact(period)[:4], axis=0)
    # time truncation (order 4, h = 0.25 s) costs about (|A| h)^5 / 5! e^(|A| T) |x| per
    # sub-step (|A| the max-row-sum norm: up to 3 here, where the flow grows like e^(3 t))
    norm, h = np.abs(A).sum(axis=1).max(), period / 2
    truncation = 2 * (norm * h) ** 5 / 120 * np.exp(norm * period)
    slack = (1e-3 + truncation) * (1.0 + np.abs(end_hi[0]))
    assert np.all(end_hi[0] - end_lo[0] <= 1.05 * width + slack)
