"""The MAVSDK backend of the ArduSub driver (mavsdk 4.x ctypes API; interface: mavlink_driver).

For users who already run MAVSDK. Same behaviour as the pymavlink backend, with these
differences, all from MAVSDK itself:
- MAVSDK is configured as a ground station with system id 255 (its default, 245, would make
  ArduSub drop every MANUAL_CONTROL) and sends the GCS heartbeat itself, at 1 Hz
  (heartbeat_rate_hz is ignored);
- MAVSDK's action plugin does not know ArduSub's flight modes, so arm/disarm/mode/message
  interval go out as raw COMMAND_LONGs through the MavlinkDirect plugin (MAVSDK retransmits
  and waits for the COMMAND_ACK); MANUAL_CONTROL goes out through MavlinkDirect too, with the
  same integer mapping as the pymavlink backend (drivers/manual_control.py);
- MAVLink 2 signing is not exposed by the mavsdk Python API: a signing key is refused with a
  clear error (use the pymavlink backend for signing);
- MAVSDK reconnects TCP links itself; the dead-man gate still neutralises on link loss.
MAVSDK's own log lines go to the Python logger "rovshield.driver.mavsdk", not to stdout.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any

from drivers.driver_core import DriverCore
from drivers.manual_control import NEUTRAL_MANUAL_CONTROL, ManualControl, command_to_manual_control
from drivers.mavlink_driver import (
    CommandRefusedError,
    CommandTimeoutError,
    DriverError,
    DriverSettings,
)
from drivers.mavlink_transport import parse_endpoint
from drivers.mavlink_wire import GCS_COMPONENT_ID, GCS_SYSTEM_ID, message_interval_params
from drivers.telemetry import CommandAck, decode_message, mode_number

__all__ = ["MavsdkDriver", "mavsdk_url"]

_LOG = logging.getLogger("rovshield.driver.mavsdk")


def mavsdk_url(connection: str) -> str:
    """pymavlink-style connection string -> MAVSDK's (tcp:H:P -> tcpout://H:P, ...)."""
    endpoint = parse_endpoint(connection)
    if endpoint.scheme == "serial":  # serial:///dev/ttyACM0:115200
        return f"serial://{endpoint.host}:{endpoint.port}"
    scheme = {"tcp": "tcpout", "udpin": "udpin", "udpout": "udpout"}.get(endpoint.scheme)
    if scheme is None:
        raise DriverError(f"{connection!r}: the mavsdk backend cannot use {endpoint.scheme}:")
    return f"{scheme}://{endpoint.host}:{endpoint.port}"


class _JsonMessage:
    """A MAVSDK MavlinkMessage looking like a pymavlink message (for decode_message)."""

    def __init__(self, name: str, system_id: int, component_id: int, fields: dict) -> None:
        self._name, self._system, self._component, self._fields = (
            name,
            system_id,
            component_id,
            fields,
        )

    def get_type(self) -> str:
        return self._name

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's spelling
        return self._system

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._component

    def __getattr__(self, name: str) -> Any:
        try:
            return self._fields[name]
        except KeyError:
            raise AttributeError(name) from None


