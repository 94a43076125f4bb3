"""What both driver backends share: dead-man gate, telemetry store, link state, counters.

`DriverCore` holds the state behind one condition variable and implements the parts of the
VehicleDriver interface (drivers/mavlink_driver.py) that do not depend on how bytes move:
submit_command, link_up, wait_heartbeat, telemetry, stats. A backend subclasses it, feeds
decoded telemetry to `_store`, calls `_check_link` from its loop, records each
MANUAL_CONTROL it sends with `_record_sent`, and implements `_send_manual_control(now)` (used
to forward a fresh command at once) and `_describe_link()` (for error messages).

Scheduled commands (Command.apply_at): the gate holds them (drivers/command_gate.py) and a
timer thread sends a MANUAL_CONTROL at exactly the instant the next one is due, not at the
next periodic tick (up to 1 / control_rate_hz later), so the switch reaches the vehicle
within the timer's wake-up jitter plus the link of apply_at; stats() reports the largest
wake-up lateness seen (`schedule_max_late_s`; `schedule_late_sends` counts wake-ups later
than the late tolerance, `schedule_unproven_sends` those later than [schedule]
proof_jitter_s), which the shield's switch_jitter_s must cover together with the link and
the autopilot's input loop (a periodic tick after apply_at sends it too, whichever comes
first).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Self

from drivers.command_gate import CommandGate, GateOutput, ScheduleSettings
from drivers.manual_control import ManualControl
from drivers.mavlink_driver import DriverError, DriverSettings
from drivers.telemetry import (
    CommandAck,
    StatusText,
    TelemetrySnapshot,
    VehicleHeartbeat,
    slot_of,
)

__all__ = ["DriverCore"]

_LOG = logging.getLogger("rovshield.driver")
_MAV_AUTOPILOT_INVALID = 8
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAX_STATUS_TEXTS = 50


class DriverCore:
    """Shared state and bookkeeping of a driver backend (thread-safe)."""

    def __init__(self, settings: DriverSettings) -> None:
        self.settings = settings
        self.gate = CommandGate(settings.deadman_timeout_s)
        self._state = threading.Condition()  # guards everything below (an RLock inside)
        self._snapshot = TelemetrySnapshot()
        self._acks: dict[int, CommandAck] = {}
        self._vehicle_heard_at: float | None = None
        self._link_up = False
        self._counters: dict[str, Any] = {
            "manual_control_sent": 0,
            "manual_control_neutral": 0,
            "link_losses": 0,
            "last_sent_manual_control": None,
            "last_sent_command": None,
            "last_command_age_s": None,
            "deadman_neutral": True,
            "last_neutral_reason": None,
            "last_link_error": None,
            "scheduled_sends": 0,
            "schedule_max_late_s": 0.0,
            "schedule_late_sends": 0,
            "schedule_unproven_sends": 0,
        }
        self._timer_lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._timer_due: float | None = None

    # -- to be provided by the backend -----------------------------------------------------

    def _send_manual_control(self, now: float) -> None:
        raise NotImplementedError

    def _can_send(self) -> bool:
        raise NotImplementedError

    def _describe_link(self) -> str:
        return self.settings.connection

    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    # -- the shared interface --------------------------------------------------------------

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def configure_schedule(self, schedule: ScheduleSettings) -> None:
        """Late tolerance and look-ahead of scheduled commands (configs/driver.toml)."""
        self.gate.schedule = schedule

    def submit_command(
        self,
        surge: float,
        sway: float,
        heave: float,
        yaw: float,
        stamp: float | None = None,
        apply_at: float | None = None,
    ) -> str | None:
        """Offer an approved command (stamp None: now); apply_at: when it starts acting
        (None: at once). Returns None if taken, else the rejection reason (neutral)."""
        now = time.monotonic()
        reason = self.gate.submit(
            surge, sway, heave, yaw, now if stamp is None else stamp, now, apply_at
        )
        if reason is not None:
            _LOG.warning("rejected command (neutral instead): %s", reason)
        else:
            self._arm_schedule_timer()
        if self._can_send():
            # Forward at once (or neutral at once for a rejected command) instead of waiting
            # up to one control period; the periodic sends go on as well.
            self._send_manual_control(time.monotonic())
        return reason

    # -- scheduled application -------------------------------------------------------------

    def _arm_schedule_timer(self) -> None:
        """Make sure a timer fires at the gate's next instant: the next scheduled command's
        start, or the held command's dead-man expiry, whichever is first (one timer at a
        time; it re-arms itself for the one after)."""
        start, stale = self.gate.next_due(), self.gate.stale_at(time.monotonic())
        if start is None and stale is None:
            return
        scheduled = start is not None and (stale is None or start <= stale)
        due = start if scheduled else stale
        with self._timer_lock:
            if self._timer is not None and self._timer_due == due:
                return
            if self._timer is not None:
                self._timer.cancel()
            timer = threading.Timer(
                max(0.0, due - time.monotonic()), self._on_due, args=(due, scheduled)
            )
            timer.daemon = True
            self._timer, self._timer_due = timer, due
            timer.start()

    def _on_due(self, due: float, scheduled: bool) -> None:
        """The timer: at `due`, send the command that starts acting then (scheduled) or the
        dead-man's neutral of a command that has just gone stale."""
        # a timed wait never returns early by more than clock rounding; never send before
        while (left := due - time.monotonic()) > 0:
            time.sleep(left)
        now = time.monotonic()
        if self._can_send():
            self._send_manual_control(now)
            if scheduled:
                with self._state:
                    self._counters["scheduled_sends"] += 1
                    late = max(0.0, now - due)
                    if late > self._counters["schedule_max_late_s"]:
                        self._counters["schedule_max_late_s"] = late
                    if late > self.gate.schedule.late_tolerance_s:
                        self._counters["schedule_late_sends"] += 1
                    if late > self.gate.schedule.proof_jitter_s:  # outside the shield's proof
                        self._counters["schedule_unproven_sends"] += 1
        with self._timer_lock:
            if self._timer_due == due:
                self._timer, self._timer_due = None, None
        self._arm_schedule_timer()

    @property
    def link_up(self) -> bool:
        with self._state:
            return self._link_up

    def wait_heartbeat(self, timeout_s: float) -> VehicleHeartbeat:
        deadline = time.monotonic() + timeout_s
        with self._state:
            while not (self._link_up and self._snapshot.heartbeat is not None):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DriverError(
                        f"no heartbeat from vehicle {self.settings.target_system} on "
                        f"{self._describe_link()} within {timeout_s:.1f} s"
                    )
                self._state.wait(remaining)
            return self._snapshot.heartbeat

    def telemetry(self) -> TelemetrySnapshot:
        with self._state:
            return self._snapshot.copy()

    def stats(self) -> dict[str, object]:
        with self._state:
            out = dict(self._counters)
            out["link_up"] = self._link_up
        out["commands_rejected"] = self.gate.rejected
        out["last_command_rejection"] = self.gate.last_rejection
        return out

    # -- bookkeeping for the backends ------------------------------------------------------

    def _store(self, item: object, component_id: int) -> bool:
        """Keep a decoded telemetry item; True when this heartbeat brought the link up."""
        came_up = False
        with self._state:
            if isinstance(item, VehicleHeartbeat):
                if item.autopilot == _MAV_AUTOPILOT_INVALID or component_id != 1:
                    return False  # another component of the vehicle (camera, router)
                came_up = not self._link_up
                self._link_up = True
                self._vehicle_heard_at = item.stamp
                self._snapshot.heartbeat = item
            elif isinstance(item, CommandAck):
                self._acks[item.command] = item
                if item.command == _MAV_CMD_SET_MESSAGE_INTERVAL and item.result not in (0, 5):
                    # Sent without waiting (on link-up): report a refusal here.
                    _LOG.warning("vehicle refused a telemetry rate (MAV_RESULT %d)", item.result)
            elif isinstance(item, StatusText):
                self._snapshot.status_texts.append(item)
                del self._snapshot.status_texts[:-_MAX_STATUS_TEXTS]
                _LOG.info("vehicle: %s", item.text)
            else:
                setattr(self._snapshot, slot_of(item), item)
            self._state.notify_all()
        if came_up:
            _LOG.info("vehicle %d heard (%s)", item.system_id, item.mode)
            # Only commands made after the link (re)appeared may drive the vehicle.
            self.gate.require_fresh_after(item.stamp)
        return came_up

    def _mark_link_lost(self, reason: str) -> None:
        self.gate.require_fresh_after(time.monotonic())
        with self._state:
            if self._link_up:
                self._counters["link_losses"] += 1
                _LOG.warning("link to %s lost: %s", self._describe_link(), reason)
            self._link_up = False
            self._vehicle_heard_at = None
            self._counters["last_link_error"] = reason
            self._state.notify_all()

    def _check_link(self, now: float) -> str | None:
        """The reason the link counts as lost now (no vehicle heartbeat), or None."""
        with self._state:
            heard, up = self._vehicle_heard_at, self._link_up
        if up and heard is not None and now - heard > self.settings.link_timeout_s:
            return f"no vehicle heartbeat for {now - heard:.1f} s"
        return None

    def _take_ack(self, command: int) -> CommandAck | None:
        """Pop the latest COMMAND_ACK for `command` (call with self._state held)."""
        return self._acks.pop(command, None)

    def _record_sent(self, output: GateOutput, axes: ManualControl) -> None:
        with self._state:
            self._counters["manual_control_sent"] += 1
            self._counters["last_sent_manual_control"] = (axes.x, axes.y, axes.z, axes.r)
            self._counters["last_sent_command"] = output.command.as_tuple()
            self._counters["last_command_age_s"] = output.age_s
            self._counters["deadman_neutral"] = output.is_neutral
            if output.is_neutral:
                self._counters["manual_control_neutral"] += 1
                self._counters["last_neutral_reason"] = output.reason

    def _bump(self, name: str) -> None:
        with self._state:
            self._counters[name] = self._counters.get(name, 0) + 1
