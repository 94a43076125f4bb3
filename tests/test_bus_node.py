"""The node runner: health reports, the stall watchdog, error and clean shutdown, config."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bus import keys
from bus.config import ConfigError, load_bus_config
from bus.messages import Command, Health
from bus.node import NodeConfig, run_node
from bus.pubsub import Publisher, Received, Subscriber
from bus.session import open_session
from bus.testing import free_tcp_port, write_bus_config

pytestmark = pytest.mark.integration


@pytest.fixture()
def bus(tmp_path: Path) -> Iterator[object]:
    config = load_bus_config(write_bus_config(tmp_path, free_tcp_port(), connect_timeout_s=3))
    with open_session(config, "router", router=True):
        yield config


def test_health_counts_drops_and_reports_stall_then_stopped(bus) -> None:  # noqa: ANN001
    seen: list[Received[Health]] = []
    with open_session(bus, "observer") as observer:
        Subscriber(observer, keys.health_key(bus.vehicle, "policy"), Health, seen.append)
        rogue = Publisher(observer, keys.key(bus.vehicle, keys.PERCEPTION_ESTIMATE), Command)
        config = NodeConfig(name="policy", bus=bus, stall_after_s=0.5)
        with run_node(config) as node:
            node.subscriber(keys.PERCEPTION_ESTIMATE, None)
            node.metrics["decisions"] = 3.0
            node.tick()
            time.sleep(0.3)
            rogue.put_raw(b"\x00garbage")
            time.sleep(1.6)  # no tick: the watchdog notices
            health = node.health()
            assert health.status == "warn" and "stalled" in health.detail
            assert health.metrics["dropped.corrupt.perception/estimate"] == 1.0
            assert health.metrics["decisions"] == 3.0
        time.sleep(0.3)
    statuses = [r.message.status for r in seen]
    assert statuses[0] == "ok" and statuses[-1] == "stopped"
    assert "warn" in statuses


def test_an_exception_in_the_node_is_reported_as_error(bus) -> None:  # noqa: ANN001
    seen: list[Received[Health]] = []
    with open_session(bus, "observer") as observer:
        Subscriber(observer, keys.health_key(bus.vehicle, "driver"), Health, seen.append)
        time.sleep(0.2)
        with pytest.raises(RuntimeError, match="boom"), run_node(NodeConfig("driver", bus)):
            time.sleep(0.2)
            raise RuntimeError("boom")
        time.sleep(0.3)
    assert seen[-1].message.status == "error" and "boom" in seen[-1].message.detail


def test_node_sleep_returns_false_after_stop(bus) -> None:  # noqa: ANN001
    with run_node(NodeConfig("camera", bus)) as node:
        assert node.sleep(0.01)
        node.stop()
        started = time.monotonic()
        assert not node.sleep(5.0)
        assert time.monotonic() - started < 0.5


def test_bad_bus_configs_name_file_and_key(tmp_path: Path) -> None:
    good = write_bus_config(tmp_path, 7000, connect_timeout_s=10.0).read_text()
    cases = {
        "router_endpoint": (good.replace("tcp/127.0.0.1:7000", "udp/x"), "bus.router_endpoint"),
        "port": (good.replace("127.0.0.1:7000", "127.0.0.1:99999"), "bus.router_endpoint"),
        "timeout": (good.replace("connect_timeout_s = 10.0", "connect_timeout_s = -1"), "timeout"),
        "writer": (good.replace('["shield"]', '["nobody"]'), "command_writers"),
        "password": (good.replace('shield = "shield-demo-pw"', "shield = 3"), "auth.users.shield"),
        "table": (good + "\n[extra]\n", "unknown table"),
        "toml": (good + "\n[[[", "not valid TOML"),
    }
    for name, (text, expected) in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        with pytest.raises(ConfigError) as caught:
            load_bus_config(path)
        assert str(path) in str(caught.value) and expected in str(caught.value), name
    with pytest.raises(ConfigError, match="file not found"):
        load_bus_config(tmp_path / "missing.toml")
