"""The TD3 actor: its shape, the observation normalisation, export, and fast inference.

Network (what TD3 trains, what ships, what the verifier sees):
    x_n = (obs - OBS_CENTRE) / OBS_SCALE                (fixed normalisation)
    h1 = relu(W1 x_n + b1), h2 = relu(W2 h1 + b2), command = tanh(W3 h2 + b3)
with 64 hidden units per layer. The normalisation is folded into the first Linear layer on
export (W1' = W1 diag(1/OBS_SCALE), b1' = b1 - W1' OBS_CENTRE), so the shipped network is
exactly Linear+ReLU, Linear+ReLU, Linear+tanh on the raw docking state, and the verifier sees
the same function as the policy.

Shipped files (policy/weights/): actor.pt = state_dict of
nn.Sequential(Linear(8,64), ReLU, Linear(64,64), ReLU, Linear(64,4), Tanh) (keys "0.weight",
"0.bias", "2.weight", "2.bias", "4.weight", "4.bias"), actor.onnx = the same Sequential.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "Actor",
    "load_actor",
    "actor_network",
    "export_actor",
    "OBS_CENTRE",
    "OBS_SCALE",
    "HIDDEN",
    "ACTIVATIONS",
    "WEIGHTS_DIR",
    "DEFAULT_ACTOR_PATH",
]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_ACTOR_PATH = WEIGHTS_DIR / "actor.pt"
HIDDEN = (64, 64)
ACTIVATIONS = ("relu", "relu", "tanh")
# Fixed normalisation of the docking state (x, y, z, psi, u, v, w, r): centre and scale
# roughly cover the profile and the way into the cage.
OBS_CENTRE = np.array([-0.8, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
OBS_SCALE = np.array([1.2, 0.4, 0.3, 0.3, 0.5, 0.3, 0.3, 0.3])


@dataclass(frozen=True)
class Actor:
    """The actor as numpy matrices: weights[i] (n_out, n_in), biases[i] (n_out,)."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    # contiguous transposes (n_in, n_out): x @ W.T through a transposed view is several times
    # slower in OpenBLAS for large batches
    _transposed: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        transposed = tuple(np.ascontiguousarray(w.T) for w in self.weights)
        object.__setattr__(self, "_transposed", transposed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Command(s) in [-1, 1]^4 for observation(s) (8,) or (B, 8); float64 out.

        Non-finite observations raise ValueError (never turn into thrust).
        """
        x = np.asarray(obs, dtype=float)
        if x.shape[-1] != 8 or x.ndim > 2:
            raise ValueError(f"observation must have shape (8,) or (B, 8), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"observation has non-finite values: {x}")
        w1, w2, w3 = self._transposed
        b1, b2, b3 = self.biases
        # h1 = relu(W1 x + b1), h2 = relu(W2 h1 + b2), command = tanh(W3 h2 + b3)
        h = x @ w1
        h += b1
        np.maximum(h, 0.0, out=h)
        h = h @ w2
        h += b2
        np.maximum(h, 0.0, out=h)
        return np.tanh(h @ w3 + b3)

    __call__ = act


def _read_state_dict(path: Path) -> dict[str, np.ndarray]:
    import torch

    if not path.is_file():
        raise FileNotFoundError(f"{path}: actor weights not found (run `rovshield train`)")
    raw = torch.load(path, map_location="cpu", weights_only=True)
    expected = ("0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias")
    if not isinstance(raw, dict) or any(k not in raw for k in expected):
        raise ValueError(f"{path}: not an actor state_dict with keys {expected}")
    return {k: raw[k].detach().cpu().double().numpy() for k in expected}


def load_actor(path: str | Path | None = None) -> Actor:
    """Load policy/weights/actor.pt (or `path`) into a numpy Actor."""
    sd = _read_state_dict(Path(path) if path is not None else DEFAULT_ACTOR_PATH)
    weights = (sd["0.weight"], sd["2.weight"], sd["4.weight"])
    biases = (sd["0.bias"], sd["2.bias"], sd["4.bias"])
    if weights[0].shape[1] != 8 or weights[2].shape[0] != 4:
        raise ValueError(f"actor maps {weights[0].shape[1]} -> {weights[2].shape[0]}, need 8 -> 4")
    return Actor(weights=weights, biases=biases)


def actor_network(path: str | Path | None = None) -> Any:
    """The shipped actor as the verifier's `shield.reach.Network` (same weights)."""
    from shield.reach.network import Layer, Network

    actor = load_actor(path)
    layers = tuple(
        Layer(weight=w, bias=b, activation=act)
        for w, b, act in zip(actor.weights, actor.biases, ACTIVATIONS, strict=True)
    )
    return Network(layers=layers)


def fold_normalisation(
    weight: np.ndarray, bias: np.ndarray, centre: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """First layer on raw inputs: W' = W diag(1/scale), b' = b - W' centre."""
    folded = weight / scale[None, :]
    return folded, bias - folded @ centre


def export_actor(mu: Any, out_dir: str | Path) -> tuple[Path, Path]:
    """Fold the normalisation into SB3's TD3 actor `mu` (nn.Sequential) and write
    actor.pt (state_dict) and actor.onnx into out_dir. Returns both paths."""
    import torch
    from torch import nn

    linears = [m for m in mu if isinstance(m, nn.Linear)]
    if len(linears) != 3:
        raise ValueError(f"expected 3 Linear layers in the actor, got {len(linears)}")
    w1, b1 = fold_normalisation(
        linears[0].weight.detach().double().numpy(),
        linears[0].bias.detach().double().numpy(),
        OBS_CENTRE,
        OBS_SCALE,
    )
    net = nn.Sequential(
        nn.Linear(8, HIDDEN[0]),
        nn.ReLU(),
        nn.Linear(*HIDDEN),
        nn.ReLU(),
        nn.Linear(HIDDEN[1], 4),
        nn.Tanh(),
    )
    with torch.no_grad():
        net[0].weight.copy_(torch.from_numpy(w1).float())
        net[0].bias.copy_(torch.from_numpy(b1).float())
        net[2].weight.copy_(linears[1].weight)
        net[2].bias.copy_(linears[1].bias)
        net[4].weight.copy_(linears[2].weight)
        net[4].bias.copy_(linears[2].bias)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pt_path = out / "actor.pt"
    onnx_path = out / "actor.onnx"
    torch.save(net.state_dict(), pt_path)
    # the TorchScript exporter (dynamo=False) needs no onnxscript; silence its deprecation note
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            net,
            (torch.zeros(1, 8),),
            str(onnx_path),
            input_names=["state"],
            output_names=["command"],
            dynamic_axes={"state": {0: "batch"}, "command": {0: "batch"}},
            dynamo=False,
        )
    return pt_path, onnx_path
