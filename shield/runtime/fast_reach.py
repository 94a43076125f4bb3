"""The shield's fast closed-loop reach: first-order (affine) models, all candidates in one batch.

Rows of one batch are (candidate, initial box) pairs: the proposal (step 1 its command, steps
2..N the policy network seeing the state plus a bounded observation error) and each fallback
(its command held for every step). Each step of a row:

1. control: the row's fixed command, or the network on the state's affine form plus one fresh
   noise generator per input (shield.reach.propagate_network, order-1 fused path);
2. a priori enclosure of the flow over the step (Picard, on boxes): a box F with
   f(x0 + [0, h] F, u) inside F proves x(t) - x0 in t F for t in [0, h], so
   P = x0 + [0, h] F encloses the whole step;
3. end state, second order in h with an integral remainder (u held):
       x(h) = x0 + h f(x0, u) + int_0^h (h - t) x''(t) dt  in  x0 + h f(x0) + (h^2 / 2) X''
   where X'' = J(P) f(P) (forward differentiation through the same right-hand side, on P)
   encloses x''(t) over the step for the same eps (the weight h - t is >= 0);
4. whole-step box: x(t) = x0 + t f(x0) + (t^2 / 2) X'' for t in [0, h], intersected with P,
   checked against the cage walls (CageCollisionCheck.check_batch: "safe" or unproven);
5. remainders become generators (one per state), the least important generators (Girard's
   score) fold back into the remainders so at most `max_generators` stay.
A row is verified when every one of its N whole-step boxes is safe. Everything is sound
(rounding via shield.reach.rounding, see shield.reach.affine_form); the tests check the boxes
against simulated trajectories of the real BlueROV2 loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine

__all__ = ["FastReachSettings", "FastReachResult", "fast_reach"]

RETRY_WIDEN = (
    0.1  # a failed F grows to f(P)'s hull plus 10% (50%: fewer tries, half the fallbacks lost)
)


@dataclass(frozen=True)
class FastReachSettings:
    """substeps: integration steps per control period (a power of two: exact step sizes).
    max_generators: generators kept between steps (the rest fold into remainders).
    validation_tries: a priori enclosure attempts per step before the row is unproven.
    mode, symbolic: the network's ReLU handling and symbolic remainder (NetworkReachSettings).
    control_symbols: the network's own (neuron) symbols kept in the controls per row.
    max_halvings: a row whose step is not validated is redone as two half steps, this
    many times at most (the other rows keep their single step).
    """

    substeps: int = 1
    max_generators: int = 24
    validation_tries: int = 3  # 4 verified no more fallbacks on 80 benchmark states, cost more
    mode: str = "optimized"
    symbolic: bool = True
    control_symbols: int = 16
    max_halvings: int = 0  # 1: +1 of 80 fallbacks verified, p99 2.5x (measured)

    def __post_init__(self) -> None:
        if self.substeps < 1 or self.substeps & (self.substeps - 1):
            raise ValueError(f"substeps must be a power of two >= 1, got {self.substeps}")
        if self.max_generators < 1 or self.validation_tries < 1:
            raise ValueError("max_generators and validation_tries must be >= 1")


@dataclass(frozen=True)
class FastReachResult:
    """verified (B,) bool; reasons: per row "" (verified) or why not; steps_done (B,) int
    (steps analysed); period_lower/upper (B, K, n) whole-period boxes of steps 1..K (K =
    steps reached by any row): -inf/+inf after a row stopped and at a step that was not
    validated (an unproven cage check still has a sound box)."""

    verified: np.ndarray
    reasons: tuple[str, ...]
    steps_done: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray


# ---------------------------------------------------------------------- layout helpers


def _pad(g: np.ndarray, n_generators: int) -> np.ndarray:
    if g.shape[-1] >= n_generators:
        return g
    pad = np.zeros(g.shape[:-1] + (n_generators - g.shape[-1],))
    return np.concatenate([g, pad], axis=-1)


def _bounds(c: np.ndarray, g: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rho = rounding.add_up(rounding.abs_sum_up(g), r)
    return rounding.add_down(c, -rho), rounding.add_up(c, rho)


def _from_box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (B, n) as forms: mid + rad_i eps_i (one generator per state)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    n = lo.shape[1]
    g = np.zeros(lo.shape + (n,))
    g[:, np.arange(n), np.arange(n)] = rad
    return mid, g, np.zeros_like(mid)


def _add_interval(form: Affine, lo: np.ndarray, hi: np.ndarray) -> Affine:
    """form + [lo, hi] (the interval as centre shift plus radius)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    c = form.c + mid
    r = rounding.sum_up(form.r, rad, rounding.single_op_error(np.abs(c), 1))
    return Affine(c, form.g, r)


