"""Fused fast path of `network_output_bounds` in optimized mode at Bernstein order 1.

The mathematics of `nn_linear` + `nn_linear_paths.bounds_linear` (zonotope models, the
three-case ReLU law of eq. 6 with the exact chord error, order-1 fits of tanh / sigmoid
neurons, fresh symbols for the fit errors of every hidden layer but the last), written for
few numpy calls per layer, which is what one box and small batches pay for (the general
path spends ~170 calls on one box):

- layout G (columns, boxes, neurons), column 0 the constant: a layer's matmul writes
  straight into the next array, sums over columns reduce the leading axis, and the
  activation scales all of G by one slope per neuron (1 active, 0 inactive, the chord's
  b / (b - a) straddling) instead of gathering and scattering the straddling neurons;
- per-network arrays and rounding constants (W^T, |W|^T, gamma factors) are made once per
  `Network` and cached (`_plan`);
- bounds kept as Z = (-lo, hi): down(c - w) = -up(w - c), so one upward rounding gives both
  ends, and tanh (odd) of both ends needs one libm enclosure;
- the affine map's radius and rounding bound in ONE product. `nn_linear.linear_affine`
  gives rad' = |W| r + accumulated_error(|W| (s + 3 r + e) + |b|) (s: column sums of |G|,
  r: radius, e: fresh-symbol values), i.e. rad' = |W| r + gamma_A (|W| (s + 3 r + e) + |b|)
  + underflow, gamma_A = gamma(n + 3) (1 + 2 gamma(n + C + S + 7)) (taken at the largest
  C + S the layer can see). The activation hands on v = r (1 + 3 gamma_A) + gamma_A (s + e)
  and the map computes q = |W| v + gamma_A |b| with v's coefficients and gamma_A |b| scaled
  by q_factor = 1 + gamma(n_ops + 2) (n_ops: roundings of q on any path), so that the float
  q is an upper bound of the exact value (`rounding.inflate_nonneg`'s bound); the true
  radius is at most q + q_floor (underflows), and |W| times the floors joins the next
  layer's constant (the rounding of lam q: 2 U more in v's radius factor);
- the straddling ReLU neuron's error re-centred at mu / 2 (relu - chord lies in
  [-mu_exact, 0], mu = -lam a the chord at 0, mu_exact <= mu (1 + 4 U) as in `nn_linear`):
  the new constant is the exact 0.5 mu; the radius mu (1/2 + 4 U), the float slop of lam and
  mu (8 U (b - a), `nn_linear`), the rounding of the scaled coefficients and of lam r (as
  `rounding.single_op_error`) are ONE dot product of scaled constants with (b - a, mu, s,
  lam r), an upper bound in floats for the same reason; its ETAs join the next constant;
- the carried radius lam r rounded to nearest (its rounding is in that error) and zeros kept
  exact: a subnormal (from rounding 0 up) would slow the next matmul down tenfold.

So every rounding is still bounded with `shield.reach.rounding` (gamma, inflate_nonneg's
bound, up/down for the ends); the bounds equal `nn_linear`'s up to rounding terms (ulps of
the rounding radii; tests/test_reach_nnone_fast.py). Where this path would need what it does
not do (an invalid box, a non-finite bound, more fresh symbols in a box than the cap), it
returns None and the caller takes the general path, which raises on invalid boxes and turns
non-finite bounds into "unknown".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.interval_propagation import interval_activation, interval_output_map
from shield.reach.nn_linear_fits import fresh_symbols, relu_fit, smooth_fit
from shield.reach.nn_linear_plan import LayerPlan, network_plan

if TYPE_CHECKING:
    from shield.reach.network import Network

__all__ = ["fast_output_bounds"]

#: (-1, 1) over the leading axis: w + (-c, c) = (w - c, w + c)
_SIGNS = np.array([-1.0, 1.0]).reshape(2, 1, 1)
_SIGNS.setflags(write=False)

#: numpy's ufunc methods, called directly (ndarray.sum goes through a Python wrapper)
_add_reduce = np.add.reduce
_min_reduce = np.minimum.reduce
_abs = np.absolute
_multiply = np.multiply
_add = np.add
_empty = np.empty
_matmul = np.matmul
_maximum = np.maximum
_tanh = np.tanh
_minimum = np.minimum


def fast_output_bounds(
    network: Network,
    lo: np.ndarray,
    hi: np.ndarray,
    symbolic: bool,
    cap: int | None,
    n_cells: int,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Sound bounds of the network's outputs over boxes [lo, hi] (*batch, n_inputs).

    Returns (lower, upper) (*batch, n_outputs), or None when the general path must decide:
    an invalid box (wrong shape, non-finite, lo > hi: it raises the error), a non-finite
    intermediate bound, more than `cap` fresh symbols in a box.
    symbolic: fit errors of the hidden layers but the last become fresh symbols; cap: at most
    that many per box and layer (None: no cap); n_cells: sampling steps of tanh / sigmoid fits.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    plan = network_plan(network)
    n = plan.n_inputs
    shape = lo.shape
    if shape != hi.shape or shape[-1:] != (n,) or lo.size == 0:
        return None
    span = hi - lo
    # a finite sum: no inf / nan in lo or hi; min >= 0: lo <= hi
    if not (math.isfinite(_add_reduce(span, None)) and _min_reduce(span, None) >= 0.0):
        return None
    batch = shape[:-1]
    if len(shape) != 2:
        lo, hi = lo.reshape(-1, n), hi.reshape(-1, n)
    layers = plan.layers
    n_boxes = lo.shape[0]
    chunk = plan.chunk
    if n_boxes <= chunk:
        out = _chunk_bounds(layers, lo, hi, symbolic, cap, n_cells)
        if out is None:
            return None
        out_lo, out_hi = out
    else:
        out_lo = _empty((n_boxes, layers[-1].n_out))
        out_hi = np.empty_like(out_lo)
        for start in range(0, n_boxes, chunk):
            part = slice(start, start + chunk)
            out = _chunk_bounds(layers, lo[part], hi[part], symbolic, cap, n_cells)
            if out is None:
                return None
            out_lo[part], out_hi[part] = out
    if network.has_output_map:
        out_lo, out_hi = interval_output_map(network, out_lo, out_hi)
    if len(batch) != 1:
        out_lo, out_hi = out_lo.reshape(batch + (-1,)), out_hi.reshape(batch + (-1,))
    return out_lo, out_hi


def _chunk_bounds(
    layers: tuple[LayerPlan, ...],
    lo: np.ndarray,
    hi: np.ndarray,
    symbolic: bool,
    cap: int | None,
    n_cells: int,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Bounds of the last activation's output for boxes (R, n) (None: see above)."""
    up = rounding.up
    R, n = lo.shape
    first = layers[0]
    N = first.n_out
    # sums (3, R, n): mid; v = gamma_A (|mid| + rad_in) (the box model's column sums, no
    # radius); rad_in, where [mid - rad_in, mid + rad_in] contains [lo, hi] despite mid's
    # rounding
    sums = _empty((3, R, n))
    mid, v_first, rad_in = sums
    _add(lo, hi, mid)
    mid *= 0.5
    _maximum(up(hi - mid), up(mid - lo), out=rad_in)
    _abs(mid, out=v_first)
    v_first += rad_in
    v_first *= first.gamma
    # one product with (W^T | |W|^T): W mid, |W| v and |W| rad_in (and two unused blocks)
    products = (sums.reshape(3 * R, n) @ first.both_columns).reshape(3, R, 2 * N)
    # the box model c = mid, g_i = rad_in[i] e_i through the first affine map: the constant
    # row W mid + b, and row i the products rad_in[i] W[:, i] (one rounding each)
    G = _empty((n + 1, R, N))
    _add(products[0, :, :N], first.bias, G[0])
    _multiply(rad_in.T[:, :, None], first.columns[:, None, :], out=G[1:])
    # rad: the radius q (module docstring)
    rad = products[1, :, N:] + first.gamma_bias
    # sum_i |g_i| = sum_i |fl(rad_in[i] W[j, i])| <= (1 + U) (|W| rad_in)[j] exactly, and the
    # product |W| rad_in has n roundings on any path: n + 2 cover it, and one addition; the
    # true radius is at most q + q_floor
    spread = rad + products[2, :, N:]
    width = rounding.inflate_nonneg(spread, n + 3, n + 5 + first.n_underflow)
    bounds = _bound_from(G[0], width)
    fresh = v = None
    last = len(layers) - 1
    for index in range(last):
        plan = layers[index]
        following = layers[index + 1]
        if index:
            G = _affine(plan, G, v, fresh)
            rad = _matmul(v, plan.abs_columns)
            rad += plan.gamma_bias  # q = |W| v + gamma_bias (module docstring)
            if plan.activation != "affine":
                bounds = _bound(plan, G, rad)
        if plan.activation == "affine":
            v = _identity_v(following, G, rad)
            # no bound checks this layer: an inf or nan in G or rad makes v non-finite
            if not math.isfinite(_add_reduce(v, None)):
                return None
            fresh = None
            continue
        layer_symbolic = symbolic and index < last - 1
        result = _activation(
            plan.activation, following, G, rad, bounds, layer_symbolic, cap, n_cells
        )
        if result is None:
            return None
        G, v, fresh = result
    plan = layers[last]
    if last:
        G = _affine(plan, G, v, fresh)
        rad = _matmul(v, plan.abs_columns)
        rad += plan.gamma_bias
        bounds = _bound(plan, G, rad)
    # any inf or nan makes the sum non-finite (huge finite bounds too: then the general path
    # decides); checked before the activation, which maps infinite bounds to finite ones
    if not math.isfinite(_add_reduce(bounds, None)):
        return None
    return _monotone_image(plan.activation, bounds)


