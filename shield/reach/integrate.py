"""Validated Taylor-model integration of x' = f(x, u) over one control period (u held).

Method (Flow*-style, Chen, Abraham and Sankaranarayanan, CAV 2013): time becomes one more
Taylor-model variable s in [-1, 1], appended after the initial-set variables, with
t = h (s + 1) / 2 over a sub-step of length h. The Picard operator

    P(x)(t) = x0 + integral_0^t f(x(tau), u) dtau

is applied to Taylor models: a candidate polynomial p(z, s) (plus symbols) comes from k
Picard iterations without remainders; then a remainder interval J is PROVEN to enclose the
flow by checking P(p + J) is contained in p + J (Schauder: P maps that closed convex set of
functions into itself, so the unique solution lies in it); if not, J is inflated and the
check repeated, and if that keeps failing the sub-step is halved. The result of a sub-step is

- the flowpipe p + J over (z, s): encloses x(t) for every t of the sub-step, and
- the end state x(h) = x0 + (h/2) integral_{-1}^{1} f(flowpipe) ds over z only.

Symbols (the symbolic remainder, contract section 2) stay symbols: integral_0^t c.eps =
t c.eps; at the end of a sub-step that is exactly h c.eps, inside it the part
(h/2) s c.eps, non-linear in (s, eps), is bounded into the flowpipe's remainder.

Sub-step counts are powers of two so that the sub-steps add up to the period exactly in
floating point (period / 2^j is exact). All rounding goes through shield.reach.rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from shield.reach import rounding

__all__ = [
    "IntegrationError",
    "IntegrationSettings",
    "PeriodFlow",
    "SubStep",
    "discrete_step",
    "integrate_period",
]


class IntegrationError(RuntimeError):
    """The remainder could not be validated even with the smallest allowed sub-step."""


@dataclass(frozen=True)
class IntegrationSettings:
    """Settings of the validated integrator.

    substeps: initial sub-steps per control period (a power of two).
    max_halvings: how often a sub-step may be halved when validation fails.
    picard_iterations: iterations for the candidate polynomial (None: the Taylor order).
    validation_tries: remainder inflations before the sub-step is halved.
    inflation: factor applied to the estimated remainder for the first validation try.
    refinements: extra Picard applications after validation (each tightens J), skipped when
    the remainder is below refine_ratio of the box's total width (0: always refine).
    symbolize_substeps: turn the end-of-sub-step remainder into symbols (then compact).
    adaptive: halve the next sub-step when a flowpipe's remainder exceeds ratio_high of its
    box width, double it (up to the period) when below ratio_low.
    """

    substeps: int = 4
    max_halvings: int = 5
    picard_iterations: int | None = None
    validation_tries: int = 6
    inflation: float = 1.5
    refinements: int = 1
    symbolize_substeps: bool = True
    adaptive: bool = False
    refine_ratio: float = 1e-4
    ratio_high: float = 3e-3
    ratio_low: float = 3e-5

    def __post_init__(self) -> None:
        if self.substeps < 1 or self.substeps & (self.substeps - 1):
            raise ValueError(f"substeps must be a power of two >= 1, got {self.substeps}")
        if self.inflation < 1.0:
            raise ValueError(f"inflation must be >= 1, got {self.inflation}")


@dataclass(frozen=True)
class SubStep:
    """One validated sub-step: the flowpipe (*batch, n) over (z, s) and its box (*batch, n)."""

    flowpipe: Any
    lo: np.ndarray
    hi: np.ndarray
    duration: float


@dataclass(frozen=True)
class PeriodFlow:
    """The end state (*batch, n) over z, the sub-steps covering the period, and the
    sub-step count (per period) the adaptive control suggests for the next period."""

    end: Any
    substeps: tuple[SubStep, ...]
    next_substeps: int = 1


# ------------------------------------------------------------------ basis tables (cached)


@dataclass(frozen=True)
class _TimeTables:
    """Linear maps between basis(n, k) (initial variables) and basis(n + 1, k) (plus time)."""

    embed: np.ndarray  # (M_n,) index in the time basis of each monomial of basis(n, k)
    primitive: np.ndarray  # (M_t, M_t): coeffs @ primitive = integral_{-1}^{s} (no h/2)
    truncated_weight: np.ndarray  # (M_t,) 1/(j+1) where the primitive leaves the basis
    full: np.ndarray  # (M_t, M_n): coeffs @ full = integral_{-1}^{1} ... ds / 2 (no h)
    terms: int  # most terms summed into one result coefficient


@lru_cache(maxsize=64)
def _time_tables(n_vars: int, order: int) -> _TimeTables:
    from shield.reach.basis import MonomialBasis

    space = MonomialBasis.get(n_vars, order)
    timed = MonomialBasis.get(n_vars + 1, order)
    index_of = timed.index_of
    space_index = space.index_of
    embed = np.array([index_of[tuple(e) + (0,)] for e in space.index_of], dtype=np.intp)
    m_t = timed.size
    primitive = np.zeros((m_t, m_t))
    truncated = np.zeros(m_t)
    full = np.zeros((m_t, space.size))
    for i, exponents in enumerate(timed.exponents):
        e = tuple(int(v) for v in exponents)
        j = e[-1]
        # integral_{-1}^{s} sigma^j d sigma = (s^{j+1} - (-1)^{j+1}) / (j + 1)
        if sum(e) + 1 <= order:
            primitive[i, index_of[e[:-1] + (j + 1,)]] += 1.0 / (j + 1)
        else:
            truncated[i] = 1.0 / (j + 1)
        primitive[i, index_of[e[:-1] + (0,)]] += (-1.0) ** j / (j + 1)
        # (1/2) integral_{-1}^{1} sigma^j d sigma = 1 / (j + 1) for even j, else 0
        if j % 2 == 0:
            full[i, space_index[e[:-1]]] = 1.0 / (j + 1)
    return _TimeTables(embed, primitive, truncated, full, order + 2)


# ------------------------------------------------------------------ model helpers


def _tm_class() -> Any:
    from shield.reach.taylor_model import TaylorModel

    return TaylorModel


def embed_time(tm: Any) -> Any:
    """The same models over basis(n + 1, k): time (the last variable) does not appear."""
    from shield.reach.basis import MonomialBasis

    tables = _time_tables(tm.basis.n_vars, tm.basis.order)
    timed = MonomialBasis.get(tm.basis.n_vars + 1, tm.basis.order)
    n_coeffs = timed.prefix_size(tm.degree)
    data = np.zeros(tm.shape + (n_coeffs + tm.n_symbols,))
    data[..., tables.embed[: tm.n_coeffs]] = tm.coeffs
    data[..., n_coeffs:] = tm.symbols
    return _tm_class()._unsafe(data, n_coeffs, tm.rem_lo.copy(), tm.rem_hi.copy(), timed, tm.degree)


def with_remainder(tm: Any, rem_lo: np.ndarray, rem_hi: np.ndarray) -> Any:
    """The same polynomial and symbols with another remainder."""
    return _tm_class()._unsafe(tm.data, tm.n_coeffs, rem_lo, rem_hi, tm.basis, tm.degree)


def _zero_remainder(tm: Any) -> Any:
    zeros = np.zeros(tm.shape)
    return with_remainder(tm, zeros, zeros.copy())


def _symbol_part(tm: Any, factor: float) -> tuple[np.ndarray, np.ndarray]:
    """(factor * symbols, bound of its rounding error per model)."""
    scaled = tm.symbols * factor
    if scaled.shape[-1] == 0:
        return scaled, np.zeros(tm.shape)
    return scaled, rounding.single_op_error(np.abs(scaled).sum(axis=-1), scaled.shape[-1])


def time_primitive(tm: Any, h: float) -> Any:
    """integral_0^t tm dtau with t = h (s + 1) / 2, as a model over the same time basis.

    Terms that leave the basis order are bounded into the remainder; so is the part
    (h/2) s c.eps of the symbols' integral (t c.eps = (h/2) c.eps + (h/2) s c.eps).
    """
    tables = _time_tables(tm.basis.n_vars - 1, tm.basis.order)
    coeffs = tm.full_coeffs()
    half = 0.5 * h
    weights = tables.primitive * half
    magnitude = np.abs(coeffs)
    new_coeffs = coeffs @ weights
    # coefficient rounding: dot products of <= order+1 products, weights rounded twice
    error = rounding.accumulated_error(
        (magnitude @ np.abs(weights)).sum(axis=-1), tables.terms + 2, coeffs.shape[-1]
    )
    truncated = rounding.inflate_nonneg(
        magnitude @ (tables.truncated_weight * half), coeffs.shape[-1] + 3
    )
    symbols, symbol_error = _symbol_part(tm, half)
    symbol_spread = rounding.abs_sum_up(symbols) if symbols.shape[-1] else np.zeros(tm.shape)
    spread = rounding.sum_up(error, truncated, symbol_error, symbol_spread)
    rem_lo = rounding.down(rounding.mul_down(h, tm.rem_lo) - spread)
    rem_hi = rounding.up(rounding.mul_up(h, tm.rem_hi) + spread)
    data = np.concatenate([new_coeffs, symbols], axis=-1)
    return _tm_class()._unsafe(data, tm.basis.size, rem_lo, rem_hi, tm.basis, tm.basis.order)


def time_integral_full(tm: Any, h: float) -> Any:
    """integral_0^h tm dtau over the whole sub-step, as a model over basis(n, k) (no time)."""
    from shield.reach.basis import MonomialBasis

    n = tm.basis.n_vars - 1
    tables = _time_tables(n, tm.basis.order)
    space = MonomialBasis.get(n, tm.basis.order)
    coeffs = tm.full_coeffs()
    weights = tables.full * h
    new_coeffs = coeffs @ weights
    error = rounding.accumulated_error(
        (np.abs(coeffs) @ np.abs(weights)).sum(axis=-1), tables.terms + 2, coeffs.shape[-1]
    )
    symbols, symbol_error = _symbol_part(tm, h)
    spread = rounding.sum_up(error, symbol_error)
    rem_lo = rounding.down(rounding.mul_down(h, tm.rem_lo) - spread)
    rem_hi = rounding.up(rounding.mul_up(h, tm.rem_hi) + spread)
    data = np.concatenate([new_coeffs, symbols], axis=-1)
    return _tm_class()._unsafe(data, space.size, rem_lo, rem_hi, space, space.order)


# ------------------------------------------------------------------ dynamics on models

Rhs = Callable[[Sequence[Any], Sequence[Any], Any], list]


def _tm_ops() -> Any:
    from shield.reach import TM_OPS

    return TM_OPS


def _evaluate_rhs(rhs: Rhs, x: Any, u: Any) -> Any:
    """f(x, u) on models x (*batch, n) and u (*batch, m) -> models (*batch, n)."""
    from shield.reach.taylor_model import TaylorModel, stack

    n = x.shape[-1]
    values = rhs([x[..., i] for i in range(n)], [u[..., j] for j in range(u.shape[-1])], _tm_ops())
    models = []
    for value in values:
        if isinstance(value, TaylorModel):
            models.append(value)
        else:
            constant = np.broadcast_to(np.asarray(value, dtype=np.float64), x.shape[:-1])
            models.append(TaylorModel.constant(constant, x.basis, 0))
    return stack(models, axis=-1)


def discrete_step(rhs: Rhs, x: Any, u: Any) -> Any:
    """x_{k+1} = f(x_k, u_k) on models."""
    return _evaluate_rhs(rhs, x, u)


def _contained(inner_lo, inner_hi, outer_lo, outer_hi) -> np.ndarray:
    """(*rows) per box (all models of a row): [inner] is inside [outer]."""
    ok = (inner_lo >= outer_lo) & (inner_hi <= outer_hi)
    return np.all(ok, axis=-1)


def _substep(
    rhs: Rhs,
    x0: Any,
    u: Any,
    h: float,
    order: int,
    settings: IntegrationSettings,
) -> tuple[SubStep, Any] | None:
    """One validated sub-step from x0 (over z) with u (over z); None if not validated."""
    from shield.reach import bound
    from shield.reach.tight_bounds import tight_bound

    x0t, ut = embed_time(x0), embed_time(u)
    x0_plain, u_plain = _zero_remainder(x0t), _zero_remainder(ut)
    # candidate: Picard iterates without remainders, one more order in s per iteration; the
    # last one runs with the remainders of x0 and u, and its change estimates J
    candidate = x0_plain
    iterations = settings.picard_iterations or order
    for iteration in range(iterations):
        last = iteration == iterations - 1
        image = (x0t if last else x0_plain) + time_primitive(
            _evaluate_rhs(rhs, candidate, ut if last else u_plain), h
        )
        if last:
            estimate_lo, estimate_hi = bound(image - candidate)
        candidate = _zero_remainder(image)

    def picard(rem_lo: np.ndarray, rem_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        flow = with_remainder(candidate, rem_lo, rem_hi)
        derivative = _evaluate_rhs(rhs, flow, ut)
        image = x0t + time_primitive(derivative, h)
        lo, hi = bound(image - candidate)
        return np.minimum(lo, 0.0), np.maximum(hi, 0.0), derivative

    estimate_lo, estimate_hi = np.minimum(estimate_lo, 0.0), np.maximum(estimate_hi, 0.0)
    if not (np.all(np.isfinite(estimate_lo)) and np.all(np.isfinite(estimate_hi))):
        return None
    tiny = 1e-300
    j_lo = rounding.down(estimate_lo * settings.inflation - tiny)
    j_hi = rounding.up(estimate_hi * settings.inflation + tiny)
    validated = None
    for _ in range(settings.validation_tries):
        new_lo, new_hi, derivative = picard(j_lo, j_hi)
        if not (np.all(np.isfinite(new_lo)) and np.all(np.isfinite(new_hi))):
            return None
        ok = _contained(new_lo, new_hi, j_lo, j_hi)
        if np.all(ok):
            validated = (new_lo, new_hi, derivative)
            break
        grow = ~ok[..., None]
        j_lo = np.where(
            grow, rounding.down(settings.inflation * np.minimum(j_lo, new_lo) - tiny), j_lo
        )
        j_hi = np.where(
            grow, rounding.up(settings.inflation * np.maximum(j_hi, new_hi) + tiny), j_hi
        )
    if validated is None:
        return None
    # The solution lies in candidate + [j]; so it lies in P(candidate + [j]) and in
    # candidate + [new]: each refinement keeps the enclosure valid and tightens it.
    j_lo, j_hi = validated[0], validated[1]
    derivative = validated[2]
    refinements = settings.refinements
    if refinements and settings.refine_ratio > 0.0:
        # skip the refinement when the remainder is already negligible against the set
        poly_lo, poly_hi = bound(candidate)
        ratio = np.sum(j_hi - j_lo, axis=-1) / (np.sum(poly_hi - poly_lo, axis=-1) + 1e-300)
        if np.all(ratio < settings.refine_ratio):
            refinements = 0
    for _ in range(refinements):
        new_lo, new_hi, new_derivative = picard(j_lo, j_hi)
        # keep the derivative computed on the enclosure that was used for it
        j_lo, j_hi, derivative = (
            np.maximum(new_lo, j_lo),
            np.minimum(new_hi, j_hi),
            new_derivative,
        )
        # new_derivative was evaluated on [old j], which contains the solution: still sound
    flowpipe = with_remainder(candidate, j_lo, j_hi)
    lo, hi = tight_bound(flowpipe, max_split_vars=2)
    end = x0 + time_integral_full(derivative, h)
    return SubStep(flowpipe, lo, hi, h), end


def integrate_period(
    rhs: Rhs,
    x0: Any,
    u: Any,
    period: float,
    settings: IntegrationSettings,
    after_substep: Callable[[Any, Any], tuple[Any, Any]] | None = None,
) -> PeriodFlow:
    """Integrate models x0 (*batch, n) over z with u (*batch, m) held for `period` seconds.

    after_substep(end, u) -> (end, u) is applied after each sub-step (e.g. compact the
    symbols of both consistently and symbolize the end state's remainder). Raises
    IntegrationError if a sub-step cannot be validated.
    """
    order = x0.basis.order
    pieces: list[SubStep] = []
    remaining_units = 1 << settings.max_halvings  # the period in units of the finest step
    unit = period / remaining_units
    units = max(1, remaining_units // settings.substeps)
    state = x0
    done = 0
    while done < remaining_units:
        # units stays a power of two and `done` a multiple of it, so every h = unit * units
        # is exact and the sub-steps add up to the period exactly
        units = min(units, remaining_units - done)
        h = unit * units
        result = _substep(rhs, state, u, h, order, settings)
        if result is None:
            if units == 1:
                raise IntegrationError(
                    f"remainder not validated with the finest sub-step {h:.3g} s"
                )
            units //= 2
            continue
        piece, state = result
        if after_substep is not None:
            state, u = after_substep(state, u)
        pieces.append(piece)
        done += units
        if settings.adaptive:
            ratio = _remainder_ratio(piece)
            if ratio > settings.ratio_high and units > 1:
                units //= 2
            elif ratio < settings.ratio_low and done % (2 * units) == 0:
                units *= 2
    next_substeps = max(1, remaining_units // units)
    return PeriodFlow(state, tuple(pieces), next_substeps)


def _remainder_ratio(piece: SubStep) -> float:
    """Flowpipe remainder relative to the box: max over boxes of sum(J widths) / sum(widths).

    Summing over a box's models keeps narrow, irrelevant states (constants, tiny
    accelerations) from forcing tiny steps.
    """
    remainder = np.sum(piece.flowpipe.rem_hi - piece.flowpipe.rem_lo, axis=-1)
    width = np.sum(piece.hi - piece.lo, axis=-1) + 1e-300
    ratio = remainder / width
    return float(np.max(np.where(np.isfinite(ratio), ratio, np.inf)))
