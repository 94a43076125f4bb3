"""The dead-man gate between the approved-command topic and MANUAL_CONTROL, with scheduling.

Pure logic over monotonic time, no I/O (the driver calls it; tests drive it directly):
- a command without `apply_at` acts at once (on arrival); one with `apply_at` is held and
  starts acting exactly at apply_at (`output(now)` for now >= apply_at returns it; the driver
  sends a MANUAL_CONTROL at that instant, drivers/driver_core.py), and the previous command
  acts until then - the shield's proof assumes exactly that (shield/runtime/actuation.py);
- a command is forwarded only while it is fresh: now - ref <= timeout_s, ref = apply_at for a
  scheduled command, its stamp otherwise; then neutral (the dead-man);
- a command that is non-finite, out of range, stamped in the future, scheduled before it was
  made or implausibly far ahead (apply_at > now + max_ahead_s) is bad input, and one that
  arrives after its apply_at + late_tolerance_s is late (its proof assumed the previous
  command stopped at apply_at): either is rejected, the gate drops whatever it held and
  had scheduled (neutral from then on) and records the reason;
- a command that arrives within the late tolerance acts at once (at most late_tolerance_s
  after its instant: the shield's switch_jitter_s must cover that);
- a command stamped before the newest one taken is ignored (never lets an older,
  late-arriving command win), and a newer one replaces every scheduled command due at or
  after its own instant (a newer decision supersedes them);
- after a link loss (`require_fresh_after(t)`), only commands stamped after t are forwarded,
  so a command issued before the link dropped never drives the vehicle after it returns.

Stamps and apply_at are monotonic seconds (time.monotonic(); the bus messages carry the same
clock).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path

from drivers.manual_control import (
    NEUTRAL_COMMAND,
    BadCommandError,
    NormalisedCommand,
    validate_command,
)

__all__ = [
    "STALE_REASON",
    "CommandGate",
    "GateOutput",
    "ScheduleSettings",
    "load_schedule_settings",
]

# A command stamped this far in the future is bad input (clock skew between processes on one
# machine is zero for CLOCK_MONOTONIC; this only absorbs float noise).
_FUTURE_TOLERANCE_S = 0.05
# The start of GateOutput.reason when the held command aged out (the dead-man fired).
STALE_REASON = "stale command"
# The dead-man's neutral goes out this long after the timeout (age > timeout_s, strictly).
_STALE_MARGIN_S = 0.001
# Scheduled commands held at once (the shield schedules one per period, L / T ahead).
_MAX_PENDING = 16


@dataclass(frozen=True)
class ScheduleSettings:
    """Scheduled application (configs/driver.toml [schedule]), seconds.

    late_tolerance_s: a command arriving at most this long after its apply_at still acts (at
    once); later it is rejected as late. max_ahead_s: apply_at further ahead than this from
    its arrival is bad input. proof_jitter_s: the shield's switch_jitter_s (configs/
    shield.toml), how late a switch its proof covers: a send that wakes up later than this
    is outside the proof (counted; the node's health warns).
    """

    late_tolerance_s: float = 0.003
    max_ahead_s: float = 0.5
    proof_jitter_s: float = 0.01

    def __post_init__(self) -> None:
        if not (math.isfinite(self.late_tolerance_s) and 0.0 <= self.late_tolerance_s <= 0.05):
            raise ValueError(f"late_tolerance_s = {self.late_tolerance_s} is outside [0, 0.05]")
        if not (math.isfinite(self.proof_jitter_s) and 0.0 <= self.proof_jitter_s <= 0.05):
            raise ValueError(f"proof_jitter_s = {self.proof_jitter_s} is outside [0, 0.05]")
        if self.late_tolerance_s > self.proof_jitter_s:
            raise ValueError(
                f"late_tolerance_s = {self.late_tolerance_s} exceeds proof_jitter_s = "
                f"{self.proof_jitter_s}: a late command taken would act outside the proof"
            )
        if not (math.isfinite(self.max_ahead_s) and 0.0 < self.max_ahead_s <= 5.0):
            raise ValueError(f"max_ahead_s = {self.max_ahead_s} is outside (0, 5]")


def load_schedule_settings(path: str | Path | None = None) -> ScheduleSettings:
    """The [schedule] table of configs/driver.toml (or `path`; absent table: defaults);
    errors name the file, key and range."""
    from shield.plant.config_io import ConfigReader, repo_config_path

    cfg = ConfigReader.open(path if path is not None else repo_config_path("driver.toml"))
    table = cfg._data.get("schedule", {})  # absent: the defaults
    if not isinstance(table, dict):
        raise cfg.error("schedule", "must be a table")
    unknown = sorted(set(table) - {"late_tolerance_s", "max_ahead_s", "proof_jitter_s"})
    if unknown:
        raise cfg.error(f"schedule.{unknown[0]}", "unknown key")
    defaults = ScheduleSettings()
    tolerance, ahead = defaults.late_tolerance_s, defaults.max_ahead_s
    if "late_tolerance_s" in table:
        tolerance = cfg.number("schedule.late_tolerance_s", lo=0.0, hi=0.05)
    if "max_ahead_s" in table:
        ahead = cfg.number("schedule.max_ahead_s", lo=0.0, hi=5.0, lo_open=True)
    jitter = defaults.proof_jitter_s
    if "proof_jitter_s" in table:
        jitter = cfg.number("schedule.proof_jitter_s", lo=0.0, hi=0.05)
    if tolerance > jitter:
        raise cfg.error("schedule.late_tolerance_s", f"must be <= proof_jitter_s ({jitter})")
    return ScheduleSettings(late_tolerance_s=tolerance, max_ahead_s=ahead, proof_jitter_s=jitter)


@dataclass(frozen=True)
class GateOutput:
    """What the gate says to send now, and why (reason is "fresh" when a command is forwarded)."""

    command: NormalisedCommand
    reason: str
    age_s: float | None  # now - ref of the forwarded / last held command, None when none

    @property
    def is_neutral(self) -> bool:
        return self.reason != "fresh"


@dataclass(frozen=True)
class _Entry:
    """A taken command: acts from `start`; the dead-man counts from `ref`."""

    command: NormalisedCommand
    stamp: float
    start: float
    ref: float


def _number(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadCommandError(f"command.{name}: must be a number, got {value!r}")
    if not math.isfinite(value):
        raise BadCommandError(f"command.{name}: must be finite, got {value}")
    return float(value)


class CommandGate:
    """The acting command, the scheduled ones and their timing; thread-safe (submit from
    any thread)."""

    def __init__(self, timeout_s: float = 0.3, schedule: ScheduleSettings | None = None) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"dead-man timeout_s must be finite and > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.schedule = schedule if schedule is not None else ScheduleSettings()
        self._lock = threading.Lock()
        self._current: _Entry | None = None
        self._pending: list[_Entry] = []  # by start, all in the future when taken
        self._newest_stamp = -math.inf
        self._fresh_after = -math.inf
        self.rejected = 0
        self.late = 0
        self.last_rejection: str | None = None

    def submit(
        self,
        surge: float,
        sway: float,
        heave: float,
        yaw: float,
        stamp: float,
        now: float,
        apply_at: float | None = None,
    ) -> str | None:
        """Offer a command stamped `stamp`, to act from `apply_at` (None: at once); return
        None if taken (or ignored as older than the newest), else the rejection reason."""
        late = False
        try:
            command = validate_command(surge, sway, heave, yaw)
            stamp = _number(stamp, "stamp")
            if stamp > now + _FUTURE_TOLERANCE_S:
                raise BadCommandError(
                    f"command.stamp: {stamp:.3f} s is in the future (now {now:.3f})"
                )
            if apply_at is not None:
                apply_at = _number(apply_at, "apply_at")
                if apply_at < stamp:
                    raise BadCommandError(
                        f"command.apply_at: {apply_at:.3f} s is before its stamp {stamp:.3f}"
                    )
                if apply_at > now + self.schedule.max_ahead_s:
                    raise BadCommandError(
                        f"command.apply_at: {apply_at - now:.3f} s ahead is implausibly far "
                        f"(max {self.schedule.max_ahead_s} s)"
                    )
                if now > apply_at + self.schedule.late_tolerance_s:
                    late = True
                    raise BadCommandError(
                        f"command.apply_at: late, arrived {now - apply_at:.3f} s after its "
                        f"instant (tolerance {self.schedule.late_tolerance_s} s)"
                    )
        except BadCommandError as err:
            with self._lock:
                # Fail closed: a bad or late command also withdraws what was held before.
                self._current = None
                self._pending = []
                self.rejected += 1
                self.late += int(late)
                self.last_rejection = str(err)
            return str(err)
        start = now if apply_at is None else apply_at
        entry = _Entry(command, stamp, start, stamp if apply_at is None else apply_at)
        with self._lock:
            if stamp < self._newest_stamp:  # never let an older, late-arriving command win
                return None
            self._newest_stamp = stamp
            # a newer decision supersedes what was scheduled at or after its own instant
            self._pending = [p for p in self._pending if p.start < entry.start]
            if entry.start <= now:
                self._promote(now)
                self._current = entry
                self._pending = []
            else:
                self._pending.append(entry)
                del self._pending[:-_MAX_PENDING]
        return None

    def _promote(self, now: float) -> None:
        """Make the latest scheduled command due by `now` the acting one (lock held)."""
        while self._pending and self._pending[0].start <= now:
            self._current = self._pending.pop(0)

    def next_due(self) -> float | None:
        """The instant [s] the next scheduled command starts acting, None when none."""
        with self._lock:
            return self._pending[0].start if self._pending else None

    def stale_at(self, now: float) -> float | None:
        """The instant [s] the command forwarded now goes stale (a hair after ref + timeout),
        None when nothing is forwarded or that instant has passed: the driver sends its
        neutral then, not at the next periodic tick."""
        with self._lock:
            current, fresh_after = self._current, self._fresh_after
        if current is None or current.stamp <= fresh_after:
            return None
        stale = current.ref + self.timeout_s + _STALE_MARGIN_S
        return stale if stale > now else None

    def require_fresh_after(self, t: float) -> None:
        """Forget the held and scheduled commands; forward only commands stamped after t
        (link loss/reconnect)."""
        with self._lock:
            self._fresh_after = max(self._fresh_after, t)
            self._current = None
            self._pending = []

    def output(self, now: float) -> GateOutput:
        """The command to send at monotonic time `now`."""
        with self._lock:
            self._promote(now)
            current, fresh_after = self._current, self._fresh_after
        if current is None:
            return GateOutput(NEUTRAL_COMMAND, "no command", None)
        age = now - current.ref
        if current.stamp <= fresh_after:
            return GateOutput(NEUTRAL_COMMAND, "command predates link recovery", age)
        if age > self.timeout_s:
            return GateOutput(NEUTRAL_COMMAND, f"{STALE_REASON} ({age:.3f} s old)", age)
        return GateOutput(current.command, "fresh", age)
