"""Helpers for the MAVLink tests (no tests here): a bare MAVLink client, RawGcs.

Used to inject messages from other system ids, to stop heartbeats or pilot input on
purpose (failsafes), and to send unsigned messages to a signing stub.
"""

from __future__ import annotations

import time

from drivers.mavlink_transport import open_client
from drivers.mavlink_wire import MavlinkCodec


class RawGcs:
    def __init__(self, url: str, system_id: int = 255, key: bytes | None = None) -> None:
        self.transport = open_client(url)
        self.codec = MavlinkCodec(system_id, 190, key)
        self.parser = self.codec.parser()
        self.received: list = []

    def send(self, message) -> None:
        self.transport.send(self.codec.pack(message))

    def heartbeat(self) -> None:
        self.send(self.codec.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def manual(self, x: int, y: int = 0, z: int = 500, r: int = 0, target: int = 1) -> None:
        self.send(self.codec.mav.manual_control_encode(target, x, y, z, r, 0))

    def command(self, command: int, *params: float) -> None:
        padded = (list(params) + [0.0] * 7)[:7]
        self.send(self.codec.mav.command_long_encode(1, 1, command, 0, *padded))

    def pump(self, seconds: float, every=None, period_s: float = 0.05) -> list:
        """Receive for `seconds`, calling every() each period_s; returns what arrived."""
        end = time.monotonic() + seconds
        next_call = time.monotonic()
        got = []
        while time.monotonic() < end:
            if every is not None and time.monotonic() >= next_call:
                every()
                next_call += period_s
            for _, data in self.transport.recv(0.01):
                got.extend(self.parser.parse(data))
        self.received.extend(got)
        return got

    def texts(self) -> list[str]:
        return [m.text for m in self.received if m.get_type() == "STATUSTEXT"]

    def close(self) -> None:
        self.transport.close()
