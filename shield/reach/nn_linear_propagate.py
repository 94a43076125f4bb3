"""Fused fast path of `propagate_network` in optimized mode at Bernstein order 1.

What the runtime shield calls on every verification step (shield.runtime.fast_controls,
network_controls): linear Taylor models (degree <= 1: constant, monomials and symbols, every
non-constant column ranging over [-1, 1]) of a few rows (1-16) through the network, returning
the output models with the fit errors as new symbols. The general order-1 path
(`nn_linear_paths.propagate_linear`) spends ~0.5 ms on one row of the 8-64-64-4 policy in
numpy calls; this one runs NNONE's fused layer steps (`nn_linear_fast`: layout G (columns,
rows, neurons), per-network constants cached in `nn_linear_plan`) on the models themselves.

Layout and symbols are those of `propagate_linear`: output data (*batch, n_outputs, C + S)
with columns 0..C-1 the input's (constant, monomials, input symbols), then each layer's new
symbols, in layer order; within a layer and row the fitted neurons' symbols are consecutive
in neuron order (S_layer = the largest count in a row; shorter rows padded with zero columns).
Every layer's fit errors become symbols when `symbolic` (the last layer's too, as the general
path). Remainder: the symmetric [-rad, rad].

Error bounds (the derivations of `nn_linear_fast`'s docstring, with a model instead of a box
at the input; U = 2^-53, ETA = 2^-1074):

- input: the remainder [l, h] is re-centred, m = fl((l + h) / 2) joins the constant and
  r0 = max(up(h - m), up(m - l)) + single_op_error(|c0 + m|, 1) (as `propagate_linear`), so
  the model c + sum g_j z_j + [-r0, r0] contains the input model's values;
- the first affine map: v0 = r0 (1 + 3 gamma_A)(1 + 2 U) q_factor + gamma_A q_factor s0 (s0 =
  the float column sums of |G|, covered by gamma_A's n_summed = C + 3), the plan made for
  C input columns (`network_plan(network, C)`: gamma_A = gamma(n + 3)(1 + 2 gamma(n + C + 7))
  and the floors at the most columns a layer can see, C plus one symbol per earlier neuron);
  from there on every layer is `nn_linear_fast`'s (affine q = |W| v + gamma_bias, the true
  radius <= q + q_floor; the ReLU chord error e, true <= e + error_floor(C));
- the last layer (no following map to absorb floors), radius of the output models:
  affine: up(q + q_floor); ReLU: up(lam r + (q_floor + error_floor(C))) with the fit errors
  as symbols (lam <= 1; lam r's rounding is inside e), or up(up(lam r + e) + floors), and
  exactly 0 for stably inactive neurons (the model is 0: lam = 0, no error);
  tanh / sigmoid: up(up(|lam| q) + up(|lam| q_floor)) (+ e when not symbolic; e an upper
  bound from `rounding` helpers, see `nn_linear_fits.smooth_fit`).
So every rounding is bounded with `shield.reach.rounding`; the models equal the general
path's up to rounding terms (tests/test_reach_nn2_propagate.py). Where this path does not
decide (a non-finite input or intermediate bound, more fresh symbols in a row than the cap, a
layout it does not know) it returns None and `propagate_network` takes the general path.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.nn_linear_fast import _activation, _affine, _bound, _identity_v
from shield.reach.nn_linear_fits import fresh_symbols, relu_fit, smooth_fit
from shield.reach.nn_linear_plan import error_floor, network_plan

if TYPE_CHECKING:
    from shield.reach.network import Network

__all__ = ["fast_propagate"]

_add_reduce = np.add.reduce
_abs = np.absolute
_matmul = np.matmul

#: activations this path knows (others: the general path)
_KNOWN = frozenset({"relu", "tanh", "sigmoid", "affine"})


def fast_propagate(
    network: Network,
    data: np.ndarray,
    rem_lo: np.ndarray,
    rem_hi: np.ndarray,
    symbolic: bool,
    cap: int | None,
    n_cells: int,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The layers of `propagate_network` (order-1 fits, optimized mode) on linear models.

    data: (*batch, n_inputs, C) the input models' coefficients (column 0 the constant, every
    other column a monomial or symbol over [-1, 1]); rem_lo, rem_hi: (*batch, n_inputs).
    Returns (data', rad): data' (*batch, n_outputs, C + S) (module docstring), rad
    (*batch, n_outputs) the remainder radius ([-rad, rad]); no output map. None: the general
    path decides (non-finite input or bound, a row with more than `cap` fresh symbols).
    symbolic: fit errors become new symbols; n_cells: sampling steps of tanh / sigmoid fits.
    """
    n = network.n_inputs
    shape = data.shape
    if data.ndim < 2 or shape[-2] != n or data.size == 0:
        return None
    if any(layer.activation not in _KNOWN for layer in network.layers):
        return None
    # any inf or nan makes a sum non-finite (huge finite inputs too: the general path decides)
    if not (
        math.isfinite(_add_reduce(data, None))
        and math.isfinite(_add_reduce(rem_lo, None))
        and math.isfinite(_add_reduce(rem_hi, None))
    ):
        return None
    batch = shape[:-2]
    C = shape[-1]
    R = data.size // (n * C)
    plan = network_plan(network, C)
    layers = plan.layers
    first = layers[0]
    # G (C, R, n): the models in nn_linear_fast's layout (a copy: it is rewritten in place)
    G = data.reshape(R, n, C).transpose(2, 0, 1).copy()
    rem_lo, rem_hi = rem_lo.reshape(R, n), rem_hi.reshape(R, n)
    # the interval remainder as a centred radius (the centre moves into the constant)
    rem_mid = 0.5 * (rem_lo + rem_hi)
    rad = np.maximum(rounding.up(rem_hi - rem_mid), rounding.up(rem_mid - rem_lo))
    G[0] += rem_mid
    rad = rounding.add_up(rad, rounding.single_op_error(_abs(G[0]), 1))
    # v0 = r0 (1 + 3 gamma_A)(1 + 2 U) q_factor + gamma_A q_factor s0
    v = _add_reduce(_abs(G), axis=0)
    v *= first.gamma
    v += rad * first.radius_factor
    fresh = None
    last = len(layers) - 1
    for index, layer in enumerate(layers):
        G = _affine(layer, G, v, fresh)
        q = _matmul(v, layer.abs_columns)
        q += layer.gamma_bias  # the true radius is <= q + q_floor
        if index == last:
            break
        following = layers[index + 1]
        if layer.activation == "affine":
            v = _identity_v(following, G, q)
            fresh = None
            continue
        bounds = _bound(layer, G, q)
        result = _activation(layer.activation, following, G, q, bounds, symbolic, cap, n_cells)
        if result is None:
            return None
        G, v, fresh = result
    out = _last_activation(layers[last], G, q, symbolic, cap, n_cells)
    if out is None:
        return None
    G, fresh, rad = out
    # any inf or nan makes the sum non-finite: the general path decides
    if not (math.isfinite(_add_reduce(G, None)) and math.isfinite(_add_reduce(rad, None))):
        return None
    return _densify(G, fresh, rad, batch)


