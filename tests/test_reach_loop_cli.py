"""`rovshield verify`: JSON output, plot, exit codes, bad specs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from shield.cli import main

BENCHMARKS = Path(__file__).parents[1].parent / "shared" / "benchmarks"
B1 = BENCHMARKS / "b1-relu.json"
needs_b1 = pytest.mark.skipif(not B1.is_file(), reason=f"{B1} not found")


@needs_b1
def test_json_output_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plot = tmp_path / "b1.png"
    code = main(["verify", str(B1), "--json", "--plot", str(plot)])
    document = json.loads(capsys.readouterr().out)
    assert code == 0
    assert document["verdict"] == "verified" and document["counterexample"] is None
    assert document["seconds"] > 0
    steps = document["steps"]
    assert [s["step"] for s in steps] == list(range(36))
    assert steps[0]["lower"] == [0.8, 0.5] and steps[0]["upper"] == [0.9, 0.6]
    final = steps[-1]
    assert 0.0 <= final["lower"][0] <= final["upper"][0] <= 0.2
    assert 0.05 <= final["lower"][1] <= final["upper"][1] <= 0.3
    data = plot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_violated_spec_reports_counterexample(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.test_reach_loop_closed_loop import quadratic_map_spec

    code = main(["verify", str(quadratic_map_spec(tmp_path, 0.2)), "--json"])
    document = json.loads(capsys.readouterr().out)
    assert code == 1 and document["verdict"] == "violated"
    assert document["counterexample"]["states"][-1][0] > 0.2


def test_split_budget_turns_unknown_into_verified(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from tests.test_reach_loop_closed_loop import quadratic_map_spec

    spec = str(quadratic_map_spec(tmp_path, 0.26))
    assert main(["verify", spec, "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["verdict"] == "unknown"
    assert main(["verify", spec, "--json", "--split-budget", "16"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "verified"


@needs_b1
def test_bad_spec_exits_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = json.loads(B1.read_text())
    data["controller"]["network"] = str(BENCHMARKS / data["controller"]["network"])
    data["initial_set"]["x1"] = [0.6, 0.5]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert main(["verify", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "initial_set.x1" in captured.err and "lo 0.6 > hi 0.5" in captured.err
    assert main(["verify", str(tmp_path / "missing.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["verify", str(B1), "--plot-states", "x0,q", "--plot", "x.png"]) == 2


@needs_b1
def test_polar_mode_box_contains_simulated_states(capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    from shield.reach.simulate import sample_initial_states, simulate_batch
    from shield.reach.spec import load_spec

    assert main(["verify", str(B1), "--json", "--mode", "polar"]) == 0
    final = json.loads(capsys.readouterr().out)["steps"][-1]
    problem = load_spec(B1).to_problem()
    starts = sample_initial_states(problem.initial_lo, problem.initial_hi, 100,
                                   np.random.default_rng(4))  # fmt: skip
    states = simulate_batch(problem, starts, substeps=20).states[:, -1]
    assert np.all(states >= np.array(final["lower"]) - 1e-6)
    assert np.all(states <= np.array(final["upper"]) + 1e-6)
