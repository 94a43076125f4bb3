"""A short TD3 training smoke run (not the full run) and the train/evaluate commands."""

from __future__ import annotations

import csv
import json

import numpy as np
import torch

from policy.actor import OBS_CENTRE, OBS_SCALE, load_actor
from policy.train import TrainSettings, train
from shield.cli import main

torch.set_num_threads(1)


def test_short_training_run_exports_the_trained_actor(tmp_path):
    settings = TrainSettings(timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000)
    result = train(settings, tmp_path)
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
