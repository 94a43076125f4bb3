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

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from shield.reach.loaders_onnx import load_onnx
from shield.reach.loaders_torch import load_torch, network_from_torch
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
