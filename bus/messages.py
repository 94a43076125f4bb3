"""The typed messages of the rovshield bus (CONTRACTS.md section 6).

Every message is a frozen, keyword-only dataclass with
    stamp  float  monotonic seconds (time.monotonic()) when the message was made; the Linux
                  monotonic clock is shared by all processes of one host, so a receiver on the
                  same computer computes ages as `time.monotonic() - msg.stamp`
    seq    int    per-publisher sequence number, >= 0, +1 per message
Fields are checked when a message is built (bus.fields.check_message): non-finite numbers,
wrong shapes (8 states, 8x8 covariance, N x 8 reach boxes), unknown choices and commands
outside [-1, 1] raise `bus.fields.MessageError` - an invalid message cannot exist, on the
sender's side or after decoding. Sequences (lists, numpy arrays) are stored as tuples of floats.

State vectors are in the contract's order ("x", "y", "z", "psi", "u", "v", "w", "r") and the
command in ("surge", "sway", "heave", "yaw") (see shield/plant/state.py).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from bus.fields import MessageError, bounded, check_message, choice, matrix, vector

__all__ = [
    "FRAME_ENCODINGS",
    "HEALTH_STATUSES",
    "MESSAGE_TYPES",
    "MISSION_OUTCOMES",
    "N_COMMANDS",
    "N_STATES",
    "VERDICTS",
    "Command",
    "Frame",
    "Health",
    "Message",
    "MissionEvent",
    "ShieldDecision",
    "SimTruth",
    "StateEstimate",
    "Telemetry",
    "PASS_THROUGH_MODES",
    "UNVERIFIED_NEUTRAL_SOURCE",
]

# Sizes of the docking state and the command (shield.plant.state defines the names; the bus
# keeps its own copy of the sizes so that it imports no other part; a test checks they agree).
N_STATES = 8
N_COMMANDS = 4

FRAME_ENCODINGS = ("mono8", "bgr8", "rgb8", "jpeg")
_BYTES_PER_PIXEL = {"mono8": 1, "bgr8": 3, "rgb8": 3}
VERDICTS = ("approve", "veto", "fail_closed")
HEALTH_STATUSES = ("ok", "warn", "alarm", "error", "stopped")
MISSION_OUTCOMES = ("docked", "collision", "timeout")
# Command.source of the shield's fail-closed output: neutral that no proof covers (no valid
# estimate, or no candidate verified); the driver holds depth when it lasts.
UNVERIFIED_NEUTRAL_SOURCE = "fallback:neutral_unverified"
# Autopilot modes in which the pilot input (MANUAL_CONTROL) is the thrust the shield's model
# assumes; in the others (depth / position hold) ArduSub's own controllers override some of it.
PASS_THROUGH_MODES = frozenset({"MANUAL", "STABILIZE", "ACRO"})


# Field makers (a dataclasses.Field must not be shared between fields, hence functions).
def _seq():  # noqa: ANN202 - returns a dataclasses.Field
    return bounded(0, 2**63 - 1)


def _non_negative(**kwargs):  # noqa: ANN202
    return bounded(0.0, float("inf"), **kwargs)


def _unit():  # noqa: ANN202
    return bounded(-1.0, 1.0)


def _require(condition: bool, reason: str, field: str, detail: str) -> None:
    if not condition:
        raise MessageError(reason, field, detail)


@dataclass(frozen=True, kw_only=True)
class Frame:
    """A camera image. data: raw rows (height * width * channels bytes, row-major) or JPEG."""

    stamp: float
    seq: int = _seq()
    width: int = bounded(1, 16384)
    height: int = bounded(1, 16384)
    encoding: str = choice(*FRAME_ENCODINGS)
    data: bytes

    def __post_init__(self) -> None:
        check_message(self)
        if self.encoding in _BYTES_PER_PIXEL:
            expected = self.width * self.height * _BYTES_PER_PIXEL[self.encoding]
            _require(
                len(self.data) == expected,
                "bad_shape",
                "data",
                f"{self.encoding} {self.width}x{self.height} needs {expected} bytes, "
                f"got {len(self.data)}",
            )


@dataclass(frozen=True, kw_only=True)
class StateEstimate:
    """Perception's estimate of the docking state with an interval that bounds the truth.

    mean (8,), covariance (8, 8), lower/upper (8,) the observation interval [units of each
    state: m, rad, m/s, rad/s]; valid False means "do not act on this" (no marker yet, filter
    diverged); age_s: seconds since the last marker measurement entered the filter.
    """

    stamp: float
    seq: int = _seq()
    mean: tuple[float, ...] = vector(N_STATES)
    covariance: tuple[tuple[float, ...], ...] = matrix(N_STATES, N_STATES)
    lower: tuple[float, ...] = vector(N_STATES)
    upper: tuple[float, ...] = vector(N_STATES)
    valid: bool
    age_s: float = _non_negative()

    def __post_init__(self) -> None:
        check_message(self)
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            _require(lo <= hi, "bad_value", f"lower[{i}]", f"lower {lo} > upper {hi}")

    @classmethod
    def around(
        cls, mean: object, half_widths: object, *, stamp: float, seq: int, valid: bool = True
    ) -> StateEstimate:
        """The interval mean +- half_widths (8 each), with a diagonal covariance of
        (half_widths)^2 and age 0: for tests, benchmarks and tools that start from a box."""
        centre = [float(v) for v in mean]  # type: ignore[attr-defined]
        half = [float(v) for v in half_widths]  # type: ignore[attr-defined]
        return cls(
            stamp=stamp,
            seq=seq,
            mean=tuple(centre),
            covariance=tuple(
                tuple(h * h if i == j else 0.0 for j in range(len(half)))
                for i, h in enumerate(half)
            ),
            lower=tuple(c - h for c, h in zip(centre, half, strict=True)),
            upper=tuple(c + h for c, h in zip(centre, half, strict=True)),
            valid=valid,
            age_s=0.0,
        )


@dataclass(frozen=True, kw_only=True)
class Command:
    """A thrust command in the body frame, each component in [-1, 1] (CONTRACTS.md 1).

    source: who made it, e.g. "policy", "shield", "fallback:neutral", "driver:deadman",
    UNVERIFIED_NEUTRAL_SOURCE.
    apply_at: when the command is to start acting [monotonic s, the clock of `stamp`]: the
    driver holds it until then and sends it at that instant (the shield's proof assumes the
    previous command acts until apply_at; drivers/command_gate.py). None (the default, and
    what a payload without the field decodes to): act at once, on arrival.
    """

    stamp: float
    seq: int = _seq()
    surge: float = _unit()
    sway: float = _unit()
    heave: float = _unit()
    yaw: float = _unit()
    source: str = ""
    apply_at: float | None = _non_negative(default=None)

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(surge, sway, heave, yaw)."""
        return (self.surge, self.sway, self.heave, self.yaw)

    @classmethod
    def from_values(
        cls,
        values: object,
        *,
        stamp: float,
        seq: int,
        source: str,
        apply_at: float | None = None,
    ) -> Command:
        """From 4 numbers (surge, sway, heave, yaw), e.g. an actor's output array."""
        items = list(values.tolist() if hasattr(values, "tolist") else values)  # type: ignore[attr-defined]
        _require(len(items) == N_COMMANDS, "bad_shape", "values", f"need 4, got {len(items)}")
        surge, sway, heave, yaw = items
        return cls(
            stamp=stamp,
            seq=seq,
            surge=surge,
            sway=sway,
            heave=heave,
            yaw=yaw,
            source=source,
            apply_at=apply_at,
        )

    @classmethod
    def neutral(cls, *, stamp: float, seq: int, source: str) -> Command:
        """Zero thrust on every axis."""
        return cls(stamp=stamp, seq=seq, surge=0.0, sway=0.0, heave=0.0, yaw=0.0, source=source)

    def __post_init__(self) -> None:
        check_message(self)