def _last_activation(
    layer, G: np.ndarray, q: np.ndarray, symbolic: bool, cap: int | None, n_cells: int
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | np.ndarray | None, np.ndarray] | None:
    """act(models) of the last layer, G rewritten in place: (G, fresh, rad) with rad the
    output models' remainder radius (the floors included: no later map absorbs them); fresh
    as `_densify` takes it."""
    name = layer.activation
    floor = layer.q_floor
    if name == "affine":
        return G, None, rounding.add_up(q, floor)
    bounds = _bound(layer, G, q)
    if name == "relu":
        C = G.shape[0]
        fit = relu_fit(G, q, bounds)
        if fit is None:
            return None
        T, fitted = fit
        # lam <= 1: lam (q + q_floor) <= lam q + q_floor; the error's ETAs: error_floor(C);
        # stably inactive neurons (lam = 0) stay exactly 0
        floors = floor + error_floor(C)
        live = (bounds[0] <= 0.0) | (bounds[1] > 0.0)
        if symbolic:
            fresh = fresh_symbols(fitted, T[4], cap)
            if fresh is None:
                return None
            if fresh[0].shape[0] == 0:
                fresh = None
            return G, fresh, rounding.add_up(T[3], floors) * live
        return G, None, rounding.add_up(rounding.add_up(T[3], T[4]), floors) * live
    fit = smooth_fit(name, G, q, -bounds[0], bounds[1], n_cells)
    if fit is None:
        return None
    lam, _, error, carried = fit
    # |lam| (q + q_floor) <= up(|lam| q) + up(|lam| q_floor)
    carried = rounding.add_up(carried, rounding.mul_up(_abs(lam), floor))
    if symbolic:
        if cap is not None and cap < error.shape[-1]:
            return None
        # every neuron a symbol: neuron k of a row owns new column k (the error (R, N))
        return G, error, carried
    return G, None, rounding.add_up(carried, error)


def _densify(
    G: np.ndarray,
    fresh: tuple[np.ndarray, np.ndarray] | np.ndarray | None,
    rad: np.ndarray,
    batch: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """(data (*batch, N, C + S), rad (*batch, N)) from G (C, R, N) and the last layer's
    sparse fresh symbols: (owner (S, R), value (S, R); padding value 0), or an (R, N) array
    (every neuron its own new column, S = N)."""
    C, R, N = G.shape
    if isinstance(fresh, np.ndarray):
        data = np.zeros((R, N, C + N))
        data[:, :, :C] = G.transpose(1, 2, 0)
        neurons = np.arange(N)
        data[:, neurons, C + neurons] = fresh
        return data.reshape(batch + (N, C + N)), rad.reshape(batch + (N,))
    S = 0 if fresh is None else fresh[0].shape[0]
    data = np.empty((R, N, C + S))
    data[:, :, :C] = G.transpose(1, 2, 0)
    if S:
        owner, value = fresh  # type: ignore[misc]
        block = data[:, :, C:]
        block[...] = 0.0
        rows = np.broadcast_to(np.arange(R), (S, R))
        ranks = np.broadcast_to(np.arange(S)[:, None], (S, R))
        # rank k of row r is owned by one neuron (or padding: value 0 written to a column
        # no neuron of that row owns)
        block[rows, owner, ranks] = value
    return data.reshape(batch + (N, C + S)), rad.reshape(batch + (N,))
