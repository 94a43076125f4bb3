"""`rovshield node NAME --config FILE`: run one node of the on-vehicle system in this process.

Each node is a `main(config: bus.node.NodeConfig) -> int` in its package, found through
NODE_MAINS ("module:function"), so a node whose module is not there yet gives a clear error
instead of an ImportError trace. The bus config is --bus, else $ROVSHIELD_BUS_CONFIG, else
configs/bus.toml. Exit codes: the node's, 2 for bad input (unknown node, bad config), 1 when
the bus cannot be reached or the node failed.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable
from typing import Any

NAME = "node"
HELP = "Run one on-vehicle node (camera, perception, policy, shield, driver, recorder, router)."

# Node name -> "module:function" of its main(config: NodeConfig) -> int.
NODE_MAINS: dict[str, str] = {
    "router": "bus.router:main",
    "camera": "drivers.camera_node:main",
    "perception": "perception.node:main",
    "policy": "policy.node:main",
    "shield": "shield.node:main",
    "driver": "drivers.node:main",
    "recorder": "shield.recorder:main",
    "sim": "sim_stub.node:main",
}


class NodeLookupError(LookupError):
    """The node name is unknown or its main cannot be imported."""


def resolve_main(name: str) -> Callable[[Any], int]:
    """The main function of node `name` (NodeLookupError naming what is missing)."""
    try:
        target = NODE_MAINS[name]
    except KeyError:
        raise NodeLookupError(
            f"unknown node {name!r}; known nodes: {', '.join(sorted(NODE_MAINS))}"
        ) from None
    module_name, _, function_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        raise NodeLookupError(
            f"node {name!r}: its module {module_name} cannot be imported ({error}); "
            "is that part installed yet?"
        ) from None
    main = getattr(module, function_name, None)
    if not callable(main):
        raise NodeLookupError(f"node {name!r}: {module_name} has no function {function_name}()")
    return main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help=f"node name: {', '.join(sorted(NODE_MAINS))}")
    parser.add_argument("--config", default=None, help="the node's TOML config file")
    parser.add_argument("--bus", default=None, help="bus config (default: configs/bus.toml)")
    parser.add_argument("--user", default=None, help="bus user to log in as (default: NAME)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING"])


def run(args: argparse.Namespace) -> int:
    from bus.node import install_early_stop_handlers

    install_early_stop_handlers()  # a stop during the imports below is a clean stop

    from bus.config import ConfigError
    from bus.node import load_node_config
    from bus.session import BusConnectError

    logging.basicConfig(
        level=args.log_level,
        format=f"%(asctime)s {args.name} %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        main = resolve_main(args.name)
        config = load_node_config(args.name, args.config, args.bus, user=args.user)
    except (NodeLookupError, ConfigError) as error:
        print(f"rovshield node: {error}", file=sys.stderr)
        return 2
    try:
        return int(main(config) or 0)
    except ConfigError as error:
        print(f"rovshield node {args.name}: {error}", file=sys.stderr)
        return 2
    except BusConnectError as error:
        print(f"rovshield node {args.name}: {error}", file=sys.stderr)
        return 1
