"""Hold on a dead-man event: what the driver asks of ArduSub when approved commands stop.

The dead-man gate (drivers/command_gate.py) turns a stale command into neutral pilot input.
In MANUAL that is no thrust at all: the BlueROV2, trimmed positively buoyant (2 N,
configs/bluerov2.toml), coasts on and floats up (benchmarks/results/deadman.md: from 50 % of
the states along shielded docking missions neutral in MANUAL ends in a cage contact; in depth
hold 8 %, nearly all from the approach, where the vehicle coasts into the cage's frame; in
position hold 1 of 711). ArduSub's own answer to a lost ground station is a hold
(FS_GCS_ENABLE = 2, depth hold): so, when the gate goes neutral because the command it held
aged out, the driver asks for a hold mode (POSHOLD by default: at neutral pilot input ArduSub
holds the position, which needs a position source such as a DVL; ALT_HOLD, which holds only
the depth, from the first time the vehicle refuses POSHOLD), and when fresh approved commands
come back it asks for the mode it left, the one the shield's model assumes.

`DeadmanHold.update(...)` is pure logic (the node calls it every loop and performs the mode
request it returns, off the loop's thread). It only acts on a vehicle that is armed, in a
pass-through mode (MANUAL / STABILIZE / ACRO: an operator's depth or position hold is left
alone), and only for staleness: "no command yet" at start or a rejected command keeps its
neutral without a mode change.

The same hold covers a shield that is alive but can verify nothing (perception dead, no
estimate; or no candidate proven): it then sends unverified neutral, which the gate forwards as
fresh, so the dead-man never fires and the vehicle floats up in MANUAL. `UnverifiedNeutralWatch`
turns a run of the shield's unverified neutral longer than `hold_after_s` (0.1 s: from the
approach, every 0.1 s of coasting in MANUAL matters, benchmarks/results/deadman.md) into the
same hold; the first other command ends it. Perception models the applied command as unknown
while the vehicle is held or in a mode that is not pass-through (Telemetry.override_reason,
perception/node.py), so its interval does not assume MANUAL thrust that ArduSub's hold
controllers are overriding.

The way back is covered: the driver reports `Telemetry.holding` from before it asks for a
hold until the return is acknowledged, then forwards only commands decided after that; the
shield verifies nothing from an estimate taken before the hold's last report plus a settle time
(shield/runtime/vehicle_mode.py) and meanwhile sends a neutral that is not a hold trigger, which
is what asks the driver for the mode back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bus.messages import UNVERIFIED_NEUTRAL_SOURCE
from drivers.command_gate import STALE_REASON
from drivers.telemetry import ARDUSUB_MODES, PASS_THROUGH_MODES, mode_number

__all__ = ["PASS_THROUGH_MODES", "UNVERIFIED_REASON", "DeadmanHold", "UnverifiedNeutralWatch"]

# The start of the reason UnverifiedNeutralWatch gives (a hold trigger like STALE_REASON).
UNVERIFIED_REASON = "unverified neutral"
_HOLD_TRIGGERS = (STALE_REASON, UNVERIFIED_REASON)


@dataclass
class DeadmanHold:
    """hold_mode: the mode asked for on a dead-man event, a name or number ("" = never change
    modes); kept as the name heartbeats report. fallback_mode: asked for from the first time
    the vehicle refuses hold_mode on (POSHOLD needs a position source). An unknown mode is a
    ValueError."""

    hold_mode: str | int = "ALT_HOLD"
    fallback_mode: str | int = ""  # asked for instead once the vehicle refuses hold_mode
    left_mode: str | None = None  # the mode we asked to leave, while holding

    def __post_init__(self) -> None:
        if self.hold_mode != "":
            self.hold_mode = ARDUSUB_MODES[mode_number(self.hold_mode)]
        if self.fallback_mode != "":
            self.fallback_mode = ARDUSUB_MODES[mode_number(self.fallback_mode)]

    def update(self, armed: bool, mode: str | None, neutral_reason: str | None) -> str | None:
        """The mode to ask for now, or None. neutral_reason: the gate's reason for its
        neutral output, or UnverifiedNeutralWatch's reason (None while it forwards a fresh,
        verified command)."""
        if not self.hold_mode or mode is None:
            return None
        if self.left_mode is None:
            stale = neutral_reason is not None and neutral_reason.startswith(_HOLD_TRIGGERS)
            if armed and stale and mode in PASS_THROUGH_MODES:
                self.left_mode = mode
                return self.hold_mode
            return None
        if mode != self.hold_mode and mode != self.left_mode:
            self.left_mode = None  # someone else chose a mode: leave it to them
            return None
        if neutral_reason is None:  # fresh commands again: back to the shield's mode
            # asked for even while the 1 Hz heartbeat still reports the mode we left (the
            # hold may have begun all the same; asking for the current mode is harmless)
            back, self.left_mode = self.left_mode, None
            return back
        return None

    def request_failed(self, requested: str) -> None:
        """The vehicle refused (or never acknowledged) `requested`: try again next time (a
        failed way back: still holding, so the next update with fresh commands asks again)."""
        if requested == self.hold_mode:
            self.left_mode = None
            if self.fallback_mode:  # e.g. POSHOLD without a position source: depth hold
                self.hold_mode, self.fallback_mode = self.fallback_mode, ""
        else:
            self.left_mode = requested


@dataclass
class UnverifiedNeutralWatch:
    """How long the shield has sent nothing but unverified neutral (its fail-closed output).

    hold_after_s [s]: a run at least this long is a hold trigger (`reason`). Times are the
    commands' own stamps and the driver's monotonic clock (one clock on one computer)."""

    hold_after_s: float = 0.1
    since: float | None = None  # stamp of the first unverified neutral of the current run

    def __post_init__(self) -> None:
        if not (math.isfinite(self.hold_after_s) and self.hold_after_s >= 0.0):
            raise ValueError(f"hold_after_s must be finite and >= 0, got {self.hold_after_s!r}")

    def observe(self, source: str, stamp: float) -> None:
        """A command arrived from the shield (its source and stamp)."""
        if source != UNVERIFIED_NEUTRAL_SOURCE:
            self.since = None
        elif self.since is None:
            self.since = stamp

    def reason(self, now: float) -> str | None:
        """The hold trigger at `now`, or None."""
        if self.since is None or now - self.since < self.hold_after_s:
            return None
        return f"{UNVERIFIED_REASON} from the shield for {now - self.since:.2f} s"
