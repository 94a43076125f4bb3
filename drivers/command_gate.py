"""The dead-man gate between the approved-command topic and MANUAL_CONTROL.

Pure logic over monotonic time, no I/O (the driver calls it; tests drive it directly):
- a command is forwarded only while it is fresh: now - stamp <= timeout_s; otherwise neutral;
- a command that is non-finite, out of range or stamped in the future is rejected: the gate
  drops whatever it held (neutral from then on) and records the reason;
- after a link loss (`require_fresh_after(t)`), only commands stamped after t are forwarded,
  so a command issued before the link dropped never drives the vehicle after it returns.

Stamps are monotonic seconds (time.monotonic(); the bus messages carry the same clock).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from drivers.manual_control import (
    NEUTRAL_COMMAND,
    BadCommandError,
    NormalisedCommand,
    validate_command,
)

__all__ = ["CommandGate", "GateOutput"]

# A command stamped this far in the future is bad input (clock skew between processes on one
# machine is zero for CLOCK_MONOTONIC; this only absorbs float noise).
_FUTURE_TOLERANCE_S = 0.05


@dataclass(frozen=True)
class GateOutput:
    """What the gate says to send now, and why (reason is "fresh" when a command is forwarded)."""

    command: NormalisedCommand
    reason: str
    age_s: float | None  # age of the forwarded / last held command, None when there is none

    @property
    def is_neutral(self) -> bool:
        return self.reason != "fresh"


class CommandGate:
    """Latest approved command + its stamp; thread-safe (submit from any thread)."""

    def __init__(self, timeout_s: float = 0.3) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"dead-man timeout_s must be finite and > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._lock = threading.Lock()
        self._command: NormalisedCommand | None = None
        self._stamp = -math.inf
        self._fresh_after = -math.inf
        self.rejected = 0
        self.last_rejection: str | None = None

    def submit(
        self, surge: float, sway: float, heave: float, yaw: float, stamp: float, now: float
    ) -> str | None:
        """Offer a command stamped `stamp`; return None if taken, else the rejection reason."""
        try:
            command = validate_command(surge, sway, heave, yaw)
            if isinstance(stamp, bool) or not isinstance(stamp, int | float):
                raise BadCommandError(f"command.stamp: must be a number, got {stamp!r}")
            if not math.isfinite(stamp):
                raise BadCommandError(f"command.stamp: must be finite, got {stamp}")
            if stamp > now + _FUTURE_TOLERANCE_S:
                raise BadCommandError(
                    f"command.stamp: {stamp:.3f} s is in the future (now {now:.3f})"
                )
        except BadCommandError as err:
            with self._lock:
                # Fail closed: a bad command also withdraws the previous good one.
                self._command = None
                self._stamp = -math.inf
                self.rejected += 1
                self.last_rejection = str(err)
            return str(err)
        with self._lock:
            if stamp >= self._stamp:  # never let an older, late-arriving command win
                self._command = command
                self._stamp = float(stamp)
        return None

    def require_fresh_after(self, t: float) -> None:
        """Forget the held command; forward only commands stamped after t (link loss/reconnect)."""
        with self._lock:
            self._fresh_after = max(self._fresh_after, t)
            self._command = None
            self._stamp = -math.inf

    def output(self, now: float) -> GateOutput:
        """The command to send at monotonic time `now`."""
        with self._lock:
            command, stamp, fresh_after = self._command, self._stamp, self._fresh_after
        if command is None:
            return GateOutput(NEUTRAL_COMMAND, "no command", None)
        age = now - stamp
        if stamp <= fresh_after:
            return GateOutput(NEUTRAL_COMMAND, "command predates link recovery", age)
        if age > self.timeout_s:
            return GateOutput(NEUTRAL_COMMAND, f"stale command ({age:.3f} s old)", age)
        return GateOutput(command, "fresh", age)
