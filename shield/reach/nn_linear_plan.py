"""Per-network plans of the fused fast path `nn_linear_fast`: arrays and rounding constants
derived once per `Network` (the derivations are in nn_linear_fast's docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.rounding import ETA, U

if TYPE_CHECKING:
    from shield.reach.network import Layer, Network

__all__ = [
    "CHUNK_BYTES",
    "LayerPlan",
    "NetworkPlan",
    "network_plan",
    "error_coefficients",
    "error_floor",
]

#: Target size of one chunk's model array G (bytes): with the other arrays of a layer it fits
#: the L2 cache (1,000 boxes, CPU time: the 2x64 actor is fastest at 64-96 boxes per chunk,
#: the 2x256 one at 14-32).
CHUNK_BYTES = 2**20

#: mu (1/2 + 4 U): the straddling ReLU error's radius about mu / 2 (exactly representable).
_HALF_KINK = 0.5 + 4.0 * U
#: 8 U: the float chord's slop per unit of b - a (nn_linear).
_SLOP = 8.0 * U


@dataclass(frozen=True, eq=False)
class LayerPlan:
    """Per-layer arrays and rounding constants, made once per network (arrays read-only)."""

    columns: np.ndarray  # W^T (n_in, n_out), contiguous
    both_columns: np.ndarray  # (W^T | |W|^T) (n_in, 2 n_out), contiguous
    abs_columns: np.ndarray  # |W|^T (n_in, n_out), contiguous
    bias: np.ndarray  # (n_out,)
    activation: str
    n_in: int
    n_out: int
    gamma: float  # >= gamma_A of the affine map (nn_linear_fast docstring) * q_factor
    radius_factor: float  # >= (1 + 3 gamma_A) (1 + 2 U) q_factor
    gamma_bias: np.ndarray  # >= (gamma_A |b| + |W| 2 (the previous q_floor)) q_factor
    n_ops: int  # roundings on any path of q = |W| v + gamma_bias (and of v)
    n_underflow: int  # underflows (ETA) of that evaluation and of accumulated_error
    q_floor: float  # the true radius is <= q + q_floor (q = |W| v + gamma_bias)
    v_coefficients: np.ndarray  # (0, 0, gamma_A, radius_factor, gamma_A): v = . T
    v_coefficients_no_symbols: np.ndarray  # (0, 0, gamma_A, radius_factor, radius_factor)


@dataclass(frozen=True, eq=False)
class NetworkPlan:
    layers: tuple[LayerPlan, ...]
    chunk: int  # boxes per chunk
    n_inputs: int


#: Plans by (id(network), input columns), with the network kept to check identity (at most
#: _MAX_PLANS).
_PLANS: dict[tuple[int, int], tuple[Network, NetworkPlan]] = {}
_MAX_PLANS = 32


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def layer_plan(layer: Layer, max_columns: int, previous: LayerPlan | None) -> LayerPlan:
    """max_columns: the most columns (C + S) the layer's input models can have; previous:
    the plan of the layer before (whose radius q this layer's v carries)."""
    n_in = layer.n_inputs
    up = rounding.up
    # accumulated_error(., n_terms = n_in + 2, n_summed = max_columns + 3)'s factor
    # gamma(n_terms + 1) (1 + 2 gamma(n_terms + n_summed + 2)), rounded up
    gamma = float(
        up(rounding.gamma(n_in + 3) * (1.0 + 2.0 * rounding.gamma(n_in + max_columns + 7)))
    )
    # q = |W| v + gamma_bias has n_ops roundings on any path (v: a 5-term dot product); with
    # v's coefficients and gamma_bias scaled by q_factor, the float q is >= the exact
    # unscaled value (inflate_nonneg's bound), but for q_floor
    n_ops = n_in + 7
    q_factor = float(up(1.0 + rounding.gamma(n_ops + 2)))
    # an underflow of a product in v (absolute ETA / 2) reaches q multiplied by |W| row sums
    row_sums = np.sum(layer.abs_weight, axis=1)
    n_underflow = (n_in + 3) * (max_columns + 4) + n_in + 8 + 6 * math.ceil(np.max(row_sums))
    # r (1 + 3 gamma_A); 2 U more for the rounding of lam q, and lam <= 1 (ReLU, tanh,
    # sigmoid slopes)
    radius_factor = float(up(up(1.0 + 3.0 * gamma) * (1.0 + 2.0 * U)))
    gamma_bias = rounding.mul_up(np.abs(layer.bias), gamma)
    if previous is not None:
        # the radius carried in v is the previous q: the true one is <= q + q_floor; a ReLU
        # error is <= its value + _error_floor: |W| ((q_floor + that) (1 + 3 gamma)) <= row
        # sums * 2 (q_floor + that) joins the constant
        floors = 2.0 * (previous.q_floor + error_floor(max_columns))
        gamma_bias = rounding.add_up(gamma_bias, rounding.mul_up(row_sums, floors))
    gamma_v = float(up(gamma * q_factor))
    radius_v = float(up(radius_factor * q_factor))
    return LayerPlan(
        columns=_frozen(layer.weight.T),
        both_columns=_frozen(np.concatenate([layer.weight.T, layer.abs_weight.T], axis=1)),
        abs_columns=_frozen(layer.abs_weight.T),
        bias=layer.bias,
        activation=layer.activation,
        n_in=n_in,
        n_out=layer.n_outputs,
        gamma=gamma_v,
        radius_factor=radius_v,
        gamma_bias=_frozen(rounding.mul_up(gamma_bias, q_factor)),
        n_ops=n_ops,
        n_underflow=n_underflow,
        q_floor=float(n_underflow + 1) * ETA,
        v_coefficients=_frozen(np.array([0.0, 0.0, gamma_v, radius_v, gamma_v])),
        v_coefficients_no_symbols=_frozen(np.array([0.0, 0.0, gamma_v, radius_v, radius_v])),
    )


def network_plan(network: Network, input_columns: int | None = None) -> NetworkPlan:
    """The network's plan (made on first use, then cached) for input models of at most
    `input_columns` columns (constant, monomials and symbols; None: a box's n_inputs + 1)."""
    n = network.n_inputs
    # columns of the input models: constant + inputs (a box), or the given models' columns
    max_columns = n + 1 if input_columns is None else int(input_columns)
    key = (id(network), max_columns)
    cached = _PLANS.get(key)
    if cached is not None and cached[0] is network:
        return cached[1]
    layers = []
    previous = None
    for layer in network.layers:
        previous = layer_plan(layer, max_columns, previous)
        layers.append(previous)
        # then at most one symbol per neuron of every earlier layer
        max_columns += layer.n_outputs
    widest = max(layer.n_outputs for layer in network.layers)
    chunk = min(max(CHUNK_BYTES // (8 * widest * (n + 1 + widest // 4)), 16), 512)
    plan = NetworkPlan(tuple(layers), chunk, n)
    if len(_PLANS) >= _MAX_PLANS:
        _PLANS.clear()
    _PLANS[key] = (network, plan)
    return plan


@cache
def error_coefficients(C: int) -> np.ndarray:
    """Upper bounds of the constants of the straddling ReLU error (C columns) against
    (b - a, mu, s, r') = T[:4] of `_activation`, times 1 + gamma(7): the dot product of
    these four non-negative terms has at most five roundings on any path, so its float value
    is at least the exact unscaled one (`rounding.inflate_nonneg`'s bound)."""
    op = U * (1.0 + 2.0 * rounding.gamma(C + 6))
    up = rounding.up
    scale = float(up(1.0 + rounding.gamma(7)))
    coefficients = np.array(
        [_SLOP, float(up(_HALF_KINK + 0.5 * op)), float(up(2.0 * op)), float(up(op))]
    )
    coefficients = rounding.mul_up(coefficients, scale)
    coefficients.setflags(write=False)
    return coefficients


def error_floor(max_columns: int) -> float:
    """The ETAs of the straddling ReLU error for up to max_columns columns: 4 + 1 (slop,
    shift), C + 5 (single_op_error of C + 4 results), one per product of the dot (4)."""
    return float(max_columns + 14) * ETA
