"""ONNX chain networks -> `Network` (see shield.reach.loaders for the supported operators)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shield.reach.network import Network, NetworkFormatError
from shield.reach.network_chain import ChainBuilder

__all__ = ["load_onnx"]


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
    builder = ChainBuilder()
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
    builder: ChainBuilder,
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