@dataclass(frozen=True, kw_only=True)
class ShieldDecision:
    """One decision of the shield, published every control period.

    verdict: "approve" (proposal verified safe and sent), "veto" (proposal not proven safe;
    a verified fallback, or neutral, sent), "fail_closed" (no usable input: stale/invalid
    estimate or proposal, overrun; fallback sent). reason: why, in words. proposed: the
    policy's command (None if there was none); sent: what went to shield/command. fallback:
    name of the fallback candidate sent ("" when approved). reach_lower/upper (N, 8): the
    verified reach boxes of the sent command's N steps (empty if nothing verified).
    compute_ms: time spent deciding. estimate_seq / proposal_seq: seq of the inputs (-1: none).
    """

    stamp: float
    seq: int = _seq()
    verdict: str = choice(*VERDICTS)
    reason: str
    proposed: Command | None
    sent: Command
    fallback: str = ""
    verified: bool
    reach_lower: tuple[tuple[float, ...], ...] = matrix(None, N_STATES)
    reach_upper: tuple[tuple[float, ...], ...] = matrix(None, N_STATES)
    compute_ms: float = _non_negative()
    estimate_seq: int = bounded(-1, 2**63 - 1, default=-1)
    proposal_seq: int = bounded(-1, 2**63 - 1, default=-1)

    def __post_init__(self) -> None:
        check_message(self)
        _require(
            len(self.reach_lower) == len(self.reach_upper),
            "bad_shape",
            "reach_upper",
            f"{len(self.reach_lower)} lower boxes but {len(self.reach_upper)} upper boxes",
        )
        for k, (lo_row, hi_row) in enumerate(zip(self.reach_lower, self.reach_upper, strict=True)):
            for i, (lo, hi) in enumerate(zip(lo_row, hi_row, strict=True)):
                _require(lo <= hi, "bad_value", f"reach_lower[{k}][{i}]", f"{lo} > upper {hi}")