def _compact_and_symbolize(c, g, r, keep: int):
    """Keep the `keep` best generators per row (Girard score), fold the rest into r, then
    turn every remainder into its own new generator."""
    batch, n, total = g.shape
    if total > keep:
        magnitude = np.abs(g)
        score = magnitude.sum(axis=1) - magnitude.max(axis=1)  # (B, G)
        order = np.argsort(-score, axis=1, kind="stable")
        sorted_g = np.take_along_axis(g, order[:, None, :], axis=2)
        r = rounding.add_up(r, rounding.abs_sum_up(sorted_g[..., keep:]))
        g = sorted_g[..., :keep]
    new = np.zeros((batch, n, n))
    new[:, np.arange(n), np.arange(n)] = r
    return c, np.concatenate([g, new], axis=2), np.zeros_like(r)


# ---------------------------------------------------------------------- one step


Rhs = Callable[[list, list, Any], list]


class _Evaluator:
    """The dynamics traced once (CompiledRhs, cached per dynamics object): f(x, u) and the
    dual J(x) t on stacked forms (n, B) / (n, B, W) / (n, B)."""

    _cache: dict[int, tuple[Any, Any, Any]] = {}

    def __init__(self, dynamics: Any) -> None:
        from shield.runtime.compiled_rhs import CompiledRhs

        cached = self._cache.get(id(dynamics))
        if cached is None or cached[0] is not dynamics:
            n, m = dynamics.n_states, dynamics.n_controls
            cached = (
                dynamics,
                CompiledRhs(dynamics.rhs, n, m),
                CompiledRhs(dynamics.rhs, n, m, dual=True),
            )
            self._cache[id(dynamics)] = cached
        self.plain, self.dual = cached[1], cached[2]


Forms = tuple[np.ndarray, np.ndarray, np.ndarray]  # c (n, B), g (n, B, W), r (n, B)


def _cat(*forms: Forms) -> Forms:
    return tuple(np.concatenate(parts) for parts in zip(*forms, strict=True))  # type: ignore


def _scaled(x: Forms, k: float) -> Forms:
    """k x, every coefficient rounded once (its error joins r)."""
    c, g = x[0] * k, x[1] * k
    error = rounding.single_op_error(np.abs(c) + np.abs(g).sum(axis=-1), g.shape[-1] + 1)
    return c, g, rounding.add_up(rounding.mul_up(abs(k), x[2]), error)


def _added(x: Forms, y: Forms) -> Forms:
    c, g = x[0] + y[0], x[1] + y[1]
    error = rounding.single_op_error(np.abs(c) + np.abs(g).sum(axis=-1), g.shape[-1] + 1)
    return c, g, rounding.sum_up(x[2], y[2], error)


