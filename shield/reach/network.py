"""The internal feed-forward network that every loader produces and every bounder consumes.

A `Network` is a chain of dense layers `x -> act(W x + b)` followed by the POLAR output map
`u = scale * (NN(x) - offset)` (POLAR's text format carries `offset` and `scale`; other
formats load with offset 0 and scale 1). Arrays are float64, finite and read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ACTIVATIONS",
    "Layer",
    "Network",
    "NetworkFormatError",
    "network_forward",
    "random_network",
]

#: Activation names of a layer ("affine" = no activation).
ACTIVATIONS = ("relu", "tanh", "sigmoid", "affine")


class NetworkFormatError(ValueError):
    """A network file or object that cannot be turned into a `Network` (says file and why)."""


def _frozen_array(values: object, name: str, ndim: int) -> np.ndarray:
    """A read-only float64 copy of `values`, checked for dimension and finiteness."""
    try:
        array = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise NetworkFormatError(f"{name}: not numeric ({error})") from None
    if array.ndim != ndim:
        raise NetworkFormatError(f"{name}: expected {ndim}-d array, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0].tolist()
        raise NetworkFormatError(f"{name}: non-finite value at index {bad}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Layer:
    """One dense layer `act(weight @ x + bias)`.

    weight: (n_out, n_in) float64; bias: (n_out,) float64; activation in `ACTIVATIONS`.
    """

    weight: np.ndarray
    bias: np.ndarray
    activation: str = "affine"

    def __post_init__(self) -> None:
        weight = _frozen_array(self.weight, "layer weight", 2)
        bias = _frozen_array(self.bias, "layer bias", 1)
        if bias.shape[0] != weight.shape[0]:
            raise NetworkFormatError(
                f"layer bias has {bias.shape[0]} entries, weight has {weight.shape[0]} rows"
            )
        if weight.shape[0] == 0 or weight.shape[1] == 0:
            raise NetworkFormatError(f"layer weight has an empty shape {weight.shape}")
        activation = str(self.activation).lower()
        if activation not in ACTIVATIONS:
            raise NetworkFormatError(
                f"unsupported activation {self.activation!r} (allowed: {', '.join(ACTIVATIONS)})"
            )
        object.__setattr__(self, "weight", weight)
        object.__setattr__(self, "bias", bias)
        object.__setattr__(self, "activation", activation)
        abs_weight = np.abs(weight)
        abs_weight.setflags(write=False)
        object.__setattr__(self, "_abs_weight", abs_weight)

    @property
    def abs_weight(self) -> np.ndarray:
        """|weight| (n_out, n_in), computed once (bounders use it on every call)."""
        return self._abs_weight  # type: ignore[attr-defined]

    @property
    def n_inputs(self) -> int:
        return int(self.weight.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.weight.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Layer):
            return NotImplemented
        return (
            self.activation == other.activation
            and np.array_equal(self.weight, other.weight)
            and np.array_equal(self.bias, other.bias)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Network:
    """A chain of `Layer`s plus the output map `u = output_scale * (NN(x) - output_offset)`.

    output_offset, output_scale: (n_outputs,) float64 (scalars are broadcast).
    """

    layers: tuple[Layer, ...]
    output_offset: np.ndarray = field(default_factory=lambda: np.zeros(0))
    output_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        layers = tuple(self.layers)
        if not layers:
            raise NetworkFormatError("network has no layers")
        for index, layer in enumerate(layers):
            if not isinstance(layer, Layer):
                raise NetworkFormatError(f"layer {index} is a {type(layer).__name__}, not Layer")
            if index and layer.n_inputs != layers[index - 1].n_outputs:
                raise NetworkFormatError(
                    f"layer {index} takes {layer.n_inputs} inputs but layer {index - 1} "
                    f"gives {layers[index - 1].n_outputs}"
                )
        n_out = layers[-1].n_outputs
        maps = {}
        for name, default in (("output_offset", 0.0), ("output_scale", 1.0)):
            raw = np.asarray(getattr(self, name), dtype=np.float64)
            if raw.size == 0:
                raw = np.full(n_out, default)
            elif raw.size == 1:
                raw = np.full(n_out, float(raw.reshape(-1)[0]))
            maps[name] = _frozen_array(raw.reshape(-1), name, 1)
            if maps[name].shape[0] != n_out:
                raise NetworkFormatError(
                    f"{name} has {maps[name].shape[0]} entries for {n_out} outputs"
                )
        object.__setattr__(self, "layers", layers)
        object.__setattr__(self, "output_offset", maps["output_offset"])
        object.__setattr__(self, "output_scale", maps["output_scale"])
        object.__setattr__(
            self,
            "_has_output_map",
            bool(np.any(maps["output_offset"] != 0.0) or np.any(maps["output_scale"] != 1.0)),
        )

    @property
    def n_inputs(self) -> int:
        return self.layers[0].n_inputs

    @property
    def n_outputs(self) -> int:
        return self.layers[-1].n_outputs

    @property
    def has_output_map(self) -> bool:
        """False when the output map is the identity (offset 0, scale 1)."""
        return self._has_output_map  # type: ignore[attr-defined]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Network):
            return NotImplemented
        return (
            len(self.layers) == len(other.layers)
            and all(a == b for a, b in zip(self.layers, other.layers, strict=True))
            and np.array_equal(self.output_offset, other.output_offset)
            and np.array_equal(self.output_scale, other.output_scale)
        )

    __hash__ = None  # type: ignore[assignment]

    def describe(self) -> str:
        """A one-line summary, e.g. `8 -> 64 relu -> 64 relu -> 4 tanh`."""
        parts = [str(self.n_inputs)] + [f"{la.n_outputs} {la.activation}" for la in self.layers]
        return " -> ".join(parts)


def apply_activation(name: str, values: np.ndarray) -> np.ndarray:
    """The activation `name` applied elementwise to a float array (a new array)."""
    if name == "relu":
        return np.maximum(values, 0.0)
    if name == "tanh":
        return np.tanh(values)
    if name == "sigmoid":
        # sigmoid(y) = (1 + tanh(y / 2)) / 2: no overflow for large |y|
        return 0.5 + 0.5 * np.tanh(0.5 * values)
    return values


def network_forward(network: Network, x: np.ndarray) -> np.ndarray:
    """The network's output map applied to inputs x (*batch, n_inputs) -> (*batch, n_outputs).

    Plain floating-point evaluation (for simulation and for checking enclosures).
    """
    values = np.asarray(x, dtype=np.float64)
    if values.shape[-1:] != (network.n_inputs,):
        raise ValueError(f"input has shape {values.shape}, expected (..., {network.n_inputs})")
    for layer in network.layers:
        values = apply_activation(layer.activation, values @ layer.weight.T + layer.bias)
    if network.has_output_map:
        # u = scale * (NN(x) - offset)
        values = network.output_scale * (values - network.output_offset)
    return values


def random_network(
    seed: int,
    sizes: tuple[int, ...],
    activations: tuple[str, ...],
    *,
    gain: float = 1.0,
) -> Network:
    """A seeded random network (for tests and benchmarks): He/Glorot-like weights, small biases.

    sizes: (n_inputs, width_1, ..., n_outputs); activations: one per layer.
    """
    if len(activations) != len(sizes) - 1:
        raise ValueError(f"{len(sizes) - 1} layers need as many activations")
    rng = np.random.default_rng(seed)
    layers = []
    for n_in, n_out, activation in zip(sizes[:-1], sizes[1:], activations, strict=True):
        scale = gain * np.sqrt(2.0 / n_in)
        weight = rng.normal(0.0, scale, size=(n_out, n_in))
        bias = rng.normal(0.0, 0.1, size=n_out)
        layers.append(Layer(weight, bias, activation))
    return Network(tuple(layers))
