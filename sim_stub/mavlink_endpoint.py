"""The stub's MAVLink side: speaks to ground stations like ArduSub does, over a real socket.

`SimServer` owns the socket (tcpin / udpin / udpout, drivers/mavlink_transport.py), one
parser per connected peer (so garbage from one client never corrupts another's stream), and
the VehicleSim. Its loop paces simulated time against the wall clock with the speed-up
factor and, at each physics step, sends whatever telemetry is due:

    HEARTBEAT          1 Hz, type 12 (submarine), autopilot 3 (ArduPilotMega), custom_mode
    SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED (cage frame = NED, the cage faces north),
    VFR_HUD, SCALED_PRESSURE2 (depth), SERVO_OUTPUT_RAW    at the requested intervals
    STATUSTEXT         events (arming, failsafes, collisions)
    COMMAND_ACK        for every COMMAND_LONG / COMMAND_INT addressed to us

COMMAND_LONG handled: COMPONENT_ARM_DISARM (400), DO_SET_MODE (176), SET_MESSAGE_INTERVAL
(511), REQUEST_MESSAGE (512); anything else is acknowledged MAV_RESULT_UNSUPPORTED.
Malformed bytes, bad CRCs, unknown ids and bad signatures are counted, never fatal.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers.mavlink_transport import Transport, open_server
from drivers.mavlink_wire import MavlinkCodec, ParseCounters, load_signing_key
from sim_stub.ardusub_telemetry import TelemetryBuilder
from sim_stub.sim_settings import SimSettings
from sim_stub.vehicle_sim import MAV_RESULT, VehicleSim

__all__ = ["SimServer"]

_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_STATUS_PERIOD_WALL_S = 0.1
# If the host falls this far behind the speed-up, stop trying to catch up (log it instead).
_MAX_LAG_WALL_S = 0.5


class SimServer:
    """A MAVLink endpoint around one VehicleSim. `serve_forever()` until `stop()`."""

    def __init__(
        self,
        settings: SimSettings,
        sim: VehicleSim,
        status_file: str | Path | None = None,
        on_collision: Any = None,
    ) -> None:
        self.settings = settings
        self.sim = sim
        key = load_signing_key(settings.signing_key_file) if settings.signing_key_file else None
        self._codec = MavlinkCodec(settings.system_id, 1, key)
        self._parsers: dict[object, MavlinkCodec] = {}
        self._retired = ParseCounters()
        self.transport: Transport = open_server(settings.mavlink)
        self._status_file = Path(status_file) if status_file else None
        self._on_collision = on_collision
        self._stopped = False
        self.lag_events = 0
        self.unhandled_messages = 0
        self.socket_errors = 0
        self._ids = {
            name: getattr(_dialect_module(), f"MAVLINK_MSG_ID_{name}")
            for name in (
                "HEARTBEAT",
                "SYS_STATUS",
                "ATTITUDE",
                "LOCAL_POSITION_NED",
                "VFR_HUD",
                "SCALED_PRESSURE2",
                "SERVO_OUTPUT_RAW",
                "SYSTEM_TIME",
                "AUTOPILOT_VERSION",
            )
        }
        self.telemetry = TelemetryBuilder(self._codec.mav, sim, settings)
        t = self.telemetry
        self._builders = {
            self._ids["SYS_STATUS"]: t.sys_status,
            self._ids["ATTITUDE"]: t.attitude,
            self._ids["LOCAL_POSITION_NED"]: t.local_position,
            self._ids["VFR_HUD"]: t.vfr_hud,
            self._ids["SCALED_PRESSURE2"]: t.scaled_pressure2,
            self._ids["SERVO_OUTPUT_RAW"]: t.servo_output_raw,
            self._ids["SYSTEM_TIME"]: t.system_time,
            self._ids["AUTOPILOT_VERSION"]: t.autopilot_version,
        }
        # message id -> [interval_s, next_due_s] in simulated time
        self._streams: dict[int, list[float]] = {self._ids["HEARTBEAT"]: [1.0, 0.0]}
        for name, rate in settings.telemetry_default_hz.items():
            message_id = getattr(_dialect_module(), f"MAVLINK_MSG_ID_{name.upper()}", None)
            if message_id in self._builders and rate > 0:
                self._streams[message_id] = [1.0 / rate, 0.0]

    # -- the loop --------------------------------------------------------------------------

    @property
    def local_port(self) -> int:
        return int(getattr(self.transport, "local_port", 0))

    def stop(self) -> None:
        self._stopped = True

    def serve_forever(self) -> None:
        s = self.settings
        wall_start = time.monotonic()
        sim_start = self.sim.time_s
        next_status = wall_start
        try:
            while not self._stopped:
                due_wall = wall_start + (self.sim.time_s + s.physics_dt_s - sim_start) / s.speedup
                now = time.monotonic()
                try:
                    chunks = self.transport.recv(max(0.0, min(due_wall - now, 0.05)))
                except OSError:  # e.g. an ICMP error on UDP: the vehicle keeps running
                    self.socket_errors += 1
                    chunks = []
                for peer, data in chunks:
                    self._handle_bytes(peer, data)
                self._forget_closed_peers()
                now = time.monotonic()
                if now < due_wall:
                    continue
                if now - due_wall > _MAX_LAG_WALL_S:
                    self.lag_events += 1
                    wall_start, sim_start = now, self.sim.time_s
                self.sim.step()
                self._after_step()
                if self._status_file is not None and now >= next_status:
                    next_status = now + _STATUS_PERIOD_WALL_S
                    self.write_status()
        finally:
            if self._status_file is not None:
                self.write_status()
            self.transport.close()

    def _after_step(self) -> None:
        for severity, text in self.sim.take_events():
            self._send(self._codec.mav.statustext_encode(severity, text.encode()[:50]))
            if text.startswith("Collision") and self._on_collision is not None:
                self._on_collision(self.sim)
        t = self.sim.time_s
        for message_id, stream in self._streams.items():
            interval, due = stream
            if t + 1e-9 < due:
                continue
            stream[1] = max(due + interval, t)  # no bursts after a stall
            self._send_message_id(message_id)

    def _send_message_id(self, message_id: int) -> None:
        if message_id == self._ids["HEARTBEAT"]:
            self._send(self.telemetry.heartbeat())
        elif message_id in self._builders:
            self._send(self._builders[message_id]())

    def _send(self, message: Any) -> None:
        try:
            self.transport.send(self._codec.pack(message))
        except OSError:  # nobody listening (yet): MAVLink is loss-tolerant
            self.socket_errors += 1

    # -- receiving -------------------------------------------------------------------------

    def _handle_bytes(self, peer: object, data: bytes) -> None:
        parser = self._parsers.get(peer)
        if parser is None:
            parser = self._parsers[peer] = self._codec.parser()
        for message in parser.parse(data):
            try:
                self._handle_message(message)
            except (AttributeError, TypeError, ValueError, OverflowError):
                # A well-framed message with absurd fields: count it, keep running.
                self.unhandled_messages += 1

    def _forget_closed_peers(self) -> None:
        closed = getattr(self.transport, "closed_peers", None)
        while closed:
            parser = self._parsers.pop(closed.pop(), None)
            if parser is not None:
                for name in ("bad_data", "bad_signature", "unknown_message", "messages"):
                    setattr(
                        self._retired,
                        name,
                        getattr(self._retired, name) + getattr(parser.counters, name),
                    )

    def _handle_message(self, message: Any) -> None:
        kind = message.get_type()
        source = message.get_srcSystem()
        if kind == "HEARTBEAT":
            self.sim.on_heartbeat(source)
        elif kind == "MANUAL_CONTROL":
            self.sim.on_manual_control(
                source, message.target, message.x, message.y, message.z, message.r
            )
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(message)
        elif kind == "SET_MODE":
            if message.target_system == self.settings.system_id:
                result = self.sim.set_mode(int(message.custom_mode))
                self._ack(11, result, message)  # ArduPilot acks SET_MODE with its message id
        else:
            self.unhandled_messages += 1

    def _handle_command(self, message: Any) -> None:
        if message.target_system not in (0, self.settings.system_id):
            return  # not for us: ArduSub stays silent
        command = int(message.command)
        p1, p2 = float(message.param1), float(message.param2)
        if command == 400:  # MAV_CMD_COMPONENT_ARM_DISARM
            result = self.sim.arm(p1 > 0.5)
        elif command == 176:  # MAV_CMD_DO_SET_MODE
            if not int(p1) & _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or not math.isfinite(p2):
                result = MAV_RESULT["DENIED"]
            else:
                result = self.sim.set_mode(int(p2))
        elif command == 511:  # MAV_CMD_SET_MESSAGE_INTERVAL
            result = self._set_interval(p1, p2)
        elif command == 512:  # MAV_CMD_REQUEST_MESSAGE
            message_id = int(p1) if math.isfinite(p1) else -1
            known = message_id in self._builders or message_id == self._ids["HEARTBEAT"]
            result = MAV_RESULT["ACCEPTED"] if known else MAV_RESULT["DENIED"]
            if known:
                self._send_message_id(message_id)
        else:
            result = MAV_RESULT["UNSUPPORTED"]
        self._ack(command, result, message)

    def _set_interval(self, message_id_param: float, interval_us: float) -> int:
        if not (math.isfinite(message_id_param) and math.isfinite(interval_us)):
            return MAV_RESULT["DENIED"]
        message_id = int(message_id_param)
        if message_id not in self._builders and message_id != self._ids["HEARTBEAT"]:
            return MAV_RESULT["DENIED"]
        if interval_us < 0:  # -1 disables
            self._streams.pop(message_id, None)
        else:
            # 0 = the default rate; ArduSub's own default for these streams is a few Hz
            interval_s = 0.25 if interval_us == 0 else max(interval_us * 1e-6, 0.002)
            self._streams[message_id] = [interval_s, self.sim.time_s]
        return MAV_RESULT["ACCEPTED"]

    def _ack(self, command: int, result: int, request: Any) -> None:
        self._send(
            self._codec.mav.command_ack_encode(
                command, result, 0, 0, request.get_srcSystem(), request.get_srcComponent()
            )
        )

    # -- status (for tests and users) ------------------------------------------------------

    def counters(self) -> dict[str, int]:
        parse = ParseCounters(**asdict(self._retired))
        for parser in self._parsers.values():
            for name in ("bad_data", "bad_signature", "unknown_message", "messages"):
                setattr(parse, name, getattr(parse, name) + getattr(parser.counters, name))
        out = asdict(self.sim.counters)
        out.update({f"parse_{k}": v for k, v in asdict(parse).items()})
        out["unhandled_messages"] = self.unhandled_messages
        out["lag_events"] = self.lag_events
        out["socket_errors"] = self.socket_errors
        return out

    def status(self) -> dict[str, Any]:
        sim = self.sim
        return {
            "sim_time_s": sim.time_s,
            "armed": sim.armed,
            "mode": sim.mode_name,
            "state": list(sim.state),
            "applied_command": list(sim.applied_command),
            "last_manual_control": list(sim.last_manual_control)
            if sim.last_manual_control
            else None,
            "collided": sim.collided,
            "docked": sim.docked,
            "depth_m": self.telemetry.depth_m(),
            "events": [list(e) for e in sim.event_log],
            "last_gcs_heartbeat_s": sim.last_gcs_heartbeat_s,
            "counters": self.counters(),
        }

    def write_status(self) -> None:
        """Write status() as JSON to the status file atomically (rename over the old one)."""
        assert self._status_file is not None
        tmp = self._status_file.with_suffix(self._status_file.suffix + ".tmp")
        tmp.write_text(json.dumps(self.status()))
        os.replace(tmp, self._status_file)


def _dialect_module() -> Any:
    from drivers.mavlink_wire import dialect

    return dialect()
