"""The bus router node: the one listening zenoh session that authenticates and enforces the ACL.

`rovshield node router` (started first by `rovshield up`). It carries no application logic;
its heartbeat on rov/<vehicle>/health/router shows the bus is up.
"""

from __future__ import annotations

from bus.node import NodeConfig, run_node

__all__ = ["main"]


def main(config: NodeConfig) -> int:
    """Run the router until SIGTERM/SIGINT."""
    with run_node(config) as node:
        while node.sleep(0.5):
            node.tick()
    return 0
