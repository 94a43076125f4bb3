"""The demo's set-up: a private copy of configs/ on free loopback ports, run by bus.launch.

`prepare_run(run_dir, shield_on)` copies configs/ into the run folder and points the copy at
free ports (bus router, the stub's MAVLink), the driver at the stub (MANUAL, armed on start),
the recorder at the run folder, and, for the baseline, the shield node at passthrough.
With a vehicle connection (hardware in the loop, shield/demo/hil.py) no sim node runs: the
driver connects to the vehicle, the camera renders from its reported pose in a virtual cage
(camera.toml [synthetic] pose_source = "telemetry"), the pose telemetry runs at hil.toml
[link] telemetry_rate_hz (its age adds to the estimate's), and perception's DVL fusion is off:
perception turns the DVL's NED velocity into the cage frame with a fixed cage_heading_deg,
while the virtual cage's heading changes with every mission (the gyro stays on: the yaw rate
does not depend on the cage).
`running_system(...)` starts every node as its own process and stops them all on exit.
"""

from __future__ import annotations

import contextlib
import json
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from bus.testing import free_tcp_port

__all__ = ["DemoRun", "prepare_run", "running_system", "set_toml_value"]

REPO_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
NODES = ("router", "sim", "recorder", "driver", "camera", "perception", "policy", "shield")


def set_toml_value(text: str, section: str, key: str, literal: str) -> str:
    """`text` with `key = literal` in [section] (replaced if present, else added, section too).

    Only for the flat tables of our own config files (no inline tables, no arrays of tables).
    """
    header = re.compile(rf"^\[{re.escape(section)}\]\s*$", re.MULTILINE)
    match = header.search(text)
    if match is None:
        return f"{text.rstrip()}\n\n[{section}]\n{key} = {literal}\n"
    body_start = match.end()
    next_header = re.compile(r"^\[", re.MULTILINE).search(text, body_start)
    body_end = next_header.start() if next_header else len(text)
    body = text[body_start:body_end]
    line = re.compile(rf"^{re.escape(key)}\s*=.*$", re.MULTILINE)
    if line.search(body):
        body = line.sub(f"{key} = {literal}", body, count=1)
    else:
        body = f"\n{key} = {literal}" + body
    return text[:body_start] + body + text[body_end:]


@dataclass(frozen=True)
class DemoRun:
    """A prepared run folder: its configs, launch file, bus config and log folder."""

    folder: Path
    configs: Path
    launch_file: Path
    bus_config: Path
    log_folder: Path
    mavlink_port: int


def _edit(path: Path, *changes: tuple[str, str, str]) -> None:
    text = path.read_text()
    for section, key, literal in changes:
        text = set_toml_value(text, section, key, literal)
    path.write_text(text)


def prepare_run(folder: Path, shield_on: bool, vehicle_connection: str | None = None) -> DemoRun:
    """Write the run's configs (see the module docstring) into `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    configs = folder / "configs"
    if configs.exists():
        shutil.rmtree(configs)
    shutil.copytree(REPO_CONFIGS, configs)
    bus_port, mavlink_port = free_tcp_port(), free_tcp_port()
    logs = folder / "logs"
    logs.mkdir(exist_ok=True)
    _edit(configs / "bus.toml", ("bus", "router_endpoint", f'"tcp/127.0.0.1:{bus_port}"'))
    connection = vehicle_connection or f"tcp:127.0.0.1:{mavlink_port}"
    _edit(configs / "sim.toml", ("sim", "mavlink", f'"tcpin:127.0.0.1:{mavlink_port}"'))
    _edit(
        configs / "driver.toml",
        ("driver", "connection", json.dumps(connection)),
        ("node", "mode", '"MANUAL"'),
        ("node", "arm_on_start", "true"),
    )
    _edit(configs / "recorder.toml", ("recorder", "directory", f'"{logs}"'))
    _edit(
        configs / "shield.toml", ("node", "passthrough", "true" if shield_on is False else "false")
    )
    if vehicle_connection:
        from shield.demo.hil import load_hil_settings

        rate = repr(load_hil_settings(configs / "hil.toml").telemetry_rate_hz)
        _edit(configs / "camera.toml", ("synthetic", "pose_source", '"telemetry"'))
        _edit(configs / "perception.toml", ("sensors", "dvl", "false"))
        _edit(
            configs / "driver.toml",
            ("node", "telemetry_rate_hz", rate),
            ("telemetry_rates_hz", "ATTITUDE", rate),
            ("telemetry_rates_hz", "LOCAL_POSITION_NED", rate),
        )
    nodes = [n for n in NODES if not (n == "sim" and vehicle_connection)]
    lines = ['bus = "bus.toml"', "stop_timeout_s = 5.0", 'on_exit = "keep_running"', ""]
    for name in nodes:
        lines += ["[[node]]", f'name = "{name}"']
        if name != "router":
            lines.append(f'config = "{name}.toml"')
        lines.append("")
    launch_file = configs / "demo-launch.toml"
    launch_file.write_text("\n".join(lines))
    return DemoRun(folder, configs, launch_file, configs / "bus.toml", logs, mavlink_port)


@contextlib.contextmanager
def running_system(run: DemoRun) -> Iterator[object]:
    """Start every node of the run (bus.launch.Supervisor); stop them all on exit."""
    from bus.launch import Supervisor, load_launch_file

    supervisor = Supervisor(load_launch_file(run.launch_file))
    try:
        supervisor.start()
        yield supervisor
    finally:
        supervisor.stop()