def _monotone_image(name: str, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`interval_activation` of [lo, hi] given as ends = (-lo, hi); tanh (odd): tanh(lo) =
    -tanh(-lo), so one libm enclosure of tanh(ends) gives both bounds."""
    if name != "tanh":
        return interval_activation(name, -ends[0], ends[1])
    upper = _minimum(rounding.libm_enclosure(_tanh(ends))[1], 1.0)
    return -upper[0], upper[1]


def _identity_v(following: LayerPlan, G: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """v for the next affine map when a layer has no activation (no fresh symbols)."""
    v = _add_reduce(_abs(G), axis=0)
    v *= following.gamma
    v += rad * following.radius_factor
    return v


def _affine(
    plan: LayerPlan, G: np.ndarray, v: np.ndarray, fresh: tuple[np.ndarray, np.ndarray] | None
) -> np.ndarray:
    """W @ models + b: G' (C + S, R, n_out); the fresh symbols (owner (S, R), value (S, R))
    become the ordinary rows C.. of G'. The radius: `_radius_sum`."""
    C, R, n_in = G.shape
    n_out = plan.n_out
    S = 0 if fresh is None else fresh[0].shape[0]
    out = _empty((C + S, R, n_out))
    _matmul(G.reshape(C * R, n_in), plan.columns, out=out[:C].reshape(C * R, n_out))
    if S:
        owner, value = fresh  # type: ignore[misc]
        # fresh symbol k of a box: value * W[:, owner] (one rounded product per entry,
        # within gamma_A: the values are part of v)
        _multiply(plan.columns[owner], value[:, :, None], out=out[C:])
    out[0] += plan.bias
    return out


def _bound(plan: LayerPlan, G: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Sound (-lo, hi) (2, R, N): c -+ (sum |g_j| + radius) (nn_linear.linear_bound), q the
    radius of the map `plan`."""
    spread = _add_reduce(_abs(G[1:]), 0)
    # the true radius is at most q + q_floor
    spread += q
    # the sum of at most C terms plus one addition
    n_ops = G.shape[0] + 1
    width = rounding.inflate_nonneg(spread, n_ops, n_ops + 2 + plan.n_underflow)
    return _bound_from(G[0], width)


def _bound_from(centre: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Z (2, R, N) = (-lo, hi) of the outward-rounded [centre - width, centre + width]:
    down(c - w) = -up(w - c), so ONE upward rounding gives both ends."""
    ends = centre * _SIGNS
    ends += width
    return rounding.up(ends)


def _activation(
    name: str,
    following: LayerPlan,
    G: np.ndarray,
    rad: np.ndarray,
    bounds: np.ndarray,
    symbolic: bool,
    cap: int | None,
    n_cells: int,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None] | None:
    """act(models) with order-1 fits, G rewritten in place: (G, v, fresh) for the following
    affine map (v: module docstring). None: a non-finite bound or too many fresh symbols."""
    if name != "relu":
        fit = smooth_fit(name, G, rad, -bounds[0], bounds[1], n_cells)
        if fit is None:
            return None
        _, sub_abs, error, carried = fit
        fresh = None
        if symbolic:
            fresh = fresh_symbols(None, error, cap)
            if fresh is None:
                return None
            v = sub_abs + error
        else:
            carried = rounding.add_up(carried, error)
            v = sub_abs
        # v = r' (1 + 3 gamma_A) + gamma_A (s + e)
        v *= following.gamma
        v += carried * following.radius_factor
        return G, v, fresh
    fit = relu_fit(G, rad, bounds)
    if fit is None:
        return None
    T, fitted = fit
    fresh = None
    if symbolic:
        fresh = fresh_symbols(fitted, T[4], cap)
        if fresh is None:
            return None
        if fresh[0].shape[0] == 0:
            fresh = None
        # v = r' (1 + 3 gamma_A) + gamma_A (s + e)
        coefficients = following.v_coefficients
    else:
        # the error joins the radius: r' = lam r + e, used only in v = r' (1 + 3 gamma_A) +
        # gamma_A s (whose evaluation the next map's q rounding covers)
        coefficients = following.v_coefficients_no_symbols
    v = (coefficients @ T.reshape(5, -1)).reshape(rad.shape)
    return G, v, fresh
