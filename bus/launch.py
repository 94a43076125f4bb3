"""The launch file (configs/launch.toml) and a supervisor that runs nodes as processes.

Launch file:
    bus = "bus.toml"                  # relative to the launch file (optional)
    stop_timeout_s = 5.0              # SIGTERM, then SIGKILL after this long
    on_exit = "stop_all"              # a node exited: "stop_all" or "keep_running"
    [[node]]
    name = "router"                   # a node name of `rovshield node`
    config = "recorder.toml"          # its --config, relative to the launch file (optional)
    start_delay_s = 0.0               # wait this long before starting it (optional)
    enabled = true                    # (optional)

`Supervisor.start()` starts the nodes in file order (each `python -m shield.cli node NAME
--config ... --bus ...`, in its own process group so that a terminal's Ctrl-C reaches only
the supervisor), `stop()` stops them in reverse order (SIGTERM, SIGKILL after the timeout).
A node that exits on its own is never restarted: it is reported (`exited()`), and with
on_exit = "stop_all" the supervisor stops the rest.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from bus.config import ConfigError, load_toml

__all__ = ["LaunchFile", "NodeProcess", "NodeSpec", "Supervisor", "load_launch_file"]

_ON_EXIT = ("stop_all", "keep_running")


@dataclass(frozen=True)
class NodeSpec:
    """One node to launch: name, --config path (or None), delay before starting it."""

    name: str
    config: Path | None = None
    start_delay_s: float = 0.0


@dataclass(frozen=True)
class LaunchFile:
    """The parsed launch file (see module docstring)."""

    nodes: tuple[NodeSpec, ...]
    bus: Path | None
    stop_timeout_s: float = 5.0
    on_exit: str = "stop_all"
    path: str = ""


def load_launch_file(path: str | Path, known_nodes: tuple[str, ...] = ()) -> LaunchFile:
    """Parse and check a launch file; ConfigError naming file, key and what is allowed."""
    path = Path(path)
    where = str(path)
    data = load_toml(path)
    unknown = sorted(set(data) - {"bus", "stop_timeout_s", "on_exit", "node"})
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {unknown}; allowed: bus, stop_timeout_s, on_exit, [[node]]"
        )
    base = path.parent

    def relative(value: object, key: str) -> Path:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where}: key {key} must be a non-empty path string")
        candidate = Path(value)
        return candidate if candidate.is_absolute() else base / candidate

    bus = relative(data["bus"], "bus") if "bus" in data else None
    timeout = data.get("stop_timeout_s", 5.0)
    if (
        isinstance(timeout, bool)
        or not isinstance(timeout, (int, float))
        or not 0.1 <= timeout <= 120
    ):
        raise ConfigError(f"{where}: key stop_timeout_s = {timeout!r}; allowed 0.1..120")
    on_exit = data.get("on_exit", "stop_all")
    if on_exit not in _ON_EXIT:
        raise ConfigError(f"{where}: key on_exit = {on_exit!r}; allowed: {', '.join(_ON_EXIT)}")
    entries = data.get("node", [])
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{where}: needs at least one [[node]] table")
    nodes = []
    seen = set()
    for i, entry in enumerate(entries):
        key = f"node[{i}]"
        extra = sorted(set(entry) - {"name", "config", "start_delay_s", "enabled"})
        if extra:
            raise ConfigError(f"{where}: {key}: unknown key(s) {extra}")
        name = entry.get("name")
        if not isinstance(name, str) or (known_nodes and name not in known_nodes):
            raise ConfigError(
                f"{where}: key {key}.name = {name!r}; allowed: {', '.join(known_nodes) or 'a name'}"
            )
        if name in seen:
            raise ConfigError(f"{where}: node {name!r} is listed twice")
        seen.add(name)
        enabled = entry.get("enabled", True)
        if not isinstance(enabled, bool):
            raise ConfigError(f"{where}: key {key}.enabled must be true or false")
        delay = entry.get("start_delay_s", 0.0)
        if isinstance(delay, bool) or not isinstance(delay, (int, float)) or not 0 <= delay <= 60:
            raise ConfigError(f"{where}: key {key}.start_delay_s = {delay!r}; allowed 0..60")
        config = relative(entry["config"], f"{key}.config") if "config" in entry else None
        if config is not None and not config.is_file():
            raise ConfigError(f"{where}: key {key}.config: file {config} not found")
        if enabled:
            nodes.append(NodeSpec(name=name, config=config, start_delay_s=float(delay)))
    return LaunchFile(
        nodes=tuple(nodes), bus=bus, stop_timeout_s=float(timeout), on_exit=on_exit, path=where
    )


@dataclass
class NodeProcess:
    spec: NodeSpec
    process: subprocess.Popen[bytes]
    reported: bool = False


class Supervisor:
    """Starts, watches and stops the nodes of a launch file (no restarts, ever)."""

    def __init__(self, launch: LaunchFile, *, bus: Path | None = None, python: str | None = None):
        self.launch = launch
        self.bus = bus or launch.bus
        self.python = python or sys.executable
        self.running: list[NodeProcess] = []

    def command(self, spec: NodeSpec) -> list[str]:
        """The command line that runs one node."""
        cmd = [self.python, "-m", "shield.cli", "node", spec.name]
        if spec.config is not None:
            cmd += ["--config", str(spec.config)]
        if self.bus is not None:
            cmd += ["--bus", str(self.bus)]
        return cmd

    def start(self, stop_requested: object = None) -> None:
        """Start every node in order (honouring start delays; `stop_requested()` aborts)."""
        env = dict(os.environ)
        # Nodes do small matrix products on a latency budget: a BLAS thread pool only slows
        # them down (5-10x measured here), and the nodes share the cores with each other.
        for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(variable, "1")
        if self.bus is not None:
            env["ROVSHIELD_BUS_CONFIG"] = str(self.bus)
        for spec in self.launch.nodes:
            deadline = time.monotonic() + spec.start_delay_s
            while time.monotonic() < deadline:
                if callable(stop_requested) and stop_requested():
                    return
                time.sleep(0.05)
            process = subprocess.Popen(self.command(spec), env=env, start_new_session=True)
            self.running.append(NodeProcess(spec, process))

    def exited(self) -> list[tuple[str, int]]:
        """Nodes that exited since the last call: (name, exit code). Never restarted."""
        out = []
        for node in self.running:
            code = node.process.poll()
            if code is not None and not node.reported:
                node.reported = True
                out.append((node.spec.name, code))
        return out

    def alive(self) -> list[str]:
        return [n.spec.name for n in self.running if n.process.poll() is None]

    def stop(self) -> dict[str, int]:
        """SIGTERM every running node in reverse start order, SIGKILL stragglers; exit codes."""
        codes: dict[str, int] = {}
        for node in reversed(self.running):
            if node.process.poll() is None:
                node.process.send_signal(signal.SIGTERM)
                try:
                    node.process.wait(timeout=self.launch.stop_timeout_s)
                except subprocess.TimeoutExpired:
                    node.process.kill()
                    node.process.wait(timeout=5)
            codes[node.spec.name] = int(node.process.returncode)
        return codes
