"""The demo's pure parts: config editing, the summary, and bad command lines."""

from __future__ import annotations

import tomllib

import pytest

from shield.cli import main
from shield.demo.launch import prepare_run, set_toml_value
from shield.demo.missions import MissionResult, summarise


def test_set_toml_value_replaces_adds_and_creates_sections() -> None:
    text = '[a]\nx = 1\ny = "k"\n\n[b]\nx = 2\n'
    text = set_toml_value(text, "a", "x", "5")
    text = set_toml_value(text, "b", "z", "true")
    text = set_toml_value(text, "c", "w", '"new"')
    data = tomllib.loads(text)
    assert data == {"a": {"x": 5, "y": "k"}, "b": {"x": 2, "z": True}, "c": {"w": "new"}}


def test_prepared_run_points_every_node_at_its_own_ports(tmp_path) -> None:
    run = prepare_run(tmp_path / "r", shield_on=False)
    sim = tomllib.loads((run.configs / "sim.toml").read_text())
    driver = tomllib.loads((run.configs / "driver.toml").read_text())
    shield = tomllib.loads((run.configs / "shield.toml").read_text())
    assert sim["sim"]["mavlink"] == f"tcpin:127.0.0.1:{run.mavlink_port}"
    assert driver["driver"]["connection"] == f"tcp:127.0.0.1:{run.mavlink_port}"
    assert driver["node"]["arm_on_start"] is True
    assert shield["node"]["passthrough"] is True  # the baseline run
    launch = tomllib.loads(run.launch_file.read_text())
    assert [n["name"] for n in launch["node"]][0] == "router"


def test_prepared_hil_run_has_no_stub_and_a_telemetry_camera(tmp_path) -> None:
    run = prepare_run(tmp_path / "h", shield_on=True, vehicle_connection="udpin:0.0.0.0:14550")
    read = lambda name: tomllib.loads((run.configs / name).read_text())  # noqa: E731
    driver, camera, perception = read("driver.toml"), read("camera.toml"), read("perception.toml")
    assert driver["driver"]["connection"] == "udpin:0.0.0.0:14550"
    rate = read("hil.toml")["link"]["telemetry_rate_hz"]
    assert driver["node"]["telemetry_rate_hz"] == rate
    assert driver["telemetry_rates_hz"]["LOCAL_POSITION_NED"] == rate
    assert camera["synthetic"]["pose_source"] == "telemetry"
    assert perception["sensors"]["dvl"] is False and perception["sensors"]["gyro"] is True
    names = [n["name"] for n in tomllib.loads(run.launch_file.read_text())["node"]]
    assert "sim" not in names and "camera" in names and "driver" in names


def test_summary_counts_outcomes_vetoes_and_decision_times() -> None:
    results = [
        MissionResult(
            "a", (0.0,) * 8, "docked", 3.0, vetoes=2, decision_ms=[1.0, 3.0], verify_ms=[1.0, 3.0]
        ),  # fmt: skip
        # b: a fail-closed decision (no verification) counts as a decision, not in the times
        MissionResult(
            "b", (0.0,) * 8, "collision", 2.0, vetoes=0, decision_ms=[2.0, 0.01], verify_ms=[2.0]
        ),  # fmt: skip
    ]
    summary = summarise(results, "logs")
    assert summary["missions"] == 2 and summary["docked"] == 1 and summary["collisions"] == 1
    assert summary["decisions"] == 4 and summary["verifying_decisions"] == 3
    assert summary["vetoes"] == 2 and summary["decision_ms_p50"] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--missions", "0"],
        ["demo", "--mission-timeout", "0.1"],
        ["demo", "--no-shield", "--shield-only"],
        ["demo", "--vehicle", "tcp:127.0.0.1"],
        ["demo", "--vehicle", "bogus:127.0.0.1:5760"],
        ["demo", "--vehicle", "tcpin:127.0.0.1:5760"],
    ],
)
def test_bad_demo_arguments_exit_2(argv, capsys) -> None:
    assert main(argv) == 2
    assert capsys.readouterr().err