class MavsdkDriver(DriverCore):
    """ArduSub driver over mavsdk 4.x (see module docstring)."""

    def __init__(self, settings: DriverSettings) -> None:
        if settings.signing_key_file:
            raise DriverError(
                "the mavsdk backend does not support MAVLink 2 signing; "
                'use backend = "pymavlink" with signing_key_file'
            )
        super().__init__(settings)
        self._url = mavsdk_url(settings.connection)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._mavsdk: Any = None
        self._direct: Any = None
        self._counters["messages_received"] = 0

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, log_subscribe

        log_subscribe(_forward_mavsdk_log)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        config.system_id = GCS_SYSTEM_ID
        config.component_id = GCS_COMPONENT_ID
        self._mavsdk = Mavsdk(config)
        result = self._mavsdk.add_any_connection(self._url)
        if result != ConnectionResult.SUCCESS:
            self._mavsdk.destroy()
            self._mavsdk = None
            raise DriverError(f"mavsdk: cannot open {self._url}: {ConnectionResult(result).name}")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavsdk-driver", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._direct is not None:
            self._send_manual_control_axes(NEUTRAL_MANUAL_CONTROL)
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
            self._direct = None

    # -- public API ------------------------------------------------------------------------

    def arm(self) -> None:
        self._command_long("arm", 400, (1.0,))

    def disarm(self) -> None:
        self._command_long("disarm", 400, (0.0,))

    def set_mode(self, mode: str | int) -> None:
        self._command_long(f"set mode {mode}", 176, (1.0, float(mode_number(mode))))

    def _can_send(self) -> bool:
        return self._direct is not None

    def _describe_link(self) -> str:
        return f"{self._url} (mavsdk)"

    # -- commands --------------------------------------------------------------------------

    def _command_json(self, command: int, params: tuple[float, ...]) -> str:
        padded = (list(params) + [0.0] * 7)[:7]
        fields = {
            "target_system": self.settings.target_system,
            "target_component": self.settings.target_component,
            "command": command,
            "confirmation": 0,
        }
        fields.update({f"param{i + 1}": value for i, value in enumerate(padded)})
        return json.dumps(fields)

    def _command_long(self, what: str, command: int, params: tuple[float, ...]) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        direct = self._direct
        if direct is None:
            raise CommandTimeoutError(f"{what}: vehicle not discovered yet on {self._url} (mavsdk)")
        message = MavlinkMessage(
            "COMMAND_LONG",
            GCS_SYSTEM_ID,
            GCS_COMPONENT_ID,
            self.settings.target_system,
            self.settings.target_component,
            self._command_json(command, params),
        )
        try:
            ack = direct.send_command(message)
        except MavlinkDirectError as err:
            raise CommandTimeoutError(
                f"{what}: no COMMAND_ACK for MAV_CMD {command} ({err})"
            ) from err
        result = int(json.loads(ack.fields_json).get("result", -1))
        if result != 0:
            raise CommandRefusedError(what, command, result)

    # -- the control thread ----------------------------------------------------------------

    def _run(self) -> None:
        s = self.settings
        period = 1.0 / s.control_rate_hz
        next_control = time.monotonic()
        while not self._stop.is_set():
            if self._direct is None and not self._discover():
                self._stop.wait(0.1)
                continue
            now = time.monotonic()
            if now >= next_control:
                self._send_manual_control(now)
                next_control = max(next_control + period, now)
            self._watch_link(now)
            self._stop.wait(max(0.0, min(next_control - time.monotonic(), 0.05)))

    def _discover(self) -> bool:
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        for system in self._mavsdk.get_systems():
            if system.get_system_id() == self.settings.target_system and system.has_autopilot():
                direct = MavlinkDirect(system)
                direct.subscribe_message("", self._on_message)
                self._system = system
                self._direct = direct
                return True
        return False

    def _on_message(self, message: Any, _user_data: Any) -> None:
        """MAVSDK's thread: decode into the snapshot."""
        if message.system_id != self.settings.target_system:
            return
        try:
            fields = json.loads(message.fields_json)
        except ValueError:
            return
        wrapped = _JsonMessage(
            message.message_name, message.system_id, message.component_id, fields
        )
        s = self.settings
        stamp = time.monotonic()
        try:
            item = decode_message(wrapped, stamp, s.surface_pressure_pa, s.fluid_density_kg_m3)
        except (AttributeError, TypeError, ValueError):
            return
        if item is None or isinstance(item, CommandAck):
            return  # MAVSDK matches the acks of its own send_command
        self._bump("messages_received")
        if self._store(item, message.component_id):
            threading.Thread(target=self._request_telemetry, daemon=True).start()

    def _request_telemetry(self) -> None:
        for name, rate in self.settings.telemetry_rates_hz.items():
            try:
                params = message_interval_params(name, rate)
                self._command_long(f"message interval {name}", 511, params)
            except (CommandRefusedError, CommandTimeoutError, ValueError) as err:
                _LOG.warning("%s", err)

    def _watch_link(self, now: float) -> None:
        reason = self._check_link(now)
        if reason is not None:
            self._mark_link_lost(reason)  # MAVSDK reconnects the transport itself

    def _send_manual_control(self, now: float) -> None:
        # Gate read and send under one lock (caller's immediate send vs. the periodic one).
        with self._send_lock:
            output = self.gate.output(max(now, time.monotonic()))
            axes = command_to_manual_control(output.command)
            self._send_manual_control_axes(axes)
            self._record_sent(output, axes)

    def _send_manual_control_axes(self, axes: ManualControl) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        fields = {"target": self.settings.target_system, "x": axes.x, "y": axes.y}
        fields.update({"z": axes.z, "r": axes.r, "buttons": 0})
        message = MavlinkMessage(
            "MANUAL_CONTROL",
            GCS_SYSTEM_ID,
            GCS_COMPONENT_ID,
            self.settings.target_system,
            0,
            json.dumps(fields),
        )
        try:
            self._direct.send_message(message)
        except MavlinkDirectError as err:
            _LOG.warning("MANUAL_CONTROL not sent: %s", err)


_LOG_REPEAT_S = 5.0
_last_logged: dict[str, tuple[float, int]] = {}
_log_lock = threading.Lock()


def _forward_mavsdk_log(level: Any, message: str, file: str | None, line: int) -> bool:
    """MAVSDK log lines -> Python logging (True: suppress MAVSDK's own stdout print).

    A line repeated within 5 s is counted, not logged (MAVSDK reports every failed send while
    a link is down, 20 times a second).
    """
    now = time.monotonic()
    with _log_lock:
        last, repeats = _last_logged.get(message, (-_LOG_REPEAT_S, 0))
        if now - last < _LOG_REPEAT_S:
            _last_logged[message] = (last, repeats + 1)
            return True
        _last_logged[message] = (now, 0)
    python_level = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
    more = f" (+{repeats} repeats)" if repeats else ""
    _LOG.log(python_level.get(int(level), logging.INFO), "%s%s", message, more)
    return True
