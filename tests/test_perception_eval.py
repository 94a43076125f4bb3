"""Coverage of the observation interval along simulated docking runs, and the CLI."""

from __future__ import annotations

import json

import pytest

from perception.config import load_effects, load_perception
from perception.evaluation import evaluate
from shield.cli import main


def test_interval_covers_the_truth_along_docking_runs() -> None:
    settings = load_perception()
    report = evaluate(settings, load_effects(), frames=160, seed=123, steps_per_run=80).as_json()
    assert report["frames"] == 160
    assert report["detected"] >= 100  # the marker is seen over most of each approach
    assert report["valid"] >= report["detected"]
    coverage = report["coverage"]
    # 160 frames cannot show 99.9 %; >= 0.99 allows one miss, and with the target met two
    # misses would be a 1-in-100 event. The full figure (thousands of frames, fresh seeds) is
    # in benchmarks/results/perception.md.
    assert coverage["joint"] >= 0.99
    assert all(value >= coverage["joint"] for value in coverage["per_state"].values())
    assert report["position_error_median_m"] < 0.03
    assert report["yaw_error_median_deg"] < 2.0
    bands = {row["band"]: row for row in report["bands"]}
    # Every frame falls in exactly one of far / 1-2 m / 0-1 m / inside.
    parts = ("far", "front_1_2m", "front_0_1m", "inside")
    assert sum(bands[name]["frames"] for name in parts) == report["frames"]
    assert sum(bands[name]["estimates"] for name in parts) == report["valid"]
    # The runs end docked: some frames inside the cage, all localised (the nested tags).
    assert bands["inside"]["frames"] > 0
    assert bands["inside"]["valid"] == bands["inside"]["frames"]
    assert bands["near"]["width_median"]["y"] < bands["front_1_2m"]["width_median"]["y"]


def test_cli_json_reports_the_contract_fields(capsys) -> None:
    argv = ["perception-eval", "--frames", "20", "--seed", "4", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 20
    assert set(out) >= {"frames", "detected", "position_error_median_m", "yaw_error_median_deg"}
    assert set(out["coverage"]) == {"target", "joint", "per_state"}
    assert list(out["coverage"]["per_state"]) == ["x", "y", "z", "psi", "u", "v", "w", "r"]


@pytest.mark.parametrize(
    "argv",
    [["--frames", "0"], ["--seed", "-1"], ["--cage-config", "/nope"], ["--calibrate", "-3"]],
)
def test_cli_bad_input_exits_2(argv, capsys) -> None:
    assert main(["perception-eval", *argv]) == 2
    assert capsys.readouterr().err.startswith("perception-eval:")
