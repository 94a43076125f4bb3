"""A short TD3 training smoke run (not the full run) and the train/evaluate commands."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from policy.actor import OBS_CENTRE, OBS_SCALE, load_actor
from policy.train import TrainSettings, _make_env, train
from shield.cli import main

torch.set_num_threads(1)


def test_short_training_run_exports_the_trained_actor(tmp_path):
    settings = TrainSettings(
        timesteps=300,
        learning_starts=100,
        batch_size=32,
        buffer_size=1000,
        smoothness_weight=1.0,
        actor_weight_decay=1e-3,
    )
    result = train(settings, tmp_path)
    # weight decay on the actor's optimizer only
    assert all(g["weight_decay"] == 1e-3 for g in result.model.actor.optimizer.param_groups)
    assert all(g["weight_decay"] == 0 for g in result.model.critic.optimizer.param_groups)
    for path in (result.actor_pt, result.actor_onnx, result.curve_png, result.log_csv):
        assert path.is_file() and path.stat().st_size > 0
    assert result.curve_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with result.log_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(result.episodes)
    # the exported (normalisation-folded) actor computes what SB3's actor computed
    obs = np.random.default_rng(0).uniform(-1.5, 0.5, (64, 8))
    normalised = torch.as_tensor((obs - OBS_CENTRE) / OBS_SCALE, dtype=torch.float32)
    with torch.no_grad():
        expected = result.model.actor(normalised).numpy()
    np.testing.assert_allclose(load_actor(result.actor_pt).act(obs), expected, atol=1e-5)


def test_evaluate_command_json(capsys):
    assert main(["evaluate", "--episodes", "20", "--seed", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary) == {"episodes", "docked", "collisions", "timeouts", "mean_time_to_dock_s"}
    assert summary["episodes"] == 20
    assert summary["docked"] + summary["collisions"] + summary["timeouts"] == 20
    if summary["docked"]:
        assert 0.0 < summary["mean_time_to_dock_s"] <= 20.0


def test_evaluate_command_rejects_bad_input(capsys):
    assert main(["evaluate", "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert main(["evaluate", "--episodes", "2", "--weights", "/nonexistent/actor.pt"]) == 2
    assert main(["train", "--timesteps", "0"]) == 2


def test_exploration_noise_decays_linearly_in_the_second_part():
    s = TrainSettings(timesteps=1000, exploration_sigma=0.2, final_exploration_sigma=0.05)
    assert s.sigma_at(0) == s.sigma_at(500) == 0.2
    assert s.sigma_at(750) == pytest.approx(0.125)
    assert s.sigma_at(1000) == pytest.approx(0.05)
    assert s.sigma_at(5000) == pytest.approx(0.05)


def test_agent_sees_the_state_plus_bounded_noise():
    half = np.array([0.03, 0.02, 0.01, 0.03, 0.05, 0.05, 0.03, 0.05])
    env = _make_env(TrainSettings(observation_noise=tuple(half)))
    errors = []
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        errors.append(obs * OBS_SCALE + OBS_CENTRE - env.unwrapped.state)
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    errors = np.abs(np.array(errors))
    assert np.all(errors <= half + 1e-5)  # float32 observation
    assert np.all(errors.max(axis=0) > 0.5 * half)  # the noise is really there
    quiet = _make_env(TrainSettings(observation_noise=(0.0,) * 8))
    obs, _ = quiet.reset(seed=0)
    np.testing.assert_allclose(obs * OBS_SCALE + OBS_CENTRE, quiet.unwrapped.state, atol=1e-5)


@pytest.mark.parametrize(
    "bad",
    [
        {"observation_noise": (0.03,) * 7},
        {"smoothness_box": (-0.1,) * 8},
        {"sigma_decay_start": 1.5},
        {"smoothness_weight": -1.0},
    ],
)
def test_bad_train_settings_are_rejected(bad):
    with pytest.raises(ValueError, match="TrainSettings"):
        TrainSettings(**bad)


def test_interval_regulariser_width_is_the_verifiers_interval_bound():
    """The training-time interval width equals shield.reach's interval bound propagation and
    encloses sampled commands."""
    from torch import nn

    from policy.train import _interval_width
    from shield.reach.interval_propagation import interval_bounds
    from shield.reach.network import Layer, Network

    torch.manual_seed(0)
    mu = nn.Sequential(
        nn.Linear(8, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Linear(16, 4), nn.Tanh()
    ).double()
    centre = torch.randn(5, 8, dtype=torch.float64)
    radius = torch.linspace(0.05, 0.2, 8, dtype=torch.float64)
    width = _interval_width(mu, centre, radius).detach().numpy()
    layers = tuple(
        Layer(m.weight.detach().numpy(), m.bias.detach().numpy(), act)
        for m, act in zip((mu[0], mu[2], mu[4]), ("relu", "relu", "tanh"), strict=True)
    )
    lo, hi = interval_bounds(
        Network(layers=layers), (centre - radius).numpy(), (centre + radius).numpy()
    )
    np.testing.assert_allclose(width, hi - lo, rtol=1e-9, atol=1e-12)
    samples = centre[:, None, :] + radius * (2 * torch.rand(5, 500, 8, dtype=torch.float64) - 1)
    with torch.no_grad():
        outputs = mu(samples).numpy()
    assert np.all(outputs.max(axis=1) - outputs.min(axis=1) <= width + 1e-12)
