"""Zenoh key expressions of the rovshield bus: `rov/<vehicle>/<topic>`, one key per message type.

The topic names are the contract (CONTRACTS.md section 6); `key(vehicle, topic)` builds a key,
`TOPIC_TYPES` says which message type travels on each topic (the recorder and the codec tests
use it), and `topic_of(key)` goes back from a received key to its topic.
"""

from __future__ import annotations

__all__ = [
    "ALL_VEHICLES",
    "CAMERA_FRAME",
    "DRIVER_TELEMETRY",
    "HEALTH_PREFIX",
    "MISSION",
    "PERCEPTION_ESTIMATE",
    "POLICY_PROPOSAL",
    "ROOT",
    "SHIELD_COMMAND",
    "SHIELD_DECISION",
    "SIM_COLLISION",
    "SIM_TRUTH",
    "TOPICS",
    "TOPIC_TYPE_NAMES",
    "BadKeyError",
    "all_keys",
    "health_key",
    "key",
    "message_type_for_key",
    "topic_of",
    "vehicle_of",
]

ROOT = "rov"

CAMERA_FRAME = "camera/frame"
PERCEPTION_ESTIMATE = "perception/estimate"
POLICY_PROPOSAL = "policy/proposal"
# The approved command: only the shield's user may put here (zenoh ACL, configs/bus.toml).
SHIELD_COMMAND = "shield/command"
SHIELD_DECISION = "shield/decision"
DRIVER_TELEMETRY = "driver/telemetry"
SIM_TRUTH = "sim/truth"
SIM_COLLISION = "sim/collision"
MISSION = "mission"
HEALTH_PREFIX = "health"

TOPICS: tuple[str, ...] = (
    CAMERA_FRAME,
    PERCEPTION_ESTIMATE,
    POLICY_PROPOSAL,
    SHIELD_COMMAND,
    SHIELD_DECISION,
    DRIVER_TELEMETRY,
    SIM_TRUTH,
    SIM_COLLISION,
    MISSION,
)

# Message class name (in bus.messages) carried by each topic; health/<node> carries Health.
TOPIC_TYPE_NAMES: dict[str, str] = {
    CAMERA_FRAME: "Frame",
    PERCEPTION_ESTIMATE: "StateEstimate",
    POLICY_PROPOSAL: "Command",
    SHIELD_COMMAND: "Command",
    SHIELD_DECISION: "ShieldDecision",
    DRIVER_TELEMETRY: "Telemetry",
    SIM_TRUTH: "SimTruth",
    SIM_COLLISION: "SimTruth",
    MISSION: "MissionEvent",
    HEALTH_PREFIX: "Health",
}

ALL_VEHICLES = f"{ROOT}/**"


class BadKeyError(ValueError):
    """A key expression or a name in it is malformed (names the bad part)."""


def _check_chunk(name: str, what: str) -> str:
    if not name or any(c in name for c in "/*$?#") or name != name.strip():
        raise BadKeyError(f"{what} {name!r} must be a non-empty name without / * $ ? # or spaces")
    return name


def key(vehicle: str, topic: str) -> str:
    """`rov/<vehicle>/<topic>` for one of `TOPICS` (or `health/<node>`)."""
    _check_chunk(vehicle, "vehicle")
    if topic not in TOPICS and not topic.startswith(HEALTH_PREFIX + "/"):
        raise BadKeyError(f"unknown topic {topic!r}; known: {', '.join(TOPICS)}, health/<node>")
    return f"{ROOT}/{vehicle}/{topic}"


def health_key(vehicle: str, node: str) -> str:
    """`rov/<vehicle>/health/<node>`: the node's 1 Hz heartbeat and health report."""
    return key(vehicle, f"{HEALTH_PREFIX}/{_check_chunk(node, 'node')}")


def all_keys(vehicle: str) -> str:
    """Key expression matching every key of one vehicle (`rov/<vehicle>/**`)."""
    return f"{ROOT}/{_check_chunk(vehicle, 'vehicle')}/**"


def _split(key_expr: str) -> tuple[str, str]:
    parts = key_expr.split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT or not parts[1] or not parts[2]:
        raise BadKeyError(f"key {key_expr!r} is not of the form {ROOT}/<vehicle>/<topic>")
    return parts[1], parts[2]


def vehicle_of(key_expr: str) -> str:
    """The vehicle name in `rov/<vehicle>/<topic>`."""
    return _split(key_expr)[0]


def topic_of(key_expr: str) -> str:
    """The topic in `rov/<vehicle>/<topic>` (e.g. "policy/proposal", "health/shield")."""
    return _split(key_expr)[1]


def message_type_for_key(key_expr: str) -> str:
    """Name of the bus.messages class carried on a key; BadKeyError for an unknown topic."""
    topic = topic_of(key_expr)
    if topic.startswith(HEALTH_PREFIX + "/"):
        return TOPIC_TYPE_NAMES[HEALTH_PREFIX]
    try:
        return TOPIC_TYPE_NAMES[topic]
    except KeyError:
        raise BadKeyError(f"key {key_expr!r}: unknown topic {topic!r}") from None
