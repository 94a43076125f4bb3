"""`rovshield nn-bounds`: JSON output contains sampled outputs; bad boxes exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shield.cli import main
from shield.reach.loaders import load_network
from shield.reach.network import network_forward

B1 = Path("/work/shared/benchmarks/b1/nn_1_tanh")


def test_json_bounds_contain_sampled_outputs(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["nn-bounds", str(B1), "--input", "0.7:0.9,0.5:0.6", "--json", "--mode", "polar"])
    out = capsys.readouterr().out
    assert code == 0
    result = json.loads(out)
    assert result["mode"] == "polar" and result["finite"] is True
    assert result["seconds"] > 0.0
    network = load_network(B1)
    rng = np.random.default_rng(0)
    x = np.array([0.7, 0.5]) + np.array([0.2, 0.1]) * rng.uniform(size=(10_000, 2))
    y = network_forward(network, x)
    assert np.all(y >= np.array(result["lower"])) and np.all(y <= np.array(result["upper"]))
    assert result["lower"][0] >= result["interval_lower"][0] - 1e-9


@pytest.mark.parametrize(
    ("box", "message"),
    [
        ("0.9:0.8,0.5:0.6", "lower 0.9 > upper 0.8"),
        ("0.1:0.2", "takes 2 inputs"),
        ("nan:1,0:1", "not finite"),
        ("a:b,0:1", "not a number"),
        ("0:1:2,0:1", "not 'lo:hi'"),
        ("0:1,", "not 'lo:hi'"),
    ],
)
def test_bad_boxes_exit_2(box: str, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["nn-bounds", str(B1), "--input", box]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""


def test_bad_network_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("2\n1\n1\n3\nReLU\nAffine\n1.0\n")
    assert main(["nn-bounds", str(bad), "--input", "0:1,0:1"]) == 2
    assert "truncated" in capsys.readouterr().err


@pytest.mark.integration
def test_console_entry_point_subprocess() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "shield.cli", "nn-bounds", str(B1), "--input", "0.7:0.9,0.5:0.6"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "u0 in [" in result.stdout
