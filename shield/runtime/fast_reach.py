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
from shield.reach.affine_form import AFFINE_OPS, DUAL_OPS, Affine, Dual

__all__ = ["FastReachSettings", "FastReachResult", "fast_reach"]


@dataclass(frozen=True)
class FastReachSettings:
    """substeps: integration steps per control period (a power of two: exact step sizes).
    max_generators: generators kept between steps (the rest fold into remainders).
    validation_tries: a priori enclosure attempts per step before the row is unproven.
    mode, symbolic: the network's ReLU handling and symbolic remainder (NetworkReachSettings).
    """

    substeps: int = 1
    max_generators: int = 24
    validation_tries: int = 4
    mode: str = "optimized"
    symbolic: bool = True
    scheme: str = "time_generator"

    def __post_init__(self) -> None:
        if self.substeps < 1 or self.substeps & (self.substeps - 1):
            raise ValueError(f"substeps must be a power of two >= 1, got {self.substeps}")
        if self.max_generators < 1 or self.validation_tries < 1:
            raise ValueError("max_generators and validation_tries must be >= 1")


@dataclass(frozen=True)
class FastReachResult:
    """verified (B,) bool; reasons: per row "" (verified) or why not; steps_done (B,) int;
    period_lower/upper (B, K, n) whole-period boxes of steps 1..K (K = steps reached by any
    row; rows that stopped earlier repeat -inf/+inf)."""

    verified: np.ndarray
    reasons: tuple[str, ...]
    steps_done: np.ndarray
    period_lower: np.ndarray
    period_upper: np.ndarray


# ---------------------------------------------------------------------- layout helpers


def _split(c: np.ndarray, g: np.ndarray, r: np.ndarray) -> list[Affine]:
    """(B, n), (B, n, G), (B, n) -> n Affines."""
    return [Affine(c[:, i], g[:, i, :], r[:, i]) for i in range(c.shape[1])]


