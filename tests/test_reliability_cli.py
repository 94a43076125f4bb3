"""`rovshield reliability` on a small generated log set (reference system, known answer)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shield.cli import main
from shield.reliability.logs import MissionRecord, write_mission_log

REFERENCE = "shield.reliability.reference:threshold_system"


def _log_set(tmp_path, n_files=3, per_file=40):
    rng = np.random.default_rng(11)
    paths = []
    for f in range(n_files):
        records = []
        for i in range(per_file):
            state = np.zeros(8)
            state[0] = rng.normal(0.0, 0.2)
            state[1] = rng.normal(0.0, 0.1)
            outcome = "collision" if state[0] > 0.3 else "docked"
            records.append(MissionRecord(f"f{f}-{i}", state.tolist(), outcome, i * 10**11))
        path = tmp_path / f"flight{f}.mcap"
        write_mission_log(path, records)
        paths.append(path)
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(paths[0].read_bytes()[:300])
    return paths, bad


def test_json_summary_report_and_resume(tmp_path, capsys):
    paths, bad = _log_set(tmp_path)
    out = tmp_path / "report"
    argv = [
        "reliability",
        *map(str, paths),
        str(bad),
        "--out",
        str(out),
        "--radius",
        "0.06,0.06,0,0,0,0,0,0",
        "--mc-samples",
        "1000",
        "--system",
        REFERENCE,
        "--executor",
        "serial",
        "--bootstrap",
        "50",
        "--no-progress",
        "--json",
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert set(summary) == {
        "missions",
        "cells",
        "pfd",
        "pfd_upper",
        "mc_samples",
        "mc_pfd",
        "mc_pfd_upper",
    }
    assert summary["missions"] == 120 and summary["cells"] == 120
    assert summary["mc_samples"] == 1000
    assert 0.0 < summary["mc_pfd"] <= summary["pfd_upper"] <= 1.0
    assert summary["pfd"] <= summary["pfd_upper"]
    assert "broken.mcap" in captured.err and "truncated" in captured.err
    report = (out / "report.md").read_text()
    assert "reliability = 1 - pfd" in report and "broken.mcap" in report
    for png in ("op_kl.png", "cells.png", "pfd.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    details = json.loads((out / "summary.json").read_text())
    assert details["cells_cached"] == 0 and details["conservative_vs_monte_carlo"]
    # the default estimate is the partitions one; the others stay in the details
    assert (summary["pfd"], summary["pfd_upper"]) == (
        details["partitions_pfd"],
        details["partitions_pfd_upper"],
    )
    assert details["partitions_stratified_mc_pfd"] <= summary["pfd"]
    assert details["partitions_contradictions"] == 0 and details["partitions_subcells"] >= 1000
    assert details["cells_pfd"] > summary["mc_pfd"] and "verified_mc_pfd" in details
    # the union of every proven box holds at least the verified mission cells' mass
    assert 1.0 - details["cells_pfd"] - 1e-12 <= details["certified_safe_mass"] <= 1.0
    assert "Partitions estimate" in report and "certified safe OP mass" in report
    assert details["kl"][0]["n"] == 100
    # Run again: every cell comes from the cache and the figures are the same.
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again == summary
    # every cell (mission cells, partitions, sub-cells, draws' cells) comes from the cache
    assert json.loads((out / "summary.json").read_text())["cells_cached"] == 120


def test_grid_cells_from_the_command_line(tmp_path, capsys):
    paths, _ = _log_set(tmp_path, n_files=1, per_file=60)
    out = tmp_path / "grid"
    argv = [
        "reliability",
        str(paths[0]),
        "--out",
        str(out),
        "--grid",
        "6",
        "--system",
        REFERENCE,
        "--executor",
        "serial",
        "--mc-samples",
        "500",
        "--bootstrap",
        "30",
        "--no-progress",
        "--json",
    ]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 36  # only x and y vary in these logs: 6 x 6
    assert summary["pfd_upper"] >= summary["pfd"] >= summary["mc_pfd"] - 0.05
    details = json.loads((out / "summary.json").read_text())
    assert details["cell_status"]["verified"] > 0 and details["uncovered_mass"] < 0.01


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--radius", "wide"], "--radius"),
        (["--radius", "1,2"], "--radius"),
        (["--grid", "0"], "--grid"),
        (["--address", "127.0.0.1:6379"], "--address"),
        (["--system", "nowhere:thing"], "--system"),
        (["--bandwidth", "huge"], "--bandwidth"),
        (["--subcells", "-1"], "--subcells"),
        (["--no-partitions"], "--no-partitions"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys, extra, message):
    paths, _ = _log_set(tmp_path, n_files=1, per_file=5)
    code = main(
        ["reliability", str(paths[0]), "--out", str(tmp_path / "o"), "--system", REFERENCE, *extra]
    )
    captured = capsys.readouterr()
    assert code == 2 and message in captured.err and captured.out == ""


def test_no_usable_missions_exit_2(tmp_path, capsys):
    (tmp_path / "x.mcap").write_text("not a log")
    code = main(["reliability", str(tmp_path / "x.mcap"), "--system", REFERENCE, "--json"])
    captured = capsys.readouterr()
    assert code == 2 and "need at least 2" in captured.err and "not an MCAP" in captured.err


def test_docking_system_end_to_end_on_a_short_horizon(tmp_path, capsys):
    from shield.reliability.docking import DEFAULT_CONFIG

    config = tmp_path / "reliability.toml"
    config.write_text(DEFAULT_CONFIG.read_text().replace("steps = 200", "steps = 4"))
    states = [
        [-1.8, 0.0, 0.0, 0.0, 0.2, 0, 0, 0],
        [-1.7, 0.1, 0.05, 0.05, 0.2, 0, 0, 0],
        [0.43, 0.31, 0, 0, 0, 0, 0, 0],
    ]  # the last one starts in the starboard wall
    write_mission_log(
        tmp_path / "d.mcap",
        [MissionRecord(f"d{i}", s, "docked", i * 10**10) for i, s in enumerate(states)],
    )
    code = main(
        [
            "reliability",
            str(tmp_path / "d.mcap"),
            "--out",
            str(tmp_path / "r"),
            "--config",
            str(config),
            "--radius",
            "0.005",
            "--mc-samples",
            "64",
            "--executor",
            "serial",
            "--bootstrap",
            "20",
            "--subcells",
            "24",
            "--no-progress",
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    details = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert details["cell_status"].get("verified", 0) == 2
    assert details["cell_status"].get("violated", 0) + details["cell_status"].get("unknown", 0) == 1
    assert summary["pfd_upper"] >= summary["pfd"] > 0 and summary["mc_samples"] == 64
    assert details["conservative_vs_monte_carlo"]
    assert details["partitions_contradictions"] == 0
    assert summary["pfd"] >= details["partitions_stratified_mc_pfd"]
    assert "why not verified" in (tmp_path / "r" / "report.md").read_text()
