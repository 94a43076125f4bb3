"""Assemble a chain of affine maps and activations (as read from ONNX or torch) into layers.

Constant shifts and scales fold into the neighbouring affine map; two matrix products without
an activation between them stay two layers (the first one "affine").
"""

from __future__ import annotations

import numpy as np

from shield.reach.network import Layer, NetworkFormatError

__all__ = ["ChainBuilder"]


class ChainBuilder:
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
        try:
            diagonal, shift = self._pending_shift(n_in)
        except ValueError:
            raise NetworkFormatError(
                f"a constant before the matrix does not fit its {n_in} inputs"
            ) from None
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
