"""The shared node runner: config, session, heartbeat/health, clean shutdown.

A node is a short `main(config: NodeConfig) -> int` (see /work/coord/status/BUS.md):

    def main(config: NodeConfig) -> int:
        with run_node(config) as node:
            proposals = node.publisher(keys.POLICY_PROPOSAL, Command)
            estimates = node.subscriber(keys.PERCEPTION_ESTIMATE, StateEstimate)
            while node.sleep(0.1):          # False once SIGTERM/SIGINT arrived
                node.tick()                 # the main loop is alive (health watchdog)
                ...
        return 0

`run_node` opens the zenoh session (a client logging in as the node's name, or the router),
installs SIGTERM/SIGINT handlers that ask the loop to stop, and publishes Health on
rov/<vehicle>/health/<node> at 1 Hz: the status set with `node.set_status`, the uptime, the
subscribers' received/dropped counters and the node's own `node.metrics`. If the main loop
has called `tick()` before but not for `stall_after_s`, the heartbeat reports "warn: main loop
stalled". On leaving the block it publishes a last Health ("stopped", or "error" with the
exception when the block raised) and closes the session.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from bus import keys
from bus.config import BusConfig, load_bus_config, load_toml
from bus.messages import HEALTH_STATUSES, Health
from bus.pubsub import Publisher, Received, Subscriber
from bus.session import open_session

if TYPE_CHECKING:
    import zenoh

__all__ = [
    "HEARTBEAT_PERIOD_S",
    "Node",
    "NodeConfig",
    "install_early_stop_handlers",
    "load_node_config",
    "run_node",
]

T = TypeVar("T")
HEARTBEAT_PERIOD_S = 1.0
log = logging.getLogger("bus.node")


@dataclass(frozen=True)
class NodeConfig:
    """What a node's main() gets.

    name: the node ("policy", "shield", ...; also its bus user name); settings: the parsed
    TOML of the node's --config file (empty when none; the node validates its own keys and
    names config_path in errors); bus: the validated bus config; user: bus user to log in as
    (default: the node's name); router: True only for the router node.
    """

    name: str
    bus: BusConfig
    settings: Mapping[str, Any] = field(default_factory=dict)
    config_path: str = ""
    user: str = ""
    router: bool = False
    stall_after_s: float = 2.0

    @property
    def vehicle(self) -> str:
        return self.bus.vehicle


def load_node_config(
    name: str,
    config_path: str | Path | None = None,
    bus_path: str | Path | None = None,
    *,
    user: str | None = None,
) -> NodeConfig:
    """NodeConfig from the node's TOML (optional) and the bus TOML (default: see bus.config)."""
    settings = load_toml(config_path) if config_path is not None else {}
    return NodeConfig(
        name=name,
        bus=load_bus_config(bus_path),
        settings=settings,
        config_path=str(config_path or ""),
        user=user or name,
        router=name == "router",
    )


class Node:
    """A running node: publishers/subscribers on its vehicle's keys, health, stop flag."""

    def __init__(self, config: NodeConfig, session: zenoh.Session) -> None:
        self.config = config
        self.name = config.name
        self.session = session
        self.metrics: dict[str, float] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._status = ("ok", "")
        self._subscribers: list[Subscriber[Any]] = []
        self._publishers: list[Publisher[Any]] = []
        self._started = time.monotonic()
        self._last_tick: float | None = None
        self._health = Publisher(session, keys.health_key(config.vehicle, config.name), Health)

    # -- keys and endpoints ---------------------------------------------------------------
    def key(self, topic: str) -> str:
        """rov/<vehicle>/<topic> of this node's vehicle."""
        return keys.key(self.config.vehicle, topic)

    def publisher(self, topic: str, message_type: type[T]) -> Publisher[T]:
        """A typed publisher on rov/<vehicle>/<topic>."""
        publisher = Publisher(self.session, self.key(topic), message_type)
        self._publishers.append(publisher)
        return publisher

    def subscriber(
        self,
        topic: str,
        message_type: type[T] | None,
        callback: Callable[[Received[T]], None] | None = None,
    ) -> Subscriber[T]:
        """A typed subscriber on rov/<vehicle>/<topic> ("**" for all; None type: any)."""
        key = keys.all_keys(self.config.vehicle) if topic == "**" else self.key(topic)
        subscriber = Subscriber(self.session, key, message_type, callback, name=topic)
        self._subscribers.append(subscriber)
        return subscriber

    # -- health ---------------------------------------------------------------------------
    def set_status(self, status: str, detail: str = "") -> None:
        """What the next heartbeats report (one of bus.messages.HEALTH_STATUSES)."""
        if status not in HEALTH_STATUSES:
            raise ValueError(f"status {status!r} not one of {HEALTH_STATUSES}")
        with self._lock:
            self._status = (status, detail)

    def tick(self) -> None:
        """Call once per main-loop iteration: the heartbeat warns when this stops."""
        self._last_tick = time.monotonic()

    def health(self, status: str | None = None, detail: str | None = None) -> Health:
        """The Health message the node would publish now."""
        now = time.monotonic()
        with self._lock:
            current_status, current_detail = self._status
        if status is None:
            status, detail = current_status, current_detail
            if self._last_tick is not None and now - self._last_tick > self.config.stall_after_s:
                stalled = f"main loop stalled for {now - self._last_tick:.1f} s"
                if status == "ok":
                    status = "warn"
                detail = f"{detail}; {stalled}" if detail else stalled
        metrics: dict[str, float] = {}
        for sub in self._subscribers:
            for name, count in sub.counters().items():
                metrics[f"{name}.{sub.name}"] = float(count)
        for pub in self._publishers:
            metrics[f"sent.{keys.topic_of(pub.key)}"] = float(pub.sent)
        metrics.update(self.metrics)
        dropped = sum(v for k, v in metrics.items() if k.startswith("dropped."))
        if status == "ok" and dropped and not detail:
            detail = f"{int(dropped)} invalid message(s) dropped so far"
        return Health(
            stamp=now,
            seq=self._health.next_seq(),
            node=self.name,
            status=status,
            detail=detail or "",
            uptime_s=now - self._started,
            metrics=metrics,
        )

    def publish_health(self, status: str | None = None, detail: str | None = None) -> None:
        try:
            self._health.put(self.health(status, detail))
        except Exception as error:  # health must never take the node down
            log.warning("%s: cannot publish health: %r", self.name, error)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(HEARTBEAT_PERIOD_S):
            self.publish_health()

    # -- stopping -------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return not self._stop.is_set()

    def stop(self) -> None:
        """Ask the node to stop (what SIGTERM/SIGINT do)."""
        self._stop.set()

    def sleep(self, seconds: float) -> bool:
        """Wait up to `seconds`, waking early on stop; True while the node should keep running."""
        return not self._stop.wait(max(0.0, seconds))

    def wait(self) -> None:
        """Block until the node is asked to stop (for callback-only nodes)."""
        self._stop.wait()

    def _close_endpoints(self) -> None:
        for endpoint in [*self._subscribers, *self._publishers]:
            with contextlib.suppress(Exception):
                endpoint.close()


# Set by a SIGTERM/SIGINT that arrives before run_node installed its handlers (while the
# process is still importing or loading its config): run_node then stops at once, cleanly.
_EARLY_STOP = threading.Event()


def install_early_stop_handlers() -> None:
    """Make SIGTERM/SIGINT during start-up a clean stop (call first thing in a node process)."""

    def handler(_signum: int, _frame: object) -> None:
        _EARLY_STOP.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)


@contextlib.contextmanager
def _signals_stop(node: Node) -> Iterator[None]:
    if _EARLY_STOP.is_set():
        node.stop()
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be installed from the main thread (e.g. in tests)
        return

    def handler(signum: int, _frame: object) -> None:
        log.info("%s: %s received, stopping", node.name, signal.Signals(signum).name)
        node.stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def run_node(config: NodeConfig) -> Iterator[Node]:
    """Open the session, run the heartbeat, stop cleanly on SIGTERM/SIGINT (see module)."""
    user = config.user or config.name
    with open_session(config.bus, user, router=config.router) as session:
        node = Node(config, session)
        with _signals_stop(node):
            heartbeat = threading.Thread(
                target=node._heartbeat_loop, name=f"{config.name}-heartbeat", daemon=True
            )
            heartbeat.start()
            node.publish_health()
            final = ("stopped", "clean shutdown")
            try:
                yield node
            except BaseException as error:
                final = ("error", f"{type(error).__name__}: {error}")
                raise
            finally:
                node.stop()
                heartbeat.join(timeout=2 * HEARTBEAT_PERIOD_S)
                node.publish_health(*final)
                node._close_endpoints()
