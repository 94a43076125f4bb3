"""Load a `Network` from POLAR text, ONNX or torch files (see `load_network`).

- POLAR text (shared/benchmarks/README.md): whitespace-separated tokens
  `n_in n_out H w_1..w_H act_1..act_{H+1}`, then per layer and per neuron its weights and its
  bias, then `offset scale`. Activations ReLU | sigmoid | tanh | Affine.
- ONNX: a single chain of Gemm, MatMul, Add/Sub/Mul/Div by constants, Relu, Tanh, Sigmoid
  (and shape-only Flatten/Reshape/Identity). Constant Add/Sub/Mul/Div are folded into the
  neighbouring affine map (an input `Sub 1.0` becomes part of the first layer's bias); two
  matrix products without an activation between them stay two layers (the second "affine").
- torch: a file saved with `torch.save` holding an nn.Sequential of Linear and
  ReLU/Tanh/Sigmoid/Identity modules, a state_dict of Linear layers (`*.weight`, `*.bias`, in
  order) with the activations given by the `activations=` argument, or a dict
  `{"state_dict": ..., "activations": [...], "output_offset": ..., "output_scale": ...}`.
  Files are read with `torch.load(weights_only=True)` (no arbitrary code from pickles).

Every failure raises `NetworkFormatError` naming the file and what is wrong.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shield.reach.network import Layer, Network, NetworkFormatError

__all__ = [
    "load_network",
    "load_polar_text",
    "load_onnx",
    "load_torch",
    "network_from_torch",
    "network_to_polar_text",
]

FORMATS = ("polar", "onnx", "torch")
_POLAR_ACTIVATIONS = {"relu": "relu", "sigmoid": "sigmoid", "tanh": "tanh", "affine": "affine"}
_POLAR_NAMES = {"relu": "ReLU", "sigmoid": "sigmoid", "tanh": "tanh", "affine": "Affine"}


def load_network(
    path: str | Path, format: str | None = None, *, activations: Sequence[str] | None = None
) -> Network:
    """Read the network in `path`; `format` in FORMATS, or None to guess from the file name.

    `activations` (one name per Linear layer) is needed only for a bare torch state_dict.
    """
    path = Path(path)
    if format is None:
        suffix = path.suffix.lower()
        format = {".onnx": "onnx", ".pt": "torch", ".pth": "torch"}.get(suffix, "polar")
    if format not in FORMATS:
        raise NetworkFormatError(f"{path}: unknown format {format!r} (allowed: {FORMATS})")
    if not path.is_file():
        raise NetworkFormatError(f"{path}: no such file")
    if format == "polar":
        return load_polar_text(path)
    if format == "onnx":
        return load_onnx(path)
    return load_torch(path, activations=activations)


# ----------------------------------------------------------------------------- POLAR text


def load_polar_text(path: str | Path) -> Network:
    """Parse a POLAR text network file (format in the module docstring)."""
    path = Path(path)
    try:
        tokens = path.read_text(encoding="utf-8").split()
    except (OSError, UnicodeDecodeError) as error:
        raise NetworkFormatError(f"{path}: cannot read ({error})") from None
    try:
        return _parse_polar_tokens(tokens)
    except NetworkFormatError as error:
        raise NetworkFormatError(f"{path}: {error}") from None


def _parse_polar_tokens(tokens: list[str]) -> Network:
    position = 0

    def take(what: str) -> str:
        nonlocal position
        if position >= len(tokens):
            raise NetworkFormatError(f"truncated: file ends where {what} was expected")
        token = tokens[position]
        position += 1
        return token

    def take_int(what: str) -> int:
        token = take(what)
        try:
            value = int(token)
        except ValueError:
            raise NetworkFormatError(
                f"token {position}: {what} {token!r} is not an integer"
            ) from None
        if value < 0 or (value == 0 and what != "number of hidden layers"):
            raise NetworkFormatError(f"token {position}: {what} {value} must be positive")
        return value

    n_inputs = take_int("number of inputs")
    n_outputs = take_int("number of outputs")
    n_hidden = take_int("number of hidden layers")
    widths = [take_int(f"width of hidden layer {i + 1}") for i in range(n_hidden)]
    names = []
    for i in range(n_hidden + 1):
        token = take(f"activation of layer {i + 1}")
        if token.lower() not in _POLAR_ACTIVATIONS:
            raise NetworkFormatError(
                f"token {position}: unsupported activation {token!r} of layer {i + 1} "
                "(allowed: ReLU, sigmoid, tanh, Affine)"
            )
        names.append(_POLAR_ACTIVATIONS[token.lower()])
    sizes = [n_inputs, *widths, n_outputs]
    n_numbers = sum((sizes[i] + 1) * sizes[i + 1] for i in range(n_hidden + 1)) + 2
    numbers_text = tokens[position : position + n_numbers]
    if len(numbers_text) < n_numbers:
        raise NetworkFormatError(
            f"truncated: {n_numbers} numbers (weights, biases, offset, scale) expected "
            f"after the header, found {len(numbers_text)}"
        )
    if len(tokens) > position + n_numbers:
        raise NetworkFormatError(
            f"{len(tokens) - position - n_numbers} unexpected tokens after the scale "
            "(wrong layer sizes in the header?)"
        )
    try:
        numbers = np.array([float(t) for t in numbers_text])
    except ValueError as error:
        raise NetworkFormatError(f"a weight is not a number ({error})") from None
    if not np.all(np.isfinite(numbers)):
        index = int(np.argmin(np.isfinite(numbers)))
        raise NetworkFormatError(f"token {position + index + 1}: non-finite number")
    layers = []
    start = 0
    for i in range(n_hidden + 1):
        n_in, n_out = sizes[i], sizes[i + 1]
        block = numbers[start : start + (n_in + 1) * n_out].reshape(n_out, n_in + 1)
        start += (n_in + 1) * n_out
        layers.append(Layer(block[:, :n_in], block[:, n_in], names[i]))
    offset, scale = numbers[start], numbers[start + 1]
    return Network(tuple(layers), output_offset=offset, output_scale=scale)


def network_to_polar_text(network: Network) -> str:
    """The POLAR text form of `network` (needs a scalar output offset and scale)."""
    if np.ptp(network.output_offset) != 0.0 or np.ptp(network.output_scale) != 0.0:
        raise ValueError("POLAR text holds one offset and one scale for all outputs")
    lines = [str(network.n_inputs), str(network.n_outputs), str(len(network.layers) - 1)]
    lines += [str(layer.n_outputs) for layer in network.layers[:-1]]
    lines += [_POLAR_NAMES[layer.activation] for layer in network.layers]
    for layer in network.layers:
        block = np.concatenate([layer.weight, layer.bias[:, None]], axis=1)
        lines += [repr(float(v)) for v in block.reshape(-1)]
    lines += [repr(float(network.output_offset[0])), repr(float(network.output_scale[0]))]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- affine chain


class _ChainBuilder:
    """Collects a chain `affine, activation, affine, ...` into layers.

    The pending affine map is `x -> weight @ x + bias`; `weight is None` means "identity so
    far" (only constant shifts/scales seen since the last layer).
    """

    def __init__(self) -> None:
        self.layers: list[Layer] = []
        self.width: int | None = None
        self.weight: np.ndarray | None = None
        self.bias: np.ndarray | None = None
        self.diagonal: np.ndarray | None = None  # pending elementwise scale when weight is None

    def _pending_shift(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        diagonal = np.ones(width) if self.diagonal is None else self.diagonal
        bias = np.zeros(width) if self.bias is None else self.bias
        return np.broadcast_to(diagonal, (width,)).copy(), np.broadcast_to(bias, (width,)).copy()

    def matrix(self, matrix: np.ndarray, bias: np.ndarray | None) -> None:
        """Apply `x -> matrix @ x + bias` (matrix (n_out, n_in))."""
        if self.weight is not None:
            self.flush("affine")
        n_out, n_in = matrix.shape
        if self.width is not None and self.width != n_in:
            raise NetworkFormatError(f"matrix takes {n_in} inputs, previous stage has {self.width}")
        diagonal, shift = self._pending_shift(n_in)
        # M (D x + s) + c = (M D) x + (M s + c)
        self.weight = matrix * diagonal[None, :]
        self.bias = matrix @ shift + (np.zeros(n_out) if bias is None else bias)
        self.diagonal = None
        self.width = n_out

    def shift(self, constant: np.ndarray) -> None:
        """Apply `x -> x + constant`."""
        self.bias = constant if self.bias is None else self.bias + constant

    def scale(self, constant: np.ndarray) -> None:
        """Apply `x -> constant * x` (elementwise)."""
        if self.weight is not None:
            self.weight = self.weight * np.reshape(constant, (-1, 1))
        else:
            self.diagonal = constant if self.diagonal is None else self.diagonal * constant
        if self.bias is not None:
            self.bias = self.bias * constant

    def flush(self, activation: str) -> None:
        """Close the pending affine map into a layer with `activation`."""
        if self.weight is None:
            if self.width is None:
                raise NetworkFormatError(f"{activation} before any Gemm/MatMul/Linear layer")
            # an activation straight after another one: identity affine map
            diagonal, shift = self._pending_shift(self.width)
            self.weight, self.bias = np.diag(diagonal), shift
        self.layers.append(
            Layer(self.weight, np.broadcast_to(self.bias, (self.width,)), activation)
        )
        self.weight = self.bias = self.diagonal = None

    def finish(self) -> tuple[Layer, ...]:
        if self.weight is not None:
            self.flush("affine")
        elif self.bias is not None or self.diagonal is not None:
            if self.width is None:
                raise NetworkFormatError("no Gemm/MatMul/Linear layer found")
            self.flush("affine")
        if not self.layers:
            raise NetworkFormatError("no Gemm/MatMul/Linear layer found")
        return tuple(self.layers)


# ----------------------------------------------------------------------------- ONNX


def load_onnx(path: str | Path) -> Network:
    """Read an ONNX chain network (supported operators in the module docstring)."""
    import onnx
    from onnx import numpy_helper

    path = Path(path)
    try:
        model = onnx.load(str(path))
    except Exception as error:  # onnx raises DecodeError and friends: all mean "not ONNX"
        raise NetworkFormatError(f"{path}: not a readable ONNX model ({error})") from None
    try:
        return _onnx_chain(model.graph, numpy_helper)
    except NetworkFormatError as error:
        raise NetworkFormatError(f"{path}: {error}") from None


def _onnx_chain(graph: Any, numpy_helper: Any) -> Network:
    constants = {t.name: numpy_helper.to_array(t).astype(np.float64) for t in graph.initializer}
    data_inputs = [i.name for i in graph.input if i.name not in constants]
    if len(data_inputs) != 1:
        raise NetworkFormatError(f"expected one data input, found {data_inputs}")
    current = data_inputs[0]
    builder = _ChainBuilder()
    for node in graph.node:
        op = node.op_type
        if op == "Constant":
            value = next((a for a in node.attribute if a.name == "value"), None)
            if value is None:
                raise NetworkFormatError(f"Constant node {node.name!r} without a tensor value")
            constants[node.output[0]] = numpy_helper.to_array(value.t).astype(np.float64)
            continue
        operands = [name for name in node.input if name]
        if current not in operands:
            raise NetworkFormatError(f"node {node.name or op!r} ({op}) is not on the chain")
        others = [name for name in operands if name != current]
        if any(name not in constants for name in others):
            raise NetworkFormatError(f"node {node.name or op!r} ({op}) has two data inputs")
        values = [constants[name] for name in others]
        attributes = {a.name: onnx_attribute(a) for a in node.attribute}
        _onnx_node(builder, op, node.name or op, operands.index(current), values, attributes)
        current = node.output[0]
    outputs = [o.name for o in graph.output]
    if outputs != [current]:
        raise NetworkFormatError(f"graph outputs {outputs} are not the end of the chain")
    return Network(builder.finish())


def onnx_attribute(attribute: Any) -> Any:
    from onnx import helper

    return helper.get_attribute_value(attribute)


def _onnx_node(
    builder: _ChainBuilder,
    op: str,
    name: str,
    data_position: int,
    values: list[np.ndarray],
    attributes: dict[str, Any],
) -> None:
    activations = {"Relu": "relu", "Tanh": "tanh", "Sigmoid": "sigmoid"}
    if op in activations:
        builder.flush(activations[op])
    elif op in ("Identity", "Flatten", "Reshape", "Squeeze", "Unsqueeze", "Dropout"):
        pass  # shape-only: the chain is a vector of features either way
    elif op == "Gemm":
        if data_position != 0 or attributes.get("transA", 0):
            raise NetworkFormatError(f"Gemm {name!r}: data must be input A, without transA")
        matrix = values[0] if attributes.get("transB", 0) else values[0].T
        matrix = float(attributes.get("alpha", 1.0)) * matrix
        bias = None
        if len(values) > 1:
            bias = float(attributes.get("beta", 1.0)) * np.broadcast_to(
                values[1].reshape(-1), (matrix.shape[0],)
            )
        builder.matrix(np.ascontiguousarray(matrix), bias)
    elif op == "MatMul":
        if data_position != 0 or values[0].ndim != 2:
            raise NetworkFormatError(f"MatMul {name!r}: expected data @ (n_in, n_out) matrix")
        builder.matrix(np.ascontiguousarray(values[0].T), None)
    elif op in ("Add", "Sub", "Mul", "Div"):
        constant = values[0].reshape(-1)
        if op == "Sub" and data_position == 1:  # c - x = -x + c
            builder.scale(-np.ones(1))
            builder.shift(constant)
        elif op == "Add":
            builder.shift(constant)
        elif op == "Sub":
            builder.shift(-constant)
        elif op == "Mul":
            builder.scale(constant)
        elif data_position == 0:
            builder.scale(1.0 / constant)
        else:
            raise NetworkFormatError(f"Div {name!r}: division by the data is not affine")
    else:
        raise NetworkFormatError(f"unsupported ONNX operator {op} (node {name!r})")


# ----------------------------------------------------------------------------- torch

_TORCH_ACTIVATIONS = {"ReLU": "relu", "Tanh": "tanh", "Sigmoid": "sigmoid", "Identity": None}


def load_torch(path: str | Path, *, activations: Sequence[str] | None = None) -> Network:
    """Read a torch file (nn.Sequential, state_dict, or dict with a state_dict and activations)."""
    import torch

    path = Path(path)
    allowed = [
        torch.nn.Sequential,
        torch.nn.Linear,
        torch.nn.ReLU,
        torch.nn.Tanh,
        torch.nn.Sigmoid,
        torch.nn.Identity,
        torch.nn.Flatten,
        # harmless modules we do not support: allowed so that the error can name them
        torch.nn.ELU,
        torch.nn.LeakyReLU,
        torch.nn.Softplus,
        torch.nn.GELU,
        torch.nn.Dropout,
    ]
    try:
        with torch.serialization.safe_globals(allowed):
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as error:  # unpickling errors of every kind mean "not a torch network"
        raise NetworkFormatError(f"{path}: not a readable torch file ({error})") from None
    try:
        return network_from_torch(obj, activations=activations)
    except NetworkFormatError as error:
        raise NetworkFormatError(f"{path}: {error}") from None


def network_from_torch(obj: Any, *, activations: Sequence[str] | None = None) -> Network:
    """A `Network` from an nn.Sequential, a state_dict (+ `activations`) or a dict bundle."""
    import torch

    if isinstance(obj, torch.nn.Module):
        return _network_from_module(obj)
    if not isinstance(obj, Mapping):
        raise NetworkFormatError(f"expected a module or a state_dict, got {type(obj).__name__}")
    offset = scale = None
    if "state_dict" in obj:
        bundle = obj
        obj = bundle["state_dict"]
        activations = bundle.get("activations", activations)
        offset, scale = bundle.get("output_offset"), bundle.get("output_scale")
        if not isinstance(obj, Mapping):
            raise NetworkFormatError("'state_dict' entry is not a mapping")
    layers = _linear_layers(obj)
    if activations is None:
        raise NetworkFormatError(
            f"a state_dict of {len(layers)} Linear layers needs an activation list"
        )
    activations = [str(a).lower() for a in activations]
    if len(activations) != len(layers):
        raise NetworkFormatError(
            f"{len(activations)} activations given for {len(layers)} Linear layers"
        )
    built = []
    for (prefix, weight, bias), activation in zip(layers, activations, strict=True):
        try:
            built.append(Layer(weight, bias, activation))
        except NetworkFormatError as error:
            raise NetworkFormatError(f"Linear layer {prefix!r}: {error}") from None
    extra: dict[str, Any] = {}
    if offset is not None:
        extra["output_offset"] = _to_numpy(offset, "output_offset")
    if scale is not None:
        extra["output_scale"] = _to_numpy(scale, "output_scale")
    return Network(tuple(built), **extra)


def _to_numpy(value: Any, name: str) -> np.ndarray:
    try:
        if hasattr(value, "detach"):
            value = value.detach().cpu().double().numpy()
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise NetworkFormatError(f"{name}: not numeric ({error})") from None


def _linear_layers(state_dict: Mapping[str, Any]) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(prefix, weight, bias) from `prefix.weight` / `prefix.bias` keys, in the dict's order."""
    prefixes: list[str] = []
    for key in state_dict:
        if not isinstance(key, str) or not key.endswith((".weight", ".bias")):
            raise NetworkFormatError(f"state_dict key {key!r} is not a Linear weight or bias")
        prefix = key.rsplit(".", 1)[0]
        if prefix not in prefixes:
            prefixes.append(prefix)
    if not prefixes:
        raise NetworkFormatError("state_dict holds no Linear layers")
    layers = []
    for prefix in prefixes:
        if f"{prefix}.weight" not in state_dict:
            raise NetworkFormatError(f"layer {prefix!r} has a bias but no weight")
        weight = _to_numpy(state_dict[f"{prefix}.weight"], f"{prefix}.weight")
        if weight.ndim != 2:
            raise NetworkFormatError(f"{prefix}.weight has shape {weight.shape}, expected 2-d")
        bias_value = state_dict.get(f"{prefix}.bias")
        bias = np.zeros(weight.shape[0]) if bias_value is None else _to_numpy(bias_value, prefix)
        layers.append((prefix, weight, bias))
    return layers


def _network_from_module(module: Any) -> Network:
    import torch

    modules = list(module) if isinstance(module, torch.nn.Sequential) else [module]
    builder = _ChainBuilder()
    for index, sub in enumerate(modules):
        kind = type(sub).__name__
        if isinstance(sub, torch.nn.Linear):
            weight = _to_numpy(sub.weight, f"module {index} weight")
            bias = None if sub.bias is None else _to_numpy(sub.bias, f"module {index} bias")
            builder.matrix(weight, bias)
        elif kind in _TORCH_ACTIVATIONS and type(sub).__module__.startswith("torch.nn"):
            if _TORCH_ACTIVATIONS[kind] is not None:
                builder.flush(_TORCH_ACTIVATIONS[kind])
        elif isinstance(sub, torch.nn.Flatten):
            continue
        else:
            raise NetworkFormatError(f"unsupported module {index}: {kind}")
    return Network(builder.finish())
