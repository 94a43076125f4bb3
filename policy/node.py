"""The policy node: state estimates in (perception/estimate), proposed commands out.

`rovshield node policy --config configs/policy.toml`. For every new estimate it runs the
actor (policy.actor.load_actor().act) on the estimate's mean and publishes the command on
rov/<vehicle>/policy/proposal, stamped now, source "policy". It proposes nothing - and the
shield, without a fresh proposal, fails closed - when the estimate is invalid, older than
max_estimate_age_s (its stamp's age plus its own age_s), or the actor refuses it. The
policy never reaches the command key (the bus ACL) or MAVLink.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import keys
from bus.config import ConfigError
from bus.messages import Command, StateEstimate
from bus.node import NodeConfig, run_node

__all__ = ["PolicySettings", "main", "policy_settings", "propose"]

log = logging.getLogger("policy")


@dataclass(frozen=True)
class PolicySettings:
    """weights: actor file ("" = shipped); max_estimate_age_s: freshness limit [s]."""

    weights: str = ""
    max_estimate_age_s: float = 0.3


def policy_settings(settings: Mapping[str, Any], where: str = "<policy config>") -> PolicySettings:
    """PolicySettings from the parsed configs/policy.toml ([node] table)."""
    node = settings.get("node", {})
    extra = sorted(set(node) - {"weights", "max_estimate_age_s"})
    if extra:
        raise ConfigError(f"{where}: [node]: unknown key(s) {extra}")
    weights = node.get("weights", "")
    if not isinstance(weights, str):
        raise ConfigError(f"{where}: key node.weights must be a path string")
    age = node.get("max_estimate_age_s", 0.3)
    if isinstance(age, bool) or not isinstance(age, (int, float)) or not 0.01 <= age <= 5.0:
        raise ConfigError(f"{where}: key node.max_estimate_age_s = {age!r}; allowed 0.01..5")
    return PolicySettings(weights=weights, max_estimate_age_s=float(age))


def propose(
    actor: Any, estimate: StateEstimate, received: float, now: float, max_age_s: float
) -> tuple[tuple[float, ...] | None, str]:
    """(command values, "") for a usable estimate, else (None, why not). Pure.

    Age of the information = (now - received) + estimate.age_s: the time it waited here plus
    the time since its last measurement at perception (received, now: time.monotonic()).
    """
    if not estimate.valid:
        return None, "estimate invalid"
    age = (now - received) + estimate.age_s
    if age > max_age_s:
        return None, f"estimate {age:.3f} s old (limit {max_age_s} s)"
    try:
        values = actor.act(estimate.mean)
    except ValueError as error:
        return None, f"actor refused the estimate: {error}"
    command = tuple(float(v) for v in values.tolist())
    if len(command) != 4 or not all(-1.0 <= v <= 1.0 for v in command):
        return None, f"actor output {command} not in [-1, 1]^4"
    return command, ""


def main(config: NodeConfig) -> int:
    """Run the policy node until SIGTERM/SIGINT."""
    from policy.actor import load_actor

    settings = policy_settings(config.settings, config.config_path or "<policy config>")
    weights = Path(settings.weights) if settings.weights else None
    try:
        actor = load_actor(weights)
    except (OSError, ValueError) as error:
        raise ConfigError(f"{config.config_path}: key node.weights: {error}") from None
    arrived = threading.Event()
    with run_node(config) as node:
        proposals = node.publisher(keys.POLICY_PROPOSAL, Command)
        estimates = node.subscriber(
            keys.PERCEPTION_ESTIMATE, StateEstimate, lambda _received: arrived.set()
        )
        last_seq = -1
        skipped = 0
        while node.running:
            node.tick()
            if not arrived.wait(timeout=0.25):
                continue
            arrived.clear()
            latest = estimates.latest()
            if latest is None or latest.message.seq == last_seq:
                continue
            last_seq = latest.message.seq
            now = time.monotonic()
            values, why = propose(
                actor, latest.message, latest.received, now, settings.max_estimate_age_s
            )
            if values is None:
                skipped += 1
                node.metrics["policy.skipped"] = float(skipped)
                node.set_status("warn", f"no proposal: {why}")
                continue
            proposals.put(
                Command.from_values(values, stamp=now, seq=proposals.next_seq(), source="policy")
            )
            node.set_status("ok")
    return 0
