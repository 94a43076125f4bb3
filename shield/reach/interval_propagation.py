"""Plain interval bound propagation (IBP) through a `Network`, batched and outward-rounded.

Each affine layer is evaluated in centre-radius form, `W [m - r, m + r] + b ⊆ (W m + b) ±
|W| r`, so a layer is two matrix products for the whole batch; the rounding of both products
is bounded with `shield.reach.rounding`. Activations are monotone, so an interval maps to the
interval of its endpoints' images (tanh and sigmoid widened for libm's error).

Small batches (up to FUSED_ROWS boxes, the runtime shield's per-step call) take a fused
version of the same bound: the network's W^T and |W|^T cached side by side (the per-network
plan of `nn_linear_plan`), so that W m, |W| r and |W| |m| are ONE matrix product per layer
(stacked rows (m, r, |m|) times (W^T | |W|^T); the unused W r and W |m| blocks cost less than
two more numpy calls), and the box check in three reductions. Same formulas and rounding
bounds (`accumulated_error` holds for a dot product summed in any order); the products may
round differently, so the bounds equal the general ones up to rounding terms.
"""

from __future__ import annotations

import math

import numpy as np

from shield.reach import rounding
from shield.reach.network import Network
from shield.reach.nn_linear_plan import network_plan

#: Boxes up to which `interval_bounds` takes the fused path (larger batches: two products per
#: layer waste less than the stacked one's unused blocks).
FUSED_ROWS = 64

__all__ = [
    "FUSED_ROWS",
    "interval_bounds",
    "interval_affine",
    "interval_activation",
    "interval_output_map",
    "check_box",
]


def check_box(lo: np.ndarray, hi: np.ndarray, n_inputs: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate an input box (*batch, n_inputs): finite, same shape, lo <= hi; float64 copies."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != hi.shape:
        raise ValueError(f"box lower shape {lo.shape} differs from upper shape {hi.shape}")
    if lo.shape[-1:] != (n_inputs,):
        raise ValueError(f"box has shape {lo.shape}, the network takes {n_inputs} inputs")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("box has a non-finite bound")
    if np.any(lo > hi):
        index = np.argwhere(lo > hi)[0].tolist()
        raise ValueError(f"box has lower > upper at index {index}")
    return lo, hi


def interval_affine(
    weight: np.ndarray, bias: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded enclosure of `{W x + b : lo <= x <= hi}`.

    lo, hi: (*batch, n_in); returns (lower, upper), each (*batch, n_out).
    """
    n_in = weight.shape[1]
    mid = 0.5 * (lo + hi)
    # r >= max(hi - m, m - lo): [m - r, m + r] contains [lo, hi] despite m's rounding
    rad = rounding.up(np.maximum(hi - mid, mid - lo))
    out_mid = mid @ weight.T + bias
    abs_weight = np.abs(weight)
    # |W| r (the radius) and |W| |m| + |b| (the magnitude that bounds out_mid's rounding)
    out_rad = rad @ abs_weight.T
    magnitude = np.abs(mid) @ abs_weight.T + np.abs(bias)
    slack = rounding.sum_up(
        out_rad,
        rounding.accumulated_error(out_rad, n_in, 1),
        rounding.accumulated_error(magnitude, n_in + 1, 1),
    )
    return rounding.down(out_mid - slack), rounding.up(out_mid + slack)


def interval_activation(name: str, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward enclosure of a monotone activation's image of [lo, hi] (elementwise)."""
    if name == "relu":
        return np.maximum(lo, 0.0), np.maximum(hi, 0.0)
    if name == "tanh":
        return np.maximum(rounding.libm_enclosure(np.tanh(lo))[0], -1.0), np.minimum(
            rounding.libm_enclosure(np.tanh(hi))[1], 1.0
        )
    if name == "sigmoid":
        # sigmoid(y) = 1/2 + tanh(y / 2) / 2
        t_lo = rounding.libm_enclosure(np.tanh(rounding.mul_down(0.5, lo)))[0]
        t_hi = rounding.libm_enclosure(np.tanh(rounding.mul_up(0.5, hi)))[1]
        s_lo = rounding.add_down(0.5, rounding.mul_down(0.5, t_lo))
        s_hi = rounding.add_up(0.5, rounding.mul_up(0.5, t_hi))
        return np.maximum(s_lo, 0.0), np.minimum(s_hi, 1.0)
    return lo, hi


def interval_output_map(
    network: Network, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Outward enclosure of `scale * ([lo, hi] - offset)`."""
    if not network.has_output_map:
        return lo, hi
    shifted_lo = rounding.down(lo - network.output_offset)
    shifted_hi = rounding.up(hi - network.output_offset)
    return rounding.interval_scale(network.output_scale, shifted_lo, shifted_hi)


def interval_bounds(
    network: Network, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sound output bounds over the input box [lo, hi], both (*batch, n_inputs).

    Returns (lower, upper), each (*batch, n_outputs). Raises ValueError on an invalid box.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    shape = lo.shape
    n = network.n_inputs
    if shape == hi.shape and shape[-1:] == (n,) and 0 < lo.size <= FUSED_ROWS * n:
        span = hi - lo
        # a finite sum: no inf / nan in lo or hi (nor a huge box); min >= 0: lo <= hi
        if math.isfinite(np.add.reduce(span, None)) and np.minimum.reduce(span, None) >= 0.0:
            return _fused_bounds(network, lo.reshape(-1, n), hi.reshape(-1, n), shape[:-1])
    lo, hi = check_box(lo, hi, n)
    for layer in network.layers:
        lo, hi = interval_affine(layer.weight, layer.bias, lo, hi)
        lo, hi = interval_activation(layer.activation, lo, hi)
    return interval_output_map(network, lo, hi)


def _fused_bounds(
    network: Network, lo: np.ndarray, hi: np.ndarray, batch: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """`interval_bounds` for boxes (R, n) (valid), one stacked product per layer."""
    up = rounding.up
    for layer, plan in zip(network.layers, network_plan(network).layers, strict=True):
        R, n_in = lo.shape
        N = plan.n_out
        stacked = np.empty((3, R, n_in))
        mid, rad, abs_mid = stacked
        # m = (lo + hi) / 2; r >= max(hi - m, m - lo): [m - r, m + r] contains [lo, hi]
        np.add(lo, hi, out=mid)
        mid *= 0.5
        np.maximum(hi - mid, mid - lo, out=rad)
        rad[...] = up(rad)
        np.absolute(mid, out=abs_mid)
        products = (stacked.reshape(3 * R, n_in) @ plan.both_columns).reshape(3, R, 2 * N)
        out_mid = products[0, :, :N] + plan.bias
        # |W| r (the radius) and |W| |m| + |b| (the magnitude that bounds out_mid's rounding)
        out_rad = products[1, :, N:]
        magnitude = products[2, :, N:] + np.absolute(plan.bias)
        slack = rounding.sum_up(
            out_rad,
            rounding.accumulated_error(out_rad, n_in, 1),
            rounding.accumulated_error(magnitude, n_in + 1, 1),
        )
        lo, hi = interval_activation(
            layer.activation, rounding.down(out_mid - slack), up(out_mid + slack)
        )
    lo, hi = interval_output_map(network, lo, hi)
    if len(batch) != 1:
        lo, hi = lo.reshape(batch + (-1,)), hi.reshape(batch + (-1,))
    return lo, hi
