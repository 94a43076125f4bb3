"""The launch file parser and the supervisor's stop/no-restart behaviour (dummy processes)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from bus.config import ConfigError
from bus.launch import LaunchFile, NodeSpec, Supervisor, load_launch_file

STUBBORN = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"
POLITE = "import time; time.sleep(60)"
CRASHING = "import sys; sys.exit(3)"


class _Scripted(Supervisor):
    """Runs a given Python snippet per node name instead of `rovshield node`."""

    def __init__(self, launch: LaunchFile, scripts: dict[str, str]) -> None:
        super().__init__(launch)
        self.scripts = scripts

    def command(self, spec: NodeSpec) -> list[str]:
        return [sys.executable, "-c", self.scripts[spec.name]]


def _launch(*names: str, timeout: float = 0.5) -> LaunchFile:
    return LaunchFile(nodes=tuple(NodeSpec(n) for n in names), bus=None, stop_timeout_s=timeout)


@pytest.mark.integration
def test_stop_sigterms_in_reverse_order_and_kills_stragglers() -> None:
    supervisor = _Scripted(_launch("a", "b"), {"a": POLITE, "b": STUBBORN})
    supervisor.start()
    time.sleep(0.5)  # let the stubborn one install its SIG_IGN
    started = time.monotonic()
    codes = supervisor.stop()
    assert list(codes) == ["b", "a"]  # reverse start order
    assert codes == {"b": -9, "a": -15}  # b ignored SIGTERM: killed after the timeout
    assert time.monotonic() - started < 5


@pytest.mark.integration
def test_an_exited_node_is_reported_once_and_not_restarted() -> None:
    supervisor = _Scripted(_launch("ok", "bad"), {"ok": POLITE, "bad": CRASHING})
    supervisor.start()
    deadline = time.monotonic() + 10
    exited: list[tuple[str, int]] = []
    while not exited and time.monotonic() < deadline:
        exited = supervisor.exited()
        time.sleep(0.05)
    assert exited == [("bad", 3)]
    time.sleep(0.3)
    assert supervisor.exited() == []  # reported once
    assert supervisor.alive() == ["ok"]  # "bad" stays down
    assert len(supervisor.running) == 2  # no new process was started for it
    supervisor.stop()


def test_launch_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    (tmp_path / "rec.toml").write_text("")
    good = '[[node]]\nname = "router"\n[[node]]\nname = "recorder"\nconfig = "rec.toml"\n'
    path = tmp_path / "launch.toml"
    path.write_text(good)
    launch = load_launch_file(path, ("router", "recorder"))
    assert [n.name for n in launch.nodes] == ["router", "recorder"]
    assert launch.nodes[1].config == tmp_path / "rec.toml"
    cases = {
        good.replace('"rec.toml"', '"missing.toml"'): "node[1].config",
        good.replace('"router"', '"recorder"'): "listed twice",
        good + "start_delay_s = -1\n": "start_delay_s",
        'on_exit = "restart"\n' + good: "on_exit",
        "stop_timeout_s = 0\n" + good: "stop_timeout_s",
        "": "at least one [[node]]",
        good.replace('"router"', '"toaster"'): "node[0].name",
    }
    for text, expected in cases.items():
        path.write_text(text)
        with pytest.raises(ConfigError) as caught:
            load_launch_file(path, ("router", "recorder"))
        assert str(path) in str(caught.value) and expected in str(caught.value), expected


def test_shipped_launch_file_lists_the_on_vehicle_set() -> None:
    from bus.config import repo_root
    from shield.cli.commands.node import NODE_MAINS

    launch = load_launch_file(repo_root() / "configs" / "launch.toml", tuple(NODE_MAINS))
    names = [n.name for n in launch.nodes]
    assert names[0] == "router"  # the listening, enforcing session comes first
    assert set(names) == {
        "router",
        "recorder",
        "driver",
        "camera",
        "perception",
        "policy",
        "shield",
    }