@dataclass(frozen=True, kw_only=True)
class Telemetry:
    """What the driver reports from the autopilot (ArduSub or the stub).

    roll/pitch/yaw [rad], depth_m [m, +down]; pose (x, y, z, psi) in the cage frame when the
    vehicle knows it (the stub and HIL set-ups do; a real ROV without positioning does not);
    sent: the last command written as MANUAL_CONTROL (normalised back to [-1, 1]);
    command_age_s: age of the approved command it came from (the dead-man sends neutral when
    that exceeds its limit); heartbeat_age_s: seconds since the autopilot's last HEARTBEAT;
    holding: the driver has asked the autopilot for a hold mode (its dead-man) and not yet had
    the way back acknowledged: pilot input does not act as the shield's model assumes (set
    before the request goes out, cleared after the return is acknowledged).
    Rate sensors (optional, None when not reported): yaw_rate_rad_s = ATTITUDE.yawspeed
    [rad/s] (the gyro) and attitude_age_s its age [s] at `stamp`; velocity_ned =
    LOCAL_POSITION_NED (vx, vy, vz) [m/s] (a DVL through ArduSub; a vehicle without one
    reports none or zeros, so users decide by configuration) and velocity_age_s its age [s].
    """

    stamp: float
    seq: int = _seq()
    connected: bool
    armed: bool
    mode: str
    roll: float | None = None
    pitch: float | None = None
    yaw: float | None = None
    depth_m: float | None = None
    pose: tuple[float, ...] | None = vector(4, default=None)
    battery_v: float | None = None
    sent: Command | None = None
    command_age_s: float | None = None
    heartbeat_age_s: float | None = None
    deadman: bool = False
    holding: bool = False
    yaw_rate_rad_s: float | None = None
    attitude_age_s: float | None = None
    velocity_ned: tuple[float, ...] | None = vector(3, default=None)
    velocity_age_s: float | None = None

    def __post_init__(self) -> None:
        check_message(self)

    def override_reason(self) -> str | None:
        """Why the pilot input may not be what acts as thrust (the driver's hold, a mode that
        is not pass-through, a disarmed vehicle), or None when it is."""
        if self.holding:
            return "the driver holds the vehicle (dead-man)"
        if self.mode not in PASS_THROUGH_MODES:
            return f"vehicle in {self.mode}"
        if not self.armed:
            return "vehicle disarmed"
        return None


@dataclass(frozen=True, kw_only=True)
class SimTruth:
    """The simulator's true state (8,) and contact truth (on sim/truth; on sim/collision when
    a collision starts). sim_time_s: simulated seconds since the mission started."""

    stamp: float
    seq: int = _seq()
    state: tuple[float, ...] = vector(N_STATES)
    collided: bool
    docked: bool
    sim_time_s: float = 0.0
    mission_id: str = ""

    def __post_init__(self) -> None:
        check_message(self)


@dataclass(frozen=True, kw_only=True)
class MissionEvent:
    """Start or end of a docking mission (the reliability tool reads these from the log).

    initial_state (8,): at "start", the observation-interval centre (or the sim truth when
    known); outcome: None at "start", one of MISSION_OUTCOMES at "end".
    """

    stamp: float
    seq: int = _seq()
    event: str = choice("start", "end")
    mission_id: str
    initial_state: tuple[float, ...] = vector(N_STATES)
    outcome: str | None = choice(*MISSION_OUTCOMES, default=None)

    def __post_init__(self) -> None:
        check_message(self)
        _require(bool(self.mission_id), "bad_value", "mission_id", "must not be empty")
        if self.event == "end":
            _require(self.outcome is not None, "bad_value", "outcome", "an end needs an outcome")
        else:
            _require(self.outcome is None, "bad_value", "outcome", "a start has no outcome")


@dataclass(frozen=True, kw_only=True)
class Health:
    """A node's heartbeat and health, at 1 Hz on health/<node>.

    status: "ok", "warn" (degraded, e.g. dropped messages), "alarm" (safety-relevant, e.g. the
    shield found no verified fallback), "error", "stopped" (last message at clean shutdown).
    metrics: counters and figures by name (e.g. "dropped.perception/estimate").
    """

    stamp: float
    seq: int = _seq()
    node: str
    status: str = choice(*HEALTH_STATUSES)
    detail: str = ""
    uptime_s: float = bounded(0.0, float("inf"), default=0.0)
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        check_message(self)


Message = Frame | StateEstimate | Command | ShieldDecision | Telemetry | SimTruth
Message = Message | MissionEvent | Health

MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        Frame,
        StateEstimate,
        Command,
        ShieldDecision,
        Telemetry,
        SimTruth,
        MissionEvent,
        Health,
    )
}
