"""torch files and modules -> `Network` (see shield.reach.loaders for the accepted forms)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shield.reach.network import Layer, Network, NetworkFormatError
from shield.reach.network_chain import ChainBuilder

__all__ = ["load_torch", "network_from_torch"]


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
    builder = ChainBuilder()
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
