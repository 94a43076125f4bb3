"""Drivers of the order-1 fast path (`nn_linear`) for `nn_reach`: boxes in cache-sized
chunks to output bounds, and Taylor models of degree <= 1 in and out of nn_linear's layout.
"""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from shield.reach import nn_linear, rounding
from shield.reach.interval_propagation import interval_activation, interval_output_map
from shield.reach.taylor_model import TaylorModel

if TYPE_CHECKING:
    from shield.reach.network import Network
    from shield.reach.nn_reach import NetworkReachSettings

__all__ = ["bounds_linear", "propagate_linear", "CHUNK_BYTES"]

#: Target size of one chunk's model array in the linear fast path (bytes): fits the cache.
CHUNK_BYTES = 2**21


@cache
def _identity(n: int) -> np.ndarray:
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


def _through_layers(
    layers, symbolic: list[bool], models: nn_linear.LinearModels, settings: NetworkReachSettings
) -> nn_linear.LinearModels:
    """Each layer's affine map, then its activation's fit (symbolic[i]: the layer's fit
    errors become symbols)."""
    optimized = settings.mode == "optimized"
    for layer, layer_symbolic in zip(layers, symbolic, strict=True):
        models = nn_linear.linear_affine(layer, models)
        if layer.activation != "affine":
            b_lo, b_hi, finite = nn_linear.linear_bound(models)
            models = nn_linear.linear_activation(
                layer.activation,
                models,
                b_lo,
                b_hi,
                optimized,
                layer_symbolic,
                finite,
                settings.symbol_cap,
                settings.sampling_steps,
            )
    return models


def bounds_linear(
    network: Network, lo: np.ndarray, hi: np.ndarray, settings: NetworkReachSettings
) -> tuple[np.ndarray, np.ndarray]:
    """`network_output_bounds` through `nn_linear` (Bernstein order 1), in chunks of boxes."""
    batch = lo.shape[:-1]
    n = lo.shape[-1]
    flat_lo, flat_hi = lo.reshape(-1, n), hi.reshape(-1, n)
    out_lo = np.empty((flat_lo.shape[0], network.n_outputs))
    out_hi = np.empty_like(out_lo)
    eye = _identity(n)
    hidden = network.layers[:-1]
    # a remainder turned into a symbol helps only if two more affine maps mix it (the symbol
    # of one neuron is otherwise bounded exactly like an interval): not in the last hidden layer
    symbolic = [settings.symbolic and i < len(hidden) - 1 for i in range(len(hidden))]
    widest = max(layer.n_outputs for layer in network.layers)
    chunk_boxes = min(max(CHUNK_BYTES // (8 * widest * (n + 1 + widest // 4)), 8), 512)
    for start in range(0, flat_lo.shape[0], chunk_boxes):
        chunk = slice(start, start + chunk_boxes)
        c_lo, c_hi = flat_lo[chunk], flat_hi[chunk]
        mid = 0.5 * (c_lo + c_hi)
        # [mid - rad, mid + rad] must contain [lo, hi] despite mid's rounding
        rad = np.maximum(rounding.up(c_hi - mid), rounding.up(mid - c_lo))
        # G (boxes, 1 + n columns, n inputs): constant row, then rad_i on the diagonal
        G = np.zeros((mid.shape[0], n + 1, n))
        G[:, 0] = mid
        G[:, 1:] = rad[:, None, :] * eye
        models = nn_linear.LinearModels(G, np.zeros_like(mid))
        models = _through_layers(hidden, symbolic, models, settings)
        last = network.layers[-1]
        b_lo, b_hi, _ = nn_linear.linear_bound(nn_linear.linear_affine(last, models))
        out_lo[chunk], out_hi[chunk] = interval_activation(last.activation, b_lo, b_hi)
    out_lo, out_hi = interval_output_map(network, out_lo, out_hi)
    return out_lo.reshape(batch + (-1,)), out_hi.reshape(batch + (-1,))


def propagate_linear(
    network: Network, input_tm: TaylorModel, settings: NetworkReachSettings
) -> TaylorModel:
    """The layers of `propagate_network` through `nn_linear` (order-1 fits, degree <= 1)."""
    batch = input_tm.shape
    width = input_tm.data.shape[-1]
    # (rows, n_in, width) -> nn_linear's layout (rows, width, n_in)
    G = input_tm.data.reshape((-1,) + batch[-1:] + (width,)).transpose(0, 2, 1).copy()
    # the interval remainder as a centred radius (the centre moves into the constant)
    rem_mid = 0.5 * (input_tm.rem_lo + input_tm.rem_hi)
    rem_rad = np.maximum(
        rounding.up(input_tm.rem_hi - rem_mid), rounding.up(rem_mid - input_tm.rem_lo)
    ).reshape(G.shape[0], G.shape[2])
    G[:, 0] += rem_mid.reshape(G.shape[0], G.shape[2])
    rem_rad = rounding.add_up(rem_rad, rounding.single_op_error(np.abs(G[:, 0]), 1))
    models = nn_linear.LinearModels(G, rem_rad)
    symbolic = [settings.symbolic] * len(network.layers)
    models = _through_layers(network.layers, symbolic, models, settings)
    models = nn_linear.densify(models)
    out_batch = batch[:-1] + (network.n_outputs,)
    data = np.ascontiguousarray(models.G.transpose(0, 2, 1)).reshape(
        out_batch + (models.G.shape[1],)
    )
    rad = models.rad.reshape(out_batch)
    return TaylorModel._unsafe(
        data, input_tm.n_coeffs, -rad, rad.copy(), input_tm.basis, input_tm.degree
    )
