"""The pymavlink backend of the ArduSub driver (interface: drivers/mavlink_driver.py).

One background thread owns the link: it (re)opens the transport, parses what arrives,
sends the GCS heartbeat and MANUAL_CONTROL on their schedules, and watches the vehicle's
heartbeat. Callers' threads only submit commands (to the dead-man gate) and send
COMMAND_LONGs, waiting for their COMMAND_ACK on a condition variable.

Link loss: no vehicle heartbeat for link_timeout_s, or the TCP stream closing. The driver
then closes and reopens the transport every reconnect_interval_s, keeps sending heartbeat
and neutral MANUAL_CONTROL whenever a transport is open, re-requests the telemetry rates
when the vehicle is heard again, and forwards only commands stamped after the link returned.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from drivers.driver_core import DriverCore
from drivers.manual_control import (
    NEUTRAL_MANUAL_CONTROL,
    ManualControl,
    command_to_manual_control,
)
from drivers.mavlink_driver import CommandRefusedError, CommandTimeoutError, DriverSettings
from drivers.mavlink_transport import LinkDownError, Transport, TransportError, open_client
from drivers.mavlink_wire import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    MavlinkCodec,
    ParseCounters,
    load_signing_key,
    message_interval_params,
)
from drivers.telemetry import decode_message, mode_number

__all__ = ["PymavlinkDriver"]

_LOG = logging.getLogger("rovshield.driver")

# MAVLink constants used here (common.xml).
_MAV_TYPE_GCS = 6
_MAV_AUTOPILOT_INVALID = 8
_MAV_STATE_ACTIVE = 4
_MAV_CMD_COMPONENT_ARM_DISARM = 400
_MAV_CMD_DO_SET_MODE = 176
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_MAV_RESULT_ACCEPTED = 0
_MAV_RESULT_IN_PROGRESS = 5


class PymavlinkDriver(DriverCore):
    """ArduSub driver over pymavlink framing and our own sockets (see module docstring)."""

    def __init__(self, settings: DriverSettings) -> None:
        super().__init__(settings)
        self._key = (
            load_signing_key(settings.signing_key_file) if settings.signing_key_file else None
        )
        self._codec = MavlinkCodec(GCS_SYSTEM_ID, GCS_COMPONENT_ID, self._key)
        self._parser: MavlinkCodec | None = None
        self._transport: Transport | None = None
        self._io_lock = threading.RLock()  # reentrant: _send_manual_control holds it
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._retired_counters = ParseCounters()
        self._counters.update(heartbeats_sent=0, connects=0, connect_failures=0)

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-driver", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Send a last neutral MANUAL_CONTROL, stop the thread and close the link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._io_lock:
            if self._transport is not None:
                self._send_locked(self._manual_control_message(NEUTRAL_MANUAL_CONTROL))
                self._transport.close()
                self._transport = None

    # -- public API ------------------------------------------------------------------------

    def arm(self) -> None:
        self._command_long("arm", _MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0, 0, 0, 0, 0, 0))

    def disarm(self) -> None:
        self._command_long("disarm", _MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0, 0, 0, 0, 0, 0))

    def set_mode(self, mode: str | int) -> None:
        number = mode_number(mode)
        params = (float(_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number), 0, 0, 0, 0, 0)
        self._command_long(f"set mode {mode}", _MAV_CMD_DO_SET_MODE, params)

    def request_message_interval(self, message_name: str, rate_hz: float) -> None:
        """Ask for a message at rate_hz (0 disables it), waiting for the ACK."""
        self._command_long(
            f"message interval {message_name}",
            _MAV_CMD_SET_MESSAGE_INTERVAL,
            message_interval_params(message_name, rate_hz),
        )

    def stats(self) -> dict[str, object]:
        out = super().stats()
        parser = self._parser
        live = parser.counters if parser is not None else ParseCounters()
        out["bad_data"] = self._retired_counters.bad_data + live.bad_data
        out["bad_signature"] = self._retired_counters.bad_signature + live.bad_signature
        out["messages_received"] = self._retired_counters.messages + live.messages
        return out

    def _can_send(self) -> bool:
        return self._transport is not None

    # -- commands --------------------------------------------------------------------------

    def _command_long(self, what: str, command: int, params: tuple[float, ...]) -> None:
        s = self.settings
        with self._state:
            self._take_ack(command)  # forget a stale one
        for attempt in range(s.command_attempts):
            message = self._codec.mav.command_long_encode(
                s.target_system, s.target_component, command, attempt, *params
            )
            self._send(message)
            deadline = time.monotonic() + s.command_ack_timeout_s
            with self._state:
                while True:
                    ack = self._take_ack(command)
                    if ack is not None and ack.result != _MAV_RESULT_IN_PROGRESS:
                        break
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        ack = None
                        break
                    self._state.wait(remaining)
            if ack is None:
                continue
            if ack.result == _MAV_RESULT_ACCEPTED:
                return
            raise CommandRefusedError(what, command, ack.result)
        raise CommandTimeoutError(
            f"{what}: no COMMAND_ACK for MAV_CMD {command} from system {s.target_system} after "
            f"{s.command_attempts} attempts of {s.command_ack_timeout_s:.2f} s "
            f"(link {'up' if self.link_up else 'down'} on {s.connection})"
        )

    # -- the I/O thread --------------------------------------------------------------------

    def _run(self) -> None:
        s = self.settings
        heartbeat_period = 1.0 / s.heartbeat_rate_hz
        control_period = 1.0 / s.control_rate_hz
        next_heartbeat = next_control = next_connect = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self._transport is None:
                if now < next_connect:
                    self._stop.wait(min(next_connect - now, 0.05))
                    continue
                next_connect = now + s.reconnect_interval_s
                if not self._connect():
                    continue
                # The udpout side must send first: heartbeat right away.
                next_heartbeat = next_control = now
            wait = max(0.0, min(next_heartbeat, next_control) - time.monotonic())
            try:
                for _, data in self._transport.recv(min(wait, 0.02)):
                    self._handle_bytes(data)
                now = time.monotonic()
                if now >= next_heartbeat:
                    self._send(self._heartbeat_message())
                    self._bump("heartbeats_sent")
                    next_heartbeat = max(next_heartbeat + heartbeat_period, now)
                if now >= next_control:
                    self._send_manual_control(now)
                    next_control = max(next_control + control_period, now)
                self._watch_link(now)
            except (LinkDownError, OSError) as err:
                self._drop_transport(f"{err}")
                next_connect = time.monotonic() + s.reconnect_interval_s
            except Exception as err:  # noqa: BLE001 - the link thread must not die silently
                _LOG.exception("driver I/O loop error; reopening the link")
                self._drop_transport(f"internal error: {err!r}")
                next_connect = time.monotonic() + s.reconnect_interval_s

    def _connect(self) -> bool:
        try:
            transport = open_client(self.settings.connection, connect_timeout_s=1.0)
        except (LinkDownError, TransportError, OSError) as err:
            with self._state:
                self._counters["connect_failures"] += 1
                self._counters["last_link_error"] = str(err)
            return False
        with self._io_lock:
            self._transport = transport
        self._parser = self._codec.parser()
        self._bump("connects")
        _LOG.info("opened %s", self.settings.connection)
        return True

    def _drop_transport(self, reason: str) -> None:
        with self._io_lock:
            if self._transport is not None:
                self._transport.close()
                self._transport = None
        self._retire_parser()
        self._mark_link_lost(reason)

    def _retire_parser(self) -> None:
        parser, self._parser = self._parser, None
        if parser is not None:
            c = parser.counters
            self._retired_counters.bad_data += c.bad_data
            self._retired_counters.bad_signature += c.bad_signature
            self._retired_counters.messages += c.messages

    def _watch_link(self, now: float) -> None:
        reason = self._check_link(now)
        if reason is None:
            return
        if self._transport is not None and self._transport.endpoint.scheme == "tcp":
            self._drop_transport(reason)  # reopen the stream
        else:
            self._mark_link_lost(reason)  # datagrams: keep the socket, keep sending

    def _handle_bytes(self, data: bytes) -> None:
        parser = self._parser
        if parser is None:
            return
        s = self.settings
        for message in parser.parse(data):
            if message.get_srcSystem() != s.target_system:
                continue
            stamp = time.monotonic()
            item = decode_message(message, stamp, s.surface_pressure_pa, s.fluid_density_kg_m3)
            if item is not None and self._store(item, message.get_srcComponent()):
                self._request_telemetry()

    def _request_telemetry(self) -> None:
        """Ask for every configured rate without waiting (the ACKs are read by the loop)."""
        s = self.settings
        for name, rate in s.telemetry_rates_hz.items():
            message = self._codec.mav.command_long_encode(
                s.target_system,
                s.target_component,
                _MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                *message_interval_params(name, rate),
            )
            self._send(message)

    # -- sending ---------------------------------------------------------------------------

    def _send_manual_control(self, now: float) -> None:
        # Gate read and send under one lock: the caller's immediate send and the periodic one
        # can never reach the wire in the opposite order of their gate reads.
        with self._io_lock:
            output = self.gate.output(max(now, time.monotonic()))
            axes = command_to_manual_control(output.command)
            self._send(self._manual_control_message(axes))
            self._record_sent(output, axes)

    def _manual_control_message(self, axes: ManualControl) -> Any:
        return self._codec.mav.manual_control_encode(
            self.settings.target_system, axes.x, axes.y, axes.z, axes.r, 0
        )

    def _heartbeat_message(self) -> Any:
        return self._codec.mav.heartbeat_encode(
            _MAV_TYPE_GCS, _MAV_AUTOPILOT_INVALID, 0, 0, _MAV_STATE_ACTIVE
        )

    def _send(self, message: Any) -> None:
        with self._io_lock:
            self._send_locked(message)

    def _send_locked(self, message: Any) -> None:
        if self._transport is None:
            return
        try:
            self._transport.send(self._codec.pack(message))
        except (LinkDownError, OSError) as err:
            # The I/O thread notices on its next recv and reconnects.
            with self._state:
                self._counters["last_link_error"] = str(err)
