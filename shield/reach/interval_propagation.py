"""Plain interval bound propagation (IBP) through a `Network`, batched and outward-rounded.

Each affine layer is evaluated in centre-radius form, `W [m - r, m + r] + b ⊆ (W m + b) ±
|W| r`, so a layer is two matrix products for the whole batch; the rounding of both products
is bounded with `shield.reach.rounding`. Activations are monotone, so an interval maps to the
interval of its endpoints' images (tanh and sigmoid widened for libm's error).
"""

from __future__ import annotations

import numpy as np

from shield.reach import rounding
from shield.reach.network import Network

__all__ = [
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
    lo, hi = check_box(lo, hi, network.n_inputs)
    for layer in network.layers:
        lo, hi = interval_affine(layer.weight, layer.bias, lo, hi)
        lo, hi = interval_activation(layer.activation, lo, hi)
    return interval_output_map(network, lo, hi)
