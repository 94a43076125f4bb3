"""MAVLink 2 framing for rovshield: the ardupilotmega dialect, signing keys, pack and parse.

This is the only place that imports pymavlink for the driver and the stub. It imports the
generated dialect module `pymavlink.dialects.v20.ardupilotmega` directly, lazily, and never
`pymavlink.mavutil` (which sets MAVLINK_DIALECT / MAVLINK20 in os.environ on import and prints
to stdout on TCP errors). The v20 module speaks MAVLink 2 and parses MAVLink 1 too.

`MavlinkCodec` packs messages (with sequence numbers and, when a key is set, MAVLink 2
signatures) and parses received bytes robustly: malformed bytes, bad CRCs, unknown message
ids and bad signatures are counted, never raised.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = [
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "MavlinkCodec",
    "ParseCounters",
    "SigningKeyError",
    "dialect",
    "load_signing_key",
    "message_interval_params",
]

# ArduSub's MAV_GCS_SYSID (formerly SYSID_MYGCS) default: MANUAL_CONTROL from any other
# system id is dropped.
GCS_SYSTEM_ID = 255
# MAV_COMP_ID_MISSIONPLANNER, what ground stations use.
GCS_COMPONENT_ID = 190

# Signing timestamps count 10 us units since 2015-01-01 00:00 UTC (MAVLink 2 signing spec).
_SIGNING_EPOCH_UNIX_S = 1420070400

_dialect_module: ModuleType | None = None
_dialect_lock = threading.Lock()


def dialect() -> ModuleType:
    """The pymavlink ardupilotmega MAVLink 2 module (imported on first use)."""
    global _dialect_module
    with _dialect_lock:
        if _dialect_module is None:
            from pymavlink.dialects.v20 import ardupilotmega

            _dialect_module = ardupilotmega
        return _dialect_module


class SigningKeyError(ValueError):
    """The signing key file is missing or not a 32-byte key (message names the file)."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key: 64 hex characters (whitespace ignored) or 32 raw bytes."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise SigningKeyError(f"{path}: cannot read signing key: {err.strerror}") from err
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError) as err:
            raise SigningKeyError(f"{path}: 64-character key is not hexadecimal") from err
    if len(raw) == 32:
        return raw
    raise SigningKeyError(
        f"{path}: signing key must be 64 hex characters or 32 raw bytes, got {len(raw)} bytes"
    )


def _signing_timestamp_now() -> int:
    return int(max(time.time() - _SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


@dataclass
class ParseCounters:
    """What the parser threw away (cumulative)."""

    bad_data: int = 0  # bad prefix, length, CRC, or signature
    bad_signature: int = 0  # subset of bad_data: rejected by signing
    unknown_message: int = 0  # well-formed frame with a message id the dialect lacks
    messages: int = 0  # accepted messages


class MavlinkCodec:
    """One MAVLink endpoint's framing state: sender ids, sequence, signing, parser buffer.

    Parsing state is per byte stream: use one codec per connected peer for parsing (the
    `parser()` method makes one that shares the ids and key).
    """

    def __init__(
        self,
        source_system: int,
        source_component: int,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        module = dialect()
        self.mav: Any = module.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.signing_key = signing_key
        if signing_key is not None:
            if len(signing_key) != 32:
                raise SigningKeyError(f"signing key must be 32 bytes, got {len(signing_key)}")
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = _signing_timestamp_now()
            # No allow_unsigned_callback: unsigned and wrongly signed frames are rejected.
        self.counters = ParseCounters()
        self._lock = threading.Lock()

    def parser(self) -> MavlinkCodec:
        """A fresh codec with the same ids and key, for parsing another byte stream."""
        return MavlinkCodec(
            self.mav.srcSystem, self.mav.srcComponent, self.signing_key, self.mav.signing.link_id
        )

    def pack(self, message: Any) -> bytes:
        """Frame a message built with `codec.mav.<name>_encode(...)` (thread-safe)."""
        with self._lock:
            data = message.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def parse(self, data: bytes) -> list[Any]:
        """Accepted messages in `data` (plus bytes kept from before); the rest is counted."""
        with self._lock:
            try:
                messages = self.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - the parser must never take a process down
                self.counters.bad_data += 1
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
                return []
        accepted = []
        for message in messages:
            kind = message.get_type()
            if kind == "BAD_DATA":
                self.counters.bad_data += 1
                if "signature" in str(getattr(message, "reason", "")).lower():
                    self.counters.bad_signature += 1
            elif kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                self.counters.unknown_message += 1
            else:
                self.counters.messages += 1
                accepted.append(message)
        return accepted


def message_interval_params(message_name: str, rate_hz: float) -> tuple[float, ...]:
    """COMMAND_LONG params 1..7 of MAV_CMD_SET_MESSAGE_INTERVAL (511) for a message name.

    param1 = message id, param2 = interval [us] = 1e6 / rate (-1 disables the message).
    """
    message_id = getattr(dialect(), f"MAVLINK_MSG_ID_{message_name.upper()}", None)
    if message_id is None:
        raise ValueError(f"telemetry_rates_hz: unknown MAVLink message {message_name!r}")
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    return (float(message_id), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0)
