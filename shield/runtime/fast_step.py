"""One validated integration step of the fast reach, on stacked affine forms (fast_reach.py).

Layout: a batch of B rows, n states; forms c (n, B), g (n, B, W), r (n, B) (see
shield.reach.affine_form: value = c + g . eps + [-r, r], eps shared by a row's states).

The step of length h under a held control u (per row), from the start forms x0, at order
k = 2 or 3 (FastReachSettings.order; x^(j) the j-th time derivative of the solution):

1. the known terms at the start: f0 = f(x0, u) (order 2: plain evaluation of the traced
   plant, CompiledRhs), or f0 and x''(x0) = J(x0) f0 (order 3: the jet, one evaluation),
   both affine forms correlated with x0;
2. a priori enclosure: an offset box O (per row and state) such that P = x0 + O contains
   x(t) for every t in [0, h]. A guess O is proven when, per state, one of
       (Picard)   hull(0, h f(P))                                            lies strictly
       (Taylor 2) hull(0, h f0) + hull(0, h^2/2 x''(P))                      inside O
       (Taylor 3) hull(0, h f0) + hull(0, h^2/2 x''(x0)) + hull(0, h^3/6 x'''(P))  (order 3)
   holds. Why it is enough: let t* be the first time x leaves P; up to t* + a little, x
   stays in a slightly larger P', and by the integral / mean-value forms of Taylor's
   theorem x_i(t) - x0_i lies in the image computed over P', which by the strict inclusion
   and the (upper semi-)continuity of the derivatives' ranges still lies in O, so x never
   leaves P before h. The Taylor tests depend on P only through h^2/2 or h^3/6, so they
   prove steps where the Picard test cannot (a wide control range), and every image comes
   from evaluations the step needs anyway. A failing row is retried alone with O grown to
   the hull of O and its tightest image, widened by a fraction that doubles at each try plus
   an absolute epsilon (epsilon inflation), while O stays within MAX_GROWTH of the first;
3. end state with an integral remainder (u held; x'' is absolutely continuous because the
   plant's |v| v terms are C^1 with a Lipschitz derivative, and d|v|/dt = sign(v) v' almost
   everywhere, sign in [-1, 1] where v may vanish):
       order 2: x(h) in x0 + h f0 + (h^2 / 2) X''(P)
       order 3: x(h) in x0 + h f0 + (h^2 / 2) x''(x0) + (h^3 / 6) X'''(P)
   with X(P) the affine form over P (the same eps; the weights (h - t)^j are >= 0). At
   order 3 the big second-order term is correlated with the start and only the small third
   one is taken over P, which is evaluated on forms with fewer generators (the others folded
   into remainders; see _truncated);
4. whole-step box: with C = Cc + [-c_r, c_r] the P term (generator part and remainder) and
   b = h^2/2 x''(x0) (order 3),
       x(tau h) = x0 + tau (a + b + Cc) + (tau^2 - tau) b + (tau^k - tau) Cc + tau^k c_r,
   a = h f0, whose first part over tau in [0, 1] lies in the hull of the boxes of x0 and
   x0 + a + b + Cc (an affine form's upper bound is convex in tau), (tau^2 - tau) in
   [-1/4, 0] and (tau^3 - tau) in [-0.385, 0]; intersected with P.

Rounding: every product, sum and bound goes through shield.reach.rounding.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.runtime.compiled_levels import abs_sum_up, abs_total

__all__ = ["Evaluator", "Forms", "integrate_step"]

Forms = tuple[np.ndarray, np.ndarray, np.ndarray]  # c (n, B), g (n, B, W), r (n, B)

FIRST_WIDEN = 0.1  # the first guess: the expected motion widened by 10 % of its width
# ... and by 30 % for rows under a state-dependent control (network, feedback): measured on
# the benchmark's states, 0.1 there needs a retry in ~25 % of steps, 0.3 in none (order 3),
# while 0.3 everywhere widens step-10 boxes by 4-25 %
FEEDBACK_WIDEN = 0.3
RETRY_WIDEN = 0.25  # a failing guess: hull with its image, widened by 25 %, 50 %, 100 %, ...
MAX_GROWTH = 4.0  # retries stop once a guess is this many times wider than the first
ABSOLUTE_EPSILON = 1e-9  # plus this much (per unit of 1 + |value|): strict inclusion room


class Evaluator:
    """The dynamics traced once (CompiledRhs, cached per dynamics object): f(x, u), the dual
    J(x) t, and the jets of the held-control solution (x', x'') and (x', x'', x'''), on
    stacked forms; each traced on first use."""

    _cache: dict[int, tuple[Any, dict]] = {}
    _OPTIONS = {"plain": {}, "dual": {"dual": True}, "jet2": {"jet": 2}, "jet3": {"jet": 3}}

    def __init__(self, dynamics: Any) -> None:
        cached = self._cache.get(id(dynamics))
        if cached is None or cached[0] is not dynamics:
            cached = (dynamics, {})
            self._cache[id(dynamics)] = cached
        self._dynamics, self._compiled = cached

    def get(self, kind: str):
        """The compiled function `kind` ("plain", "dual", "jet2", "jet3")."""
        from shield.runtime.compiled_rhs import CompiledRhs

        if kind not in self._compiled:
            d = self._dynamics
            self._compiled[kind] = CompiledRhs(d.rhs, d.n_states, d.n_controls,
                                               **self._OPTIONS[kind])  # fmt: skip
        return self._compiled[kind]

    @property
    def plain(self):
        return self.get("plain")

    @property
    def dual(self):
        return self.get("dual")


def bounds(c: np.ndarray, g: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sound (lo, hi) of forms (any leading shape; g has the generators last)."""
    rho = rounding.add_up(abs_sum_up(g), r)
    return rounding.add_down(c, -rho), rounding.add_up(c, rho)


def cat(*forms: Forms) -> Forms:
    return tuple(np.concatenate(parts) for parts in zip(*forms, strict=True))  # type: ignore


def columns(x: Forms, rows: np.ndarray) -> Forms:
    """The forms of some rows (the batch axis is axis 1)."""
    return x[0][:, rows], x[1][:, rows], x[2][:, rows]


def scaled(x: Forms, k: float | np.ndarray) -> Forms:
    """k x, every coefficient rounded once (its error joins r); k a float or a column
    (rows, 1) of per-state factors."""
    c, g = x[0] * k, x[1] * (k[..., None] if isinstance(k, np.ndarray) else k)
    error = rounding.single_op_error(np.abs(c) + abs_total(g), g.shape[-1] + 1)
    return c, g, rounding.add_up(rounding.mul_up(abs(k), x[2]), error)


def _added_and_chord(x: Forms, y: Forms) -> tuple[Forms, np.ndarray]:
    """(x + y, the remainder of x + (y without its remainder)): the same centre and
    generators, computed once (as added() computes them)."""
    c, g = x[0] + y[0], x[1] + y[1]
    error = rounding.single_op_error(np.abs(c) + abs_total(g), g.shape[-1] + 1)
    return (c, g, rounding.sum_up(x[2], y[2], error)), rounding.sum_up(x[2], 0.0, error)


def added(x: Forms, y: Forms) -> Forms:
    c, g = x[0] + y[0], x[1] + y[1]
    error = rounding.single_op_error(np.abs(c) + abs_total(g), g.shape[-1] + 1)
    return c, g, rounding.sum_up(x[2], y[2], error)


def plus_interval(x: Forms, lo: np.ndarray, hi: np.ndarray) -> Forms:
    """x + [lo, hi] (centre shift plus radius)."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    c = x[0] + mid
    return c, x[1], rounding.sum_up(x[2], rad, rounding.single_op_error(np.abs(c), 1))


def _hull0(lo: np.ndarray, hi: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """hull(0, k [lo, hi]) for k >= 0 (an upper bound of the exact k), outward."""
    return np.minimum(0.0, rounding.mul_down(k, lo)), np.maximum(0.0, rounding.mul_up(k, hi))


def _grown(lo, hi, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    slack = fraction * (hi - lo) + ABSOLUTE_EPSILON * (1.0 + np.abs(lo) + np.abs(hi))
    return lo - slack, hi + slack


def _truncated(x: Forms, u: Forms, keep: int) -> tuple[Forms, Forms, np.ndarray | None]:
    """x and u with only each row's `keep` most important generators (by the sum of their
    magnitudes over every component), the others folded into the remainders (sound: the
    forms only widen). Returns (x, u, index (B, keep) of the kept columns or None)."""
    width = x[1].shape[-1]
    if width <= keep:
        return x, u, None
    n = x[0].shape[0]
    g = np.concatenate([x[1], u[1]])  # (n + m, B, W): both in one pass
    magnitude = np.abs(g)
    score = magnitude.sum(axis=0)  # (B, W)
    index = np.argsort(-score, axis=1, kind="stable")[:, :keep]
    row = np.arange(score.shape[0])[:, None]
    dropped = np.ones(score.shape)
    dropped[row, index] = 0.0
    # sum over the dropped columns of |g| (abs_sum_up of g with the kept columns zeroed)
    folded = rounding.inflate_nonneg(abs_total(magnitude * dropped), width)
    kept = g[:, row, index]  # (n + m, B, keep)
    cut_x = (x[0], kept[:n], rounding.add_up(x[2], folded[:n]))
    cut_u = (u[0], kept[n:], rounding.add_up(u[2], folded[n:]))
    return cut_x, cut_u, index


def _expanded(f: Forms, index: np.ndarray | None, width: int) -> Forms:
    """Forms over the kept columns (see _truncated) back over all `width` generators."""
    if index is None:
        return f
    g = np.zeros(f[1].shape[:2] + (width,))
    g[:, np.arange(index.shape[0])[:, None], index] = f[1]
    return f[0], g, f[2]


# bounded caches: a scheduled decision's prefix steps have lengths that vary with its instants
@functools.lru_cache(maxsize=256)
def _factors(h: float) -> tuple[float, float, float]:
    """Upper bounds of h, h^2 / 2 and h^3 / 6 (the Taylor terms' weights)."""
    return h, float(rounding.up(0.5 * h * h)), float(rounding.up(h * h * h / 6.0))


@functools.lru_cache(maxsize=256)
def _factor_column(factors: tuple[float, ...], terms: int, n: int) -> np.ndarray:
    """(terms n, 1): each of the first `terms` factors repeated n times (stacked terms)."""
    column = np.repeat(np.asarray(factors[:terms]), n)[:, None]
    column.flags.writeable = False
    return column


def _a_priori(ev: Evaluator, x: Forms, u: Forms, known: list, h: float, tries: int, trend,
              widen: float | np.ndarray = FIRST_WIDEN,
              known_stacked: Forms | None = None):  # fmt: skip
    """(P, derivatives over P, ok (B,)): P = x0 + O proven to contain the step where ok.

    known: the Taylor terms at the start, [f0] (order 2) or [f0, x''(x0)] (order 3)
    (known_stacked: the same stacked along the state axis, when the caller has them); the
    derivatives over P are [f(P), x''(P)] (order 2) or [f(P), x''(P), x'''(P)] (order 3).
    The first O is the hull of the known terms' motions plus that of the next term (trend:
    its box over the last step; None at order 2: x'' at the start; None at order 3: zero),
    widened by `widen` (per row: rows whose control is computed from the state, whose
    remainder term changes most from step to step, get more); rows that fail are retried
    alone (module docstring, step 2), while their guess stays within MAX_GROWTH of the first.
    """
    order = len(known) + 1
    n = x[0].shape[0]
    factors = _factors(h)
    # the known terms' motions hull(0, k term) in one pass over their stacked forms
    stacked_known = known[0] if order == 2 else known_stacked
    if stacked_known is None:
        stacked_known = cat(*known)
    k_lo, k_hi = _hull0(*bounds(*stacked_known), _factor_column(factors, order - 1, n))
    moves = [(k_lo[j * n : (j + 1) * n], k_hi[j * n : (j + 1) * n]) for j in range(order - 1)]
    # the known terms' motions summed up to term k (the Taylor test of order k + 1)
    known_lo, known_hi = [moves[0][0]], [moves[0][1]]
    for j in range(1, order - 1):
        known_lo.append(rounding.add_down(known_lo[-1], moves[j][0]))
        known_hi.append(rounding.add_up(known_hi[-1], moves[j][1]))
    known_lo, known_hi = np.concatenate(known_lo), np.concatenate(known_hi)
    base_lo, base_hi = known_lo[-n:], known_hi[-n:]
    if trend is None and order == 2:  # x'' at the start (cheaper than a failed first guess)
        trend = bounds(*ev.dual.evaluate(x, known[0], u))
    o_lo, o_hi = base_lo, base_hi
    if trend is not None:
        t_lo, t_hi = _hull0(trend[0], trend[1], factors[order - 1])
        o_lo, o_hi = o_lo + t_lo, o_hi + t_hi
    o_lo, o_hi = _grown(o_lo, o_hi, widen)
    # "moderate widths": a row whose guess grew past MAX_GROWTH times the first one diverges
    limit = MAX_GROWTH * (o_hi - o_lo) + ABSOLUTE_EPSILON
    batch = x[0].shape[1]
    ok = np.zeros(batch, dtype=bool)
    P = derivatives = None
    rows = np.arange(batch)
    image_factors = _factor_column(factors, order, n)
    for attempt in range(tries):
        every = rows.size == batch  # the first attempt: all rows, no copies
        xr, ur = (x, u) if every else (columns(x, rows), columns(u, rows))
        lo_r, hi_r = (o_lo, o_hi) if every else (o_lo[:, rows], o_hi[:, rows])
        Pr = plus_interval(xr, lo_r, hi_r)
        if order == 2:
            fPr = ev.plain.evaluate(Pr, ur)
            jet = cat(fPr, ev.dual.evaluate(Pr, fPr, ur))
        else:
            jet = ev.get("jet3").evaluate(Pr, ur)
        parts = [tuple(a[k * n : (k + 1) * n] for a in jet) for k in range(order)]
        # every derivative's bound in one pass (order n, rows); Picard: hull(0, h f(P));
        # Taylor: the known terms' motions + the next term over P
        b_lo, b_hi = bounds(*jet)
        img_lo, img_hi = _hull0(b_lo, b_hi, image_factors)
        k_lo, k_hi = (known_lo, known_hi) if every else (known_lo[:, rows], known_hi[:, rows])
        img_lo[n:] = rounding.add_down(k_lo, img_lo[n:])
        img_hi[n:] = rounding.add_up(k_hi, img_hi[n:])
        img_lo, img_hi = img_lo.reshape(order, n, -1), img_hi.reshape(order, n, -1)
        inside = (img_lo > lo_r) & (img_hi < hi_r)
        proven = inside.any(axis=0)
        finite = (np.isfinite(b_lo) & np.isfinite(b_hi)).all(axis=0)
        row_ok = proven.all(axis=0) & finite
        if every:
            P, derivatives = Pr, parts
        else:
            for full, part in zip((P, *derivatives), (Pr, *parts), strict=True):
                for a, b in zip(full, part, strict=True):
                    a[:, rows] = b
        ok[rows] = row_ok
        retry = ~row_ok & finite
        if not np.any(retry) or attempt == tries - 1:
            break
        # epsilon inflation of the failing rows around the tightest image
        new_lo, new_hi = _grown(np.minimum(img_lo.max(axis=0), lo_r),
                                np.maximum(img_hi.min(axis=0), hi_r),
                                RETRY_WIDEN * 2.0**attempt)  # fmt: skip
        new_lo = np.where(proven, lo_r, new_lo)
        new_hi = np.where(proven, hi_r, new_hi)
        retry &= np.all(new_hi - new_lo <= limit[:, rows], axis=0)
        if not np.any(retry):
            break
        rows = rows[retry]
        o_lo[:, rows], o_hi[:, rows] = new_lo[:, retry], new_hi[:, retry]
    # rows not `ok`: P and its derivatives belong to a guess that failed (the caller drops them)
    return P, derivatives, ok


def integrate_step(ev: Evaluator, x: Forms, u: Forms, h: float, tries: int, trend=None,
                   order: int = 2, keep: int = 10, widen=FIRST_WIDEN):  # fmt: skip
    """One step of length h: (end forms, box lo (n, B), box hi (n, B), ok (B,), trend)
    where trend = the box over the step of the remainder's derivative (x'' at order 2,
    x''' at order 3; (n, B) pairs: the next step's guess)."""
    n = x[0].shape[0]
    if order == 2:
        known = [ev.plain.evaluate(x, u)]
    else:
        jet = ev.get("jet2").evaluate(x, u)
        known = [tuple(a[k * n : (k + 1) * n] for a in jet) for k in range(2)]
    stacked_known = None if order == 2 else jet
    # the remainder's derivative over P only needs the main correlations: evaluating it on
    # forms with fewer generators costs much less (the jets' work grows with B x W)
    x_cut, u_cut, index = _truncated(x, u, keep) if order == 3 else (x, u, None)
    P, derivatives, ok = _a_priori(ev, x_cut, u_cut, known, h, tries, trend, widen, stacked_known)
    remainder = _expanded(derivatives[-1], index, x[1].shape[-1])
    trend = bounds(*remainder)
    # Taylor terms: a = h f0, b = h^2/2 x''(x0) (order 3), c = remainder factor x (P term);
    # each factor is rounded up (only >= the exact one is needed) and scaled() bounds the
    # products' errors
    factors = _factors(h)
    if order == 2:
        a, b = scaled(known[0], h), None
        c = scaled(remainder, factors[1])
        start = added(x, a)
    else:  # a and b in one pass over the stacked jet
        ab = scaled(stacked_known, _factor_column(factors, 2, n))
        a, b = tuple(v[:n] for v in ab), tuple(v[n:] for v in ab)
        c = scaled(remainder, factors[2])
        start = added(added(x, a), b)
    # whole-step box (module docstring, step 4): x(tau h) = x0 + tau (a + b + Cc)
    # + (tau^2 - tau) b + (tau^k - tau) Cc + tau^k [-c_r, c_r], k = order, Cc = c's generators;
    # the chord start + Cc is the end without c's remainder
    end, chord_r = _added_and_chord(start, c)
    c_generators = (c[0], c[1], np.zeros_like(c[2]))
    # the boxes of x0, the chord, Cc (and b) in one pass
    parts = [x, (end[0], end[1], chord_r), c_generators] + ([] if b is None else [b])
    all_lo, all_hi = bounds(*cat(*parts))
    (x_lo, e_lo, g_lo, bb_lo), (x_hi, e_hi, g_hi, bb_hi) = (
        [v[k * n : (k + 1) * n] for k in range(4)] for v in (all_lo, all_hi))  # fmt: skip
    # min over [0, 1] of tau^2 - tau is -1/4, of tau^3 - tau is -2 / (3 sqrt 3) < 0.385
    dip = 0.25 if order == 2 else 0.385
    bulge_lo = rounding.add_down(-rounding.mul_up(dip, np.maximum(0.0, g_hi)), -c[2])
    bulge_hi = rounding.add_up(rounding.mul_up(dip, np.maximum(0.0, -g_lo)), c[2])
    if b is not None:
        bulge_lo = rounding.add_down(bulge_lo, -rounding.mul_up(0.25, np.maximum(0.0, bb_hi)))
        bulge_hi = rounding.add_up(bulge_hi, rounding.mul_up(0.25, np.maximum(0.0, -bb_lo)))
    p_lo, p_hi = bounds(*P)
    box_lo = np.maximum(rounding.add_down(np.minimum(x_lo, e_lo), bulge_lo), p_lo)
    box_hi = np.minimum(rounding.add_up(np.maximum(x_hi, e_hi), bulge_hi), p_hi)
    return end, box_lo, box_hi, ok, trend
