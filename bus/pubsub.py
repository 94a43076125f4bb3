"""Typed publishers and subscribers over a zenoh session, with the one codec.

`Publisher(session, key, Command)` encodes and puts messages of one type (and numbers them:
`next_seq()`). `Subscriber(session, key, StateEstimate, callback=None)` decodes every sample;
a payload that does not decode (corrupt, wrong type, non-finite, wrong sizes) is dropped,
counted by reason and logged (at most once a second per subscriber, so a flood cannot fill
the log) - it never raises into the node. Without a callback the subscriber keeps the latest
message and its receive time (`latest()`); with one, the callback runs on zenoh's thread and
an exception in it is caught, counted ("callback_error") and logged.

Both are thread-safe. `counters()` feeds the node's Health report.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from bus.codec import CodecError, decode, decode_any, encode

if TYPE_CHECKING:
    import zenoh

__all__ = ["Publisher", "Received", "Subscriber"]

T = TypeVar("T")
log = logging.getLogger("bus")
_LOG_INTERVAL_S = 1.0


@dataclass(frozen=True)
class Received(Generic[T]):
    """A decoded message, the key it came on, when it arrived (time.monotonic()), the bytes."""

    message: T
    key: str
    received: float
    payload: bytes = b""


class Publisher(Generic[T]):
    """Puts messages of one type on one key. `put` refuses a message of another type."""

    def __init__(self, session: zenoh.Session, key: str, message_type: type[T]) -> None:
        self.key = key
        self.message_type = message_type
        self._publisher = session.declare_publisher(key)
        self._seq = 0
        self._lock = threading.Lock()
        self.sent = 0

    def next_seq(self) -> int:
        """The next sequence number for this key (0, 1, 2, ...)."""
        with self._lock:
            seq = self._seq
            self._seq += 1
            return seq

    def put(self, message: T) -> None:
        """Encode and publish. TypeError for a message of the wrong type (a programming error)."""
        if type(message) is not self.message_type:
            raise TypeError(
                f"publisher on {self.key} sends {self.message_type.__name__}, "
                f"got {type(message).__name__}"
            )
        self._publisher.put(encode(message))
        self.sent += 1

    def has_subscribers(self) -> bool:
        """Whether some subscriber matches this key right now (zenoh matching status)."""
        status = self._publisher.matching_status  # zenoh 1.10: MatchingStatus(matching=bool)
        return bool(getattr(status, "matching", status))

    def put_raw(self, payload: bytes) -> None:
        """Publish bytes as they are (tests: corrupt payloads)."""
        self._publisher.put(payload)

    def close(self) -> None:
        self._publisher.undeclare()


class Subscriber(Generic[T]):
    """Decodes samples on `key` (may contain wildcards) as `message_type` (None: any type)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_type: type[T] | None,
        callback: Callable[[Received[T]], None] | None = None,
        *,
        name: str | None = None,
    ) -> None:
        self.key = key
        self.name = name or key
        self.message_type = message_type
        self._callback = callback
        self._lock = threading.Lock()
        self._latest: Received[T] | None = None
        self._counts: Counter[str] = Counter()
        self._last_log = -float("inf")
        self._suppressed = 0
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _decode(self, payload: bytes) -> Any:
        if self.message_type is None:
            return decode_any(payload)
        return decode(payload, self.message_type)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on a zenoh thread: nothing may escape from here.
        try:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            try:
                message = self._decode(payload)
            except CodecError as error:
                self._drop(error.reason, f"{key}: dropped {len(payload)} bytes: {error}")
                return
            received = Received(
                message=message, key=key, received=time.monotonic(), payload=payload
            )
            with self._lock:
                self._latest = received
                self._counts["received"] += 1
            if self._callback is not None:
                try:
                    self._callback(received)
                except Exception as error:  # a bug in the node's callback: count, log, go on
                    self._drop("callback_error", f"{key}: callback raised {error!r}")
        except Exception as error:  # pragma: no cover - defensive: zenoh must never see it
            self._drop("internal_error", f"{self.key}: {error!r}")

    def _drop(self, reason: str, text: str) -> None:
        now = time.monotonic()
        with self._lock:
            self._counts[f"dropped.{reason}"] += 1
            self._counts["dropped"] += 1
            if now - self._last_log < _LOG_INTERVAL_S:
                self._suppressed += 1
                return
            suppressed, self._suppressed, self._last_log = self._suppressed, 0, now
        more = f" (+{suppressed} more dropped since the last report)" if suppressed else ""
        log.warning("%s%s", text, more)

    def latest(self) -> Received[T] | None:
        """The most recent valid message (None before the first)."""
        with self._lock:
            return self._latest

    def counters(self) -> dict[str, int]:
        """received, dropped, dropped.<reason> (corrupt, wrong_type, ..., callback_error)."""
        with self._lock:
            return dict(self._counts)

    def close(self) -> None:
        self._subscriber.undeclare()