def _plus_interval(x: Forms, lo: np.ndarray, hi: np.ndarray) -> Forms:
    """x + [lo, hi] (centre shift plus radius)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    c = x[0] + mid
    return c, x[1], rounding.sum_up(x[2], rad, rounding.single_op_error(np.abs(c), 1))


def _widened(lo: np.ndarray, hi: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    slack = fraction * (hi - lo) + 1e-9 * (1.0 + np.abs(lo) + np.abs(hi))
    return lo - slack, hi + slack


def _a_priori(ev: _Evaluator, x: Forms, u: Forms, h: float, tries: int, trend=None):
    """(f(x0), P, f(P), ok (B,)): P = x0 + [0, h] F with f(P) inside F proven where ok.

    The first F is f(x0)'s box extended by h x'' (`trend`: the box of x'' over the last step,
    (n, B) pairs, or None) and widened by 10%; a failing row is retried around f(P)'s hull.
    A tight F keeps P, and through it the second-order term, narrow. Measured on the held
    fallbacks (benchmark states): without the trend 2.3 evaluations of f per step, with it
    1.7, for step-10 boxes 0-4% wider in position and yaw (widening by 25% instead: 1.6, but
    yaw 12% wider; starting from the last step's whole box: yaw rate 5x wider).
    """
    f0 = ev.plain.stacked(*_cat(x, u))
    f_lo, f_hi = _bounds(*f0)
    if trend is not None:  # f changes by about h x'' over the step (the last step's x'')
        f_lo = f_lo + np.minimum(0.0, h * trend[0])
        f_hi = f_hi + np.maximum(0.0, h * trend[1])
    f_lo, f_hi = _widened(f_lo, f_hi, 0.1)
    ok = np.zeros(x[0].shape[1], dtype=bool)
    for _ in range(tries):
        step_lo = np.minimum(0.0, rounding.mul_down(h, f_lo))
        step_hi = np.maximum(0.0, rounding.mul_up(h, f_hi))
        P = _plus_interval(x, step_lo, step_hi)
        fP = ev.plain.stacked(*_cat(P, u))
        lo, hi = _bounds(*fP)
        inside = np.all((lo >= f_lo) & (hi <= f_hi), axis=0)
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=0)
        ok = inside & finite
        if np.all(inside | ~finite):
            break
        # widen the failing rows around the new image and try again
        grow = ~inside[None, :]
        new_lo, new_hi = _widened(np.minimum(lo, f_lo), np.maximum(hi, f_hi), RETRY_WIDEN)
        f_lo = np.where(grow, new_lo, f_lo)
        f_hi = np.where(grow, new_hi, f_hi)
    # rows not `ok`: the last P, f(P) belong to an F that failed (the caller drops them)
    return f0, P, fP, ok


def _step(ev: _Evaluator, c, g, r, u: list[Affine], h: float, tries: int, trend=None):
    """One integration step of length h: (end c, g, r), whole-step box (lo, hi), ok (B,).
    State layout (B, n) / (B, n, W) / (B, n); u: the m control forms."""
    n_gen = max([g.shape[-1]] + [f.g.shape[-1] for f in u])
    x = (c.T, _pad(g, n_gen).transpose(1, 0, 2), r.T)
    uf = (
        np.stack([f.c for f in u]),
        np.stack([_pad(f.g, n_gen) for f in u]),
        np.stack([f.r for f in u]),
    )
    f0, P, fP, ok = _a_priori(ev, x, uf, h, tries, trend)
    second = ev.dual.stacked(*_cat(P, fP, uf))
    trend = _bounds(*second)
    # any rounding of h^2/2 is covered: _scaled bounds the product's error, and the factor
    # itself (computed once) only needs to be >= the exact h^2/2 -> round it up
    a = _scaled(f0, h)
    b = _scaled(second, float(rounding.up(0.5 * h * h)))
    end = _added(_added(x, a), b)
    # x(t) = x0 + tau a + tau^2 b, tau in [0, 1]: box(x0) + hull(0, box(a) + [0, 1] box(b))
    a_lo, a_hi = _bounds(*a)
    b_lo, b_hi = _bounds(*b)
    move_lo = np.minimum(0.0, rounding.add_down(a_lo, np.minimum(0.0, b_lo)))
    move_hi = np.maximum(0.0, rounding.add_up(a_hi, np.maximum(0.0, b_hi)))
    x_lo, x_hi = _bounds(*x)
    p_lo, p_hi = _bounds(*P)
    box_lo = np.maximum(rounding.add_down(x_lo, move_lo), p_lo)
    box_hi = np.minimum(rounding.add_up(x_hi, move_hi), p_hi)
    end_state = (end[0].T.copy(), end[1].transpose(1, 0, 2).copy(), end[2].T.copy())
    return end_state, box_lo.T, box_hi.T, ok, trend


def _rows_of(forms: list[Affine], rows: np.ndarray) -> list[Affine]:
    return [Affine(f.c[rows], f.g[rows], f.r[rows]) for f in forms]


def _step_or_halve(ev: _Evaluator, state, u: list[Affine], h: float, settings, trend, halvings):
    """One step of length h, compacted; rows whose enclosure was not validated are redone
    (from the same start) as two steps of h / 2, up to `halvings` times (h / 2^j stays exact).
    Returns (c, g, r), the box over the step, ok (B,), trend."""
    c, g, r = state
    end, box_lo, box_hi, ok, trend = _step(ev, c, g, r, u, h, settings.validation_tries, trend)
    end = _compact_and_symbolize(*end, settings.max_generators)
    if halvings == 0 or np.all(ok):
        return end, box_lo, box_hi, ok, trend
    redo = np.nonzero(~ok)[0]
    part = (c[redo], g[redo], r[redo])
    part_u = _rows_of(u, redo)
    part_trend = (trend[0][:, redo], trend[1][:, redo])
    part_lo, part_hi = (
        np.full((redo.size, c.shape[1]), np.inf),
        np.full((redo.size, c.shape[1]), -np.inf),
    )
    part_ok = np.ones(redo.size, dtype=bool)
    for _ in range(2):
        part, lo, hi, sub_ok, part_trend = _step_or_halve(
            ev, part, part_u, 0.5 * h, settings, part_trend, halvings - 1
        )
        part_lo, part_hi = np.minimum(part_lo, lo), np.maximum(part_hi, hi)
        part_ok &= sub_ok
    width = max(end[1].shape[-1], part[1].shape[-1])
    end_g = _pad(end[1], width)
    end_g[redo] = _pad(part[1], width)
    end_c, end_r = end[0].copy(), end[2].copy()
    end_c[redo], end_r[redo] = part[0], part[2]
    box_lo, box_hi, ok = box_lo.copy(), box_hi.copy(), ok.copy()
    box_lo[redo], box_hi[redo], ok[redo] = part_lo, part_hi, part_ok
    trend = (trend[0].copy(), trend[1].copy())
    trend[0][:, redo], trend[1][:, redo] = part_trend
    return (end_c, end_g, end_r), box_lo, box_hi, ok, trend


# ---------------------------------------------------------------------- the network


def _network_controls(network, c, g, r, noise, settings: FastReachSettings):
    """Controls (4 Affines) from the network on the state forms plus noise generators."""
    from shield.reach.basis import MonomialBasis
    from shield.reach.interval_propagation import interval_bounds
    from shield.reach.nn_reach import NetworkReachSettings, propagate_network
    from shield.reach.taylor_model import TaylorModel

    batch, n, n_gen = g.shape
    blocks = [c[..., None], np.zeros((batch, n, 1)), g]
    if noise is not None:
        noise_block = np.zeros((batch, n, n))
        noise_block[:, np.arange(n), np.arange(n)] = noise
        blocks.append(noise_block)
    data = np.concatenate(blocks, axis=2)
    blocks_width = data.shape[-1] - 2  # the state's generators and the noise generators
    basis = MonomialBasis.get(1, 1)  # a dummy variable: every generator is a symbol
    tm = TaylorModel._unsafe(data, 2, -r, r.copy(), basis, 1)
    out = propagate_network(
        network,
        tm,
        NetworkReachSettings(taylor_order=1, bernstein_order=1, mode=settings.mode,
                             symbolic=settings.symbolic),
    )  # fmt: skip
    data = out.data
    mid = 0.5 * (out.rem_lo + out.rem_hi)
    rad = np.maximum(rounding.sub_up(out.rem_hi, mid), rounding.sub_up(mid, out.rem_lo))
    centre = data[..., 0] + mid
    rad = rounding.sum_up(
        rad, np.abs(data[..., 1]), rounding.single_op_error(np.abs(centre), 1)
    )  # the dummy variable's coefficient (zero in practice) joins the remainder
    # the neuron symbols (columns past the inputs') appear in the controls only: keep the
    # `control_symbols` most important per row (Girard's score over the outputs), fold the
    # rest into the remainders (as _compact_and_symbolize does for the state)
    own = data[..., 2 + blocks_width :]
    if own.shape[-1] > settings.control_symbols:
        magnitude = np.abs(own)
        score = magnitude.sum(axis=1) - magnitude.max(axis=1)
        order = np.argsort(-score, axis=1, kind="stable")
        own = np.take_along_axis(own, order[:, None, :], axis=2)
        rad = rounding.add_up(rad, rounding.abs_sum_up(own[..., settings.control_symbols :]))
        own = own[..., : settings.control_symbols]
    linear = np.concatenate([data[..., 2 : 2 + blocks_width], own], axis=-1)
    forms = [Affine(centre[:, j], linear[:, j], rad[:, j]) for j in range(data.shape[1])]
    # the plain interval bound of the network can be tighter (a saturated tanh output):
    # per component keep whichever enclosure is narrower (both contain the true command)
    x_lo, x_hi = _bounds(c, g, r)
    if noise is not None:
        x_lo, x_hi = rounding.add_down(x_lo, -noise), rounding.add_up(x_hi, noise)
    i_lo, i_hi = interval_bounds(network, x_lo, x_hi)
    result = []
    for j, form in enumerate(forms):
        f_lo, f_hi = form.bounds()
        use_interval = (i_hi[:, j] - i_lo[:, j]) < (f_hi - f_lo)
        if np.any(use_interval):
            interval = _add_interval(Affine.constant(np.zeros_like(f_lo), form.g.shape[-1]),
                                     i_lo[:, j], i_hi[:, j])  # fmt: skip
            form = Affine(
                np.where(use_interval, interval.c, form.c),
                np.where(use_interval[:, None], 0.0, form.g),
                np.where(use_interval, interval.r, form.r),
            )
        result.append(form)
    return result


# ---------------------------------------------------------------------- the batch


def fast_reach(
    dynamics: Any,
    network: Any,
    lo: np.ndarray,
    hi: np.ndarray,
    first_control: np.ndarray,
    use_network: np.ndarray,
    steps: int,
    period: float,
    noise: np.ndarray | None,
    safe_codes: Callable[[np.ndarray, np.ndarray], np.ndarray],
    settings: FastReachSettings | None = None,
    later_control: np.ndarray | None = None,
) -> FastReachResult:
    """Verify rows of initial boxes lo, hi (B, n).

    first_control (B, m): every row's command for step 1. use_network (B,) bool: steps 2..N
    from the network (True) or a held command (False): later_control (B, m) when given
    (a backup plan after the first command), else first_control. noise: (n,) observation error
    half-widths for the network's inputs, or None. safe_codes(lo (B, n), hi (B, n)) -> (B,)
    int codes, 0 = safe (e.g. CageCollisionCheck.check_batch). Stops when every row is
    unproven.
    """
    settings = settings or FastReachSettings()
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    batch, n = lo.shape
    first_control = np.asarray(first_control, dtype=float)
    use_network = np.asarray(use_network, dtype=bool)
    held = [Affine.constant(first_control[:, j], 0) for j in range(first_control.shape[1])]
    later = held
    if later_control is not None:
        later_control = np.asarray(later_control, dtype=float)
        later = [Affine.constant(later_control[:, j], 0) for j in range(later_control.shape[1])]
    c, g, r = _from_box(lo, hi)
    h = period / settings.substeps
    reasons: list[str] = [""] * batch
    alive = np.ones(batch, dtype=bool)
    done = np.zeros(batch, dtype=int)
    period_lo, period_hi = [], []
    rows = np.arange(batch)  # the rows still in the computation (alive ones)
    evaluator = _Evaluator(dynamics)
    trend = None  # per row, the box of x'' over the last step (see _a_priori)
    for step in range(1, steps + 1):
        held_now = [Affine(k.c[rows], k.g[rows], k.r[rows]) for k in (held if step == 1 else later)]
        networked = use_network[rows]
        if step == 1 or not np.any(networked):
            controls = held_now
        else:
            # the network only on the rows that use it; the others keep their held command
            net = _network_controls(
                network, c[networked], g[networked], r[networked], noise, settings
            )
            controls = []
            for v, k in zip(net, held_now, strict=True):
                cc, rr = k.c.copy(), k.r.copy()
                gg = np.zeros((rows.size, v.g.shape[-1]))
                cc[networked], gg[networked], rr[networked] = v.c, v.g, v.r
                controls.append(Affine(cc, gg, rr))
        step_lo = np.full((rows.size, n), np.inf)
        step_hi = np.full((rows.size, n), -np.inf)
        ok_all = np.ones(rows.size, dtype=bool)
        with np.errstate(all="ignore"):  # a row that overflows is unproven, not an error
            for _ in range(settings.substeps):
                (c, g, r), b_lo, b_hi, ok, trend = _step_or_halve(
                    evaluator, (c, g, r), controls, h, settings, trend, settings.max_halvings
                )
                step_lo, step_hi = np.minimum(step_lo, b_lo), np.maximum(step_hi, b_hi)
                ok_all &= ok
        finite = np.all(np.isfinite(step_lo) & np.isfinite(step_hi), axis=1)
        checkable = ok_all & finite
        codes = np.ones(rows.size, dtype=int)
        if np.any(checkable):
            codes[checkable] = safe_codes(step_lo[checkable], step_hi[checkable])
        for i, b in enumerate(rows):
            if not checkable[i]:
                reasons[b] = f"enclosure not validated at step {step}"
            elif codes[i] != 0:
                reasons[b] = f"cage clearance not proven at step {step}"
        done[rows] = step
        full_lo, full_hi = np.full((batch, n), -np.inf), np.full((batch, n), np.inf)
        # an unvalidated step's boxes enclose nothing: report them as unbounded
        full_lo[rows] = np.where(checkable[:, None], step_lo, -np.inf)
        full_hi[rows] = np.where(checkable[:, None], step_hi, np.inf)
        period_lo.append(full_lo)
        period_hi.append(full_hi)
        keep = checkable & (codes == 0)
        alive[rows[~keep]] = False
        if not np.any(keep):
            break
        if not np.all(keep):  # drop the unproven rows: they cost work and prove nothing
            rows = rows[keep]
            c, g, r = c[keep], g[keep], r[keep]
            trend = (trend[0][:, keep], trend[1][:, keep])
    return FastReachResult(
        verified=alive.copy(),
        reasons=tuple(reasons),
        steps_done=done,
        period_lower=np.stack(period_lo, axis=1),
        period_upper=np.stack(period_hi, axis=1),
    )