def _join(forms: list[Affine], n_generators: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n Affines -> (B, n), (B, n, G), (B, n), padding generator blocks with zeros."""
    batch = forms[0].c.shape[0]
    g = np.zeros((batch, len(forms), n_generators))
    for i, form in enumerate(forms):
        g[:, i, : form.g.shape[-1]] = form.g
    return (
        np.stack([f.c for f in forms], axis=1),
        g,
        np.stack([f.r for f in forms], axis=1),
    )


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


def _as_affine(value: Any, like: Affine) -> Affine:
    if isinstance(value, Affine):
        return value
    values = np.broadcast_to(np.asarray(value, dtype=np.float64), like.c.shape)
    return Affine.constant(values, like.g.shape[-1])


def _a_priori(rhs: Rhs, x: list[Affine], u: list[Affine], f0, h: float, tries: int):
    """(P, f(P), ok (B,)): P = x + [0, h] F with f(P) inside F proven for rows where ok."""
    f0_lo, f0_hi = zip(*(form.bounds() for form in f0), strict=True)
    f_lo, f_hi = np.stack(f0_lo, axis=1), np.stack(f0_hi, axis=1)
    spread = 0.25 * (f_hi - f_lo) + 1e-9 * (1.0 + np.abs(f_lo) + np.abs(f_hi))
    f_lo, f_hi = f_lo - spread, f_hi + spread
    ok = np.zeros(f_lo.shape[0], dtype=bool)
    for _ in range(tries):
        step_lo = np.minimum(0.0, rounding.mul_down(h, f_lo))
        step_hi = np.maximum(0.0, rounding.mul_up(h, f_hi))
        P = [_add_interval(x[i], step_lo[:, i], step_hi[:, i]) for i in range(len(x))]
        fP = [_as_affine(v, P[0]) for v in rhs(P, u, AFFINE_OPS)]
        lo, hi = zip(*(form.bounds() for form in fP), strict=True)
        lo, hi = np.stack(lo, axis=1), np.stack(hi, axis=1)
        inside = np.all((lo >= f_lo) & (hi <= f_hi), axis=1)
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        ok = inside & finite
        if np.all(inside | ~finite):
            return P, fP, ok
        # widen the failing rows around the new image and try again
        grow = ~inside[:, None]
        new_lo, new_hi = np.minimum(lo, f_lo), np.maximum(hi, f_hi)
        slack = 0.1 * (new_hi - new_lo) + 1e-9 * (1.0 + np.abs(new_lo) + np.abs(new_hi))
        f_lo = np.where(grow, new_lo - slack, f_lo)
        f_hi = np.where(grow, new_hi + slack, f_hi)
    return P, fP, ok  # the last P, f(P) were computed with the F that failed: not `ok` rows


def _step(rhs: Rhs, c, g, r, u: list[Affine], h: float, tries: int):
    """One integration step of length h: (end c, g, r), whole-step box (lo, hi), ok (B,)."""
    n_gen = max([g.shape[-1]] + [f.g.shape[-1] for f in u])
    g = _pad(g, n_gen)
    u = [Affine(f.c, _pad(f.g, n_gen), f.r) for f in u]
    x = _split(c, g, r)
    f0 = [_as_affine(v, x[0]) for v in rhs(x, u, AFFINE_OPS)]
    P, fP, ok = _a_priori(rhs, x, u, f0, h, tries)
    duals = rhs(
        [Dual(p, fp) for p, fp in zip(P, fP, strict=True)],
        [Dual(v, None) for v in u],
        DUAL_OPS,
    )
    second = [
        _as_affine(d.d, x[0]) if isinstance(d, Dual) and d.d is not None else Affine.constant(
            np.zeros_like(c[:, 0]), n_gen
        )
        for d in duals
    ]
    half_h2 = 0.5 * h * h  # exact: h is a power-of-two fraction of the period
    ends, box_lo, box_hi = [], [], []
    for i in range(len(x)):
        a = f0[i] * h
        b = second[i] * half_h2
        ends.append(x[i] + a + b)
        # x(t) = x0 + tau a + tau^2 b, tau in [0, 1]: box(x0) + hull(0, box(a) + [0,1] box(b))
        a_lo, a_hi = a.bounds()
        b_lo, b_hi = b.bounds()
        move_lo = np.minimum(0.0, rounding.add_down(a_lo, np.minimum(0.0, b_lo)))
        move_hi = np.maximum(0.0, rounding.add_up(a_hi, np.maximum(0.0, b_hi)))
        x_lo, x_hi = x[i].bounds()
        p_lo, p_hi = P[i].bounds()
        box_lo.append(np.maximum(rounding.add_down(x_lo, move_lo), p_lo))
        box_hi.append(np.minimum(rounding.add_up(x_hi, move_hi), p_hi))
    end = _join(ends, max(e.g.shape[-1] for e in ends))
    return end, np.stack(box_lo, axis=1), np.stack(box_hi, axis=1), ok


def _time_step(rhs: Rhs, c, g, r, u: list[Affine], h: float, tries: int, guess=None):
    """One step of length h, first order with a time generator (see the module docstring).

    guess: (lo, hi) (B, n) starting box for F (e.g. the previous step's), or None.
    Returns (end c, g, r), whole-step box (lo, hi), ok (B,), the validated F (lo, hi).
    """
    n_gen = max([g.shape[-1]] + [f.g.shape[-1] for f in u]) + 1  # + the time generator
    sigma = n_gen - 1
    g = _pad(g, n_gen)
    u = [Affine(f.c, _pad(f.g, n_gen), f.r) for f in u]
    x = _split(c, g, r)
    if guess is None:
        f0 = [_as_affine(v, x[0]) for v in rhs(x, u, AFFINE_OPS)]
        f_lo, f_hi = (np.stack(b, axis=1) for b in zip(*(f.bounds() for f in f0), strict=True))
    else:
        f_lo, f_hi = guess
    slack = 0.1 * (f_hi - f_lo) + 1e-9 * (1.0 + np.abs(f_lo) + np.abs(f_hi))
    f_lo, f_hi = f_lo - slack, f_hi + slack
    ok = np.zeros(c.shape[0], dtype=bool)
    half_h = 0.5 * h  # exact
    for _ in range(tries):
        # x(t) - x0 in t F, t = (h/2)(1 + sigma): (h/2) F_mid (1 + sigma) + t [-F_rad, F_rad]
        f_mid = 0.5 * (f_lo + f_hi)
        f_rad = np.maximum(rounding.sub_up(f_hi, f_mid), rounding.sub_up(f_mid, f_lo))
        shift = half_h * f_mid  # one rounding: |shift - (h/2) F_mid| <= U |shift|
        # |d(t) - shift (1 + sigma)| <= h F_rad + 2 |shift - (h/2) F_mid|
        spread = rounding.add_up(
            rounding.mul_up(h, f_rad), rounding.mul_up(2.0, rounding.single_op_error(np.abs(shift), 1))
        )
        P = []
        for i in range(len(x)):
            gi = x[i].g.copy()
            gi[:, sigma] = shift[:, i]
            ci = x[i].c + shift[:, i]
            error = rounding.single_op_error(np.abs(ci), 1)
            P.append(Affine(ci, gi, rounding.sum_up(x[i].r, spread[:, i], error)))
        fP = [_as_affine(v, P[0]) for v in rhs(P, u, AFFINE_OPS)]
        lo, hi = (np.stack(b, axis=1) for b in zip(*(f.bounds() for f in fP), strict=True))
        inside = np.all((lo >= f_lo) & (hi <= f_hi), axis=1)
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        ok = inside & finite
        if np.all(inside | ~finite):
            break
        grow = ~inside[:, None]
        new_lo, new_hi = np.minimum(lo, f_lo), np.maximum(hi, f_hi)
        slack = 0.1 * (new_hi - new_lo) + 1e-9 * (1.0 + np.abs(new_lo) + np.abs(new_hi))
        f_lo = np.where(grow, new_lo - slack, f_lo)
        f_hi = np.where(grow, new_hi + slack, f_hi)
    # x(h) = x0 + int_0^h f(x(t)) dt, f(x(t)) in a(eps) + b sigma(t) + [-rho, rho]:
    # int_0^h sigma(t) dt = 0, so x(h) in x0 + h (a(eps) + [-rho, rho])
    ends, box_lo, box_hi = [], [], []
    for i in range(len(x)):
        fi = fP[i]
        gi = fi.g.copy()
        gi[:, sigma] = 0.0
        ends.append(x[i] + Affine(fi.c, gi, fi.r) * h)
        p_lo, p_hi = P[i].bounds()
        box_lo.append(p_lo)
        box_hi.append(p_hi)
    end = _join(ends, n_gen)
    return end, np.stack(box_lo, axis=1), np.stack(box_hi, axis=1), ok, (lo, hi)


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
    forms = [Affine(centre[:, j], data[:, j, 2:], rad[:, j]) for j in range(data.shape[1])]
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
) -> FastReachResult:
    """Verify rows of initial boxes lo, hi (B, n).

    first_control (B, m): every row's command for step 1. use_network (B,) bool: steps 2..N
    from the network (True) or first_control held (False). noise: (n,) observation error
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
    c, g, r = _from_box(lo, hi)
    h = period / settings.substeps
    reasons: list[str] = [""] * batch
    alive = np.ones(batch, dtype=bool)
    done = np.zeros(batch, dtype=int)
    period_lo, period_hi = [], []
    rows = np.arange(batch)  # the rows still in the computation (alive ones)
    guess = None  # the last validated derivative box per row (warm start)
    for step in range(1, steps + 1):
        held_now = [Affine(k.c[rows], k.g[rows], k.r[rows]) for k in held]
        networked = use_network[rows]
        if step == 1 or not np.any(networked):
            controls = held_now
        else:
            net = _network_controls(network, c, g, r, noise, settings)
            controls = [
                Affine(
                    np.where(networked, v.c, k.c),
                    np.where(networked[:, None], v.g, 0.0),
                    np.where(networked, v.r, 0.0),
                )
                for v, k in zip(net, held_now, strict=True)
            ]
        step_lo = np.full((rows.size, n), np.inf)
        step_hi = np.full((rows.size, n), -np.inf)
        ok_all = np.ones(rows.size, dtype=bool)
        with np.errstate(all="ignore"):  # a row that overflows is unproven, not an error
            for _ in range(settings.substeps):
                if settings.scheme == "time_generator":
                    (c, g, r), b_lo, b_hi, ok, guess = _time_step(
                        dynamics.rhs, c, g, r, controls, h, settings.validation_tries, guess
                    )
                else:
                    (c, g, r), b_lo, b_hi, ok = _step(
                        dynamics.rhs, c, g, r, controls, h, settings.validation_tries
                    )
                step_lo, step_hi = np.minimum(step_lo, b_lo), np.maximum(step_hi, b_hi)
                ok_all &= ok
                c, g, r = _compact_and_symbolize(c, g, r, settings.max_generators)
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
        full_lo[rows], full_hi[rows] = step_lo, step_hi
        period_lo.append(full_lo)
        period_hi.append(full_hi)
        keep = checkable & (codes == 0)
        alive[rows[~keep]] = False
        if not np.any(keep):
            break
        if not np.all(keep):  # drop the unproven rows: they cost work and prove nothing
            rows = rows[keep]
            c, g, r = c[keep], g[keep], r[keep]
            if guess is not None:
                guess = (guess[0][keep], guess[1][keep])
    return FastReachResult(
        verified=alive.copy(),
        reasons=tuple(reasons),
        steps_done=done,
        period_lower=np.stack(period_lo, axis=1),
        period_upper=np.stack(period_hi, axis=1),
    )
