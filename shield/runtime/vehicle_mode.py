"""Whether the vehicle obeys the commands the shield's proofs assume: its mode, from telemetry.

A proof (decision.py) carries the estimate's box from its stamp through the commands the shield
itself sent (the actuation schedule) to the instant its command acts. That holds only while the
autopilot passes pilot input through as thrust (MANUAL / STABILIZE / ACRO, armed). In a hold
mode (the driver's dead-man asks for ALT_HOLD, drivers/deadman_hold.py; or an operator's
choice) ArduSub's own controllers set some of the thrust; disarmed, there is none. So:

    a decision may be verified only if estimate.stamp >= t_last + settle_s,

t_last the stamp of the newest telemetry that reported a hold (`Telemetry.holding`, which the
driver sets before it asks for the hold and clears once the way back is acknowledged), a mode
that is not pass-through, or a disarmed vehicle. settle_s covers the telemetry's period (the
vehicle may have left the hold up to one period after the last report of it) with margin: two
periods at the driver's 25 Hz. Until then the shield sends neutral with RESUME_SOURCE, which is
not the driver's hold trigger (UNVERIFIED_NEUTRAL_SOURCE), so the driver asks for the mission
mode back; and the driver forwards only commands decided after that is acknowledged.

The mode in telemetry comes from the autopilot's 1 Hz HEARTBEAT, so it may report a hold up to
a second after it ended: the guard then waits longer than it has to, never less. Without any
telemetry (no driver on the bus) the guard has nothing to go on and does not block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bus.messages import PASS_THROUGH_MODES, Telemetry

__all__ = ["PASS_THROUGH_MODES", "RESUME_SOURCE", "VehicleModeGuard"]

# The shield's fallback name (Command.source "fallback:neutral_resume") while it waits.
RESUME_SOURCE = "neutral_resume"


@dataclass
class VehicleModeGuard:
    """settle_s [s]: how long after the last report of a hold an estimate must be stamped."""

    settle_s: float = 0.08
    last_hold_stamp: float | None = None
    last_reason: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.settle_s) and 0.0 <= self.settle_s <= 5.0):
            raise ValueError(f"settle_s must be in [0, 5] s, got {self.settle_s!r}")

    def observe(self, telemetry: Telemetry) -> None:
        """One driver Telemetry (repeats are harmless)."""
        reason = telemetry.override_reason()
        if reason is not None and (
            self.last_hold_stamp is None or telemetry.stamp >= self.last_hold_stamp
        ):
            self.last_hold_stamp, self.last_reason = telemetry.stamp, reason

    def problem(self, estimate_stamp: float) -> str | None:
        """Why a decision from an estimate stamped `estimate_stamp` must not be verified, or
        None."""
        if self.last_hold_stamp is None:
            return None
        clear_from = self.last_hold_stamp + self.settle_s
        if estimate_stamp >= clear_from:
            return None
        return (
            f"{self.last_reason} until {clear_from - estimate_stamp:.3f} s after the estimate: "
            "commands did not act as modelled"
        )
