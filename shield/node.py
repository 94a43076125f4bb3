"""The shield node: the only publisher of the approved-command key (ACL-enforced).

Every control period it takes the latest state estimate and proposal, runs the pure decision
(shield.runtime.decision.Shield.decide), and publishes the command it sends and the decision
(with reach boxes and compute time). Its own settings file is configs/shield.toml.
"""

from __future__ import annotations

import time

from bus import keys
from bus.config import ConfigError
from bus.messages import Command, MissionEvent, ShieldDecision, StateEstimate, Telemetry
from bus.node import NodeConfig, run_node
from shield.runtime.vehicle_mode import VehicleModeGuard

__all__ = ["main"]


def main(config: NodeConfig) -> int:
    """Run the shield until SIGTERM/SIGINT."""
    import torch

    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    torch.set_num_threads(1)
    settings = load_shield_settings(config.config_path or None)
    node_table = config.settings.get("node", {}) if config.settings else {}
    # passthrough: forward fresh proposals unverified. Only for the demo's "no shield" baseline.
    passthrough = bool(node_table.get("passthrough", False))
    try:
        guard = VehicleModeGuard(float(node_table.get("hold_settle_s", 0.08)))
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"{config.config_path or 'configs/shield.toml'}: key 'node.hold_settle_s': {err}"
        ) from err
    shield = Shield(settings, passthrough=passthrough)
    with run_node(config) as node:
        # The driver's telemetry: is the vehicle in a mode that obeys the commands sent?
        telemetry = node.subscriber(keys.DRIVER_TELEMETRY, Telemetry)
        estimates = node.subscriber(keys.PERCEPTION_ESTIMATE, StateEstimate)
        proposals = node.subscriber(keys.POLICY_PROPOSAL, Command)
        commands = node.publisher(keys.SHIELD_COMMAND, Command)
        decisions = node.publisher(keys.SHIELD_DECISION, ShieldDecision)
        missions = node.subscriber(keys.MISSION, MissionEvent)
        last_mission = None
        next_tick = time.monotonic()
        while node.running:
            node.tick()
            mission = missions.latest()
            if mission is not None and mission.received != last_mission:
                last_mission = mission.received
                if mission.message.event == "start":  # plans of the last mission prove nothing
                    shield.reset()
            estimate, proposal, reported = (
                estimates.latest(),
                proposals.latest(),
                telemetry.latest(),
            )
            if reported is not None:
                guard.observe(reported.message)
            decision = shield.decide(
                DecisionInput(
                    estimate=estimate.message if estimate else None,
                    proposal=proposal.message if proposal else None,
                    now=time.monotonic(),
                    vehicle_problem=guard.problem(estimate.message.stamp) if estimate else None,
                )
            )
            commands.put(decision.sent)
            decisions.put(decision)
            if decision.fallback == "neutral_unverified" and decision.verdict != "fail_closed":
                node.set_status("alarm", decision.reason)
            else:
                node.set_status("ok" if decision.verdict == "approve" else "warn", decision.reason)
            node.metrics["compute_ms"] = decision.compute_ms
            next_tick += settings.control_period_s
            if not node.sleep(max(0.0, next_tick - time.monotonic())):
                break
    return 0
