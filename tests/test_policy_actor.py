"""The shipped actor: numpy inference == torch == ONNX == the verifier's Network."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from policy.actor import (
    ACTIVATIONS,
    DEFAULT_ACTOR_PATH,
    OBS_CENTRE,
    OBS_SCALE,
    actor_network,
    fold_normalisation,
    load_actor,
)
from shield.reach.loaders import load_network
from shield.reach.network import network_forward

torch.set_num_threads(1)
ONNX_PATH = DEFAULT_ACTOR_PATH.with_suffix(".onnx")


def _observations(n=256, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.array([-2.5, -0.5, -0.35, -0.4, -0.3, -0.3, -0.3, -0.3])
    hi = np.array([0.8, 0.5, 0.35, 0.4, 1.2, 0.3, 0.3, 0.3])
    return rng.uniform(lo, hi, (n, 8))


def _torch_actor():
    net = nn.Sequential(
        nn.Linear(8, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 4), nn.Tanh()
    )
    net.load_state_dict(torch.load(DEFAULT_ACTOR_PATH, weights_only=True))
    return net.double()


def test_numpy_actor_matches_torch():
    actor = load_actor()
    obs = _observations()
    with torch.no_grad():
        expected = _torch_actor()(torch.from_numpy(obs)).numpy()
    got = actor.act(obs)
    np.testing.assert_allclose(got, expected, atol=1e-12)
    np.testing.assert_allclose(actor.act(obs[0]), expected[0], atol=1e-12)
    assert got.shape == (256, 4) and np.all(np.abs(got) <= 1.0)
    assert got.std(axis=0).min() > 1e-3  # a real policy, not a constant


def test_onnx_export_computes_the_same_function():
    from onnx.reference import ReferenceEvaluator

    obs = _observations(32).astype(np.float32)
    (onnx_out,) = ReferenceEvaluator(str(ONNX_PATH)).run(None, {"state": obs})
    np.testing.assert_allclose(onnx_out, load_actor().act(obs), atol=1e-5)


def test_verifier_network_is_the_same_function():
    obs = _observations()
    expected = load_actor().act(obs)
    network = actor_network()
    assert [layer.activation for layer in network.layers] == list(ACTIVATIONS)
    np.testing.assert_allclose(network_forward(network, obs), expected, atol=1e-12)
    for loaded in (
        load_network(DEFAULT_ACTOR_PATH, "torch", activations=list(ACTIVATIONS)),
        load_network(ONNX_PATH, "onnx"),
    ):
        np.testing.assert_allclose(network_forward(loaded, obs), expected, atol=1e-5)


def test_folded_normalisation_equals_normalise_then_layer():
    rng = np.random.default_rng(2)
    weight = rng.normal(size=(64, 8))
    bias = rng.normal(size=64)
    obs = _observations(50)
    folded_w, folded_b = fold_normalisation(weight, bias, OBS_CENTRE, OBS_SCALE)
    expected = ((obs - OBS_CENTRE) / OBS_SCALE) @ weight.T + bias
    np.testing.assert_allclose(obs @ folded_w.T + folded_b, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("obs", [np.full(8, np.nan), np.zeros(7), np.zeros((2, 3, 8))])
def test_bad_observations_are_rejected(obs):
    with pytest.raises(ValueError, match="observation"):
        load_actor().act(obs)


def test_bad_weight_files_are_rejected(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_actor(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"weight": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match="state_dict"):
        load_actor(bad)
