"""MCAP flight logs: a rotating, crash-tolerant writer and a reader that survives truncation.

Writer (`FlightLogWriter`): one MCAP file at a time in `directory`, named
`<prefix>-<UTC yyyymmddThhmmss>-<index>.mcap`; one channel per topic (registered on its first
message, with its schema), log time = wall-clock ns. Every `flush_period_s` (0.7 s shipped) the
chunk in progress is closed and written out with its message index, and the file is flushed
to the OS (`flush()`; an fsync is not done: a process crash loses nothing the OS has, a power
cut can). A new file starts after `rotate_after_s` or `rotate_after_bytes`; the old one gets
its summary (indexes, statistics) and is complete.

What a crash loses (measured in tests/test_recorder_crash.py with SIGKILL): the messages of
the last, unflushed chunk - at most `flush_period_s` of data (plus the few ms of one flush) -
and the summary section of the file being written. Such a file has no footer: mcap's
make_reader/SeekingReader then fails outright (it parses the last bytes as a footer), while
NonSeekingReader reads every complete chunk in order and raises at the cut.
`read_flight_log(path)` does that and reports `truncated=True` instead of raising.
Complete (rotated or cleanly closed) files read with any MCAP reader.
"""

from __future__ import annotations

import datetime as _dt
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "FlightLogMessage",
    "FlightLogWriter",
    "LogReadout",
    "read_flight_log",
    "read_flight_logs",
]


@dataclass(frozen=True)
class _ChannelSpec:
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


class FlightLogWriter:
    """Thread-safe rotating MCAP writer (see module docstring). Use as a context manager."""

    def __init__(
        self,
        directory: str | Path,
        *,
        prefix: str = "rovshield",
        flush_period_s: float = 0.7,
        rotate_after_s: float = 600.0,
        rotate_after_bytes: int = 256 * 2**20,
        compression: str = "zstd",
        metadata: dict[str, str] | None = None,
    ) -> None:
        from mcap.writer import CompressionType

        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.flush_period_s = flush_period_s
        self.rotate_after_s = rotate_after_s
        self.rotate_after_bytes = rotate_after_bytes
        self._compression = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[compression]
        self._metadata = dict(metadata or {})
        self._lock = threading.RLock()
        self._specs: dict[str, _ChannelSpec] = {}
        self._file_channels: dict[str, int] = {}
        self._writer: Any = None
        self._stream: Any = None
        self._opened_at = 0.0
        self._index = 0
        self._last_flush = time.monotonic()
        self._unflushed = 0
        self.files: list[Path] = []
        self.messages_written = 0
        self.last_error = ""  # the latest write/flush failure, for the node's health
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._on_new_file: list[Any] = []
        with self._lock:
            self._open_next()
        self._flusher.start()

    # -- files ------------------------------------------------------------------------------
    def _open_next(self) -> None:
        from mcap.writer import Writer

        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
        path = self.directory / f"{self.prefix}-{stamp}-{self._index:04d}.mcap"
        self._index += 1
        self._stream = open(path, "wb")  # noqa: SIM115 - closed in _close_current
        # chunk_size is a byte cap; the time-based flush closes chunks every flush_period_s.
        self._writer = Writer(self._stream, chunk_size=4 * 2**20, compression=self._compression)
        self._writer.start(profile="", library="rovshield-recorder")
        if self._metadata:
            self._writer.add_metadata("rovshield", self._metadata)
        self._file_channels = {}
        self._opened_at = time.monotonic()
        self.files.append(path)
        for callback in self._on_new_file:
            callback()

    def _close_current(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._stream.close()
            self._writer = None

    def on_new_file(self, callback: Any) -> None:
        """Call `callback()` (under the writer's lock) after each new file opens, e.g. to
        re-write static scene entities so that every file stands alone."""
        self._on_new_file.append(callback)

    @property
    def current_file(self) -> Path:
        return self.files[-1]

    # -- writing ----------------------------------------------------------------------------
    def add_channel(
        self,
        topic: str,
        *,
        message_encoding: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
    ) -> None:
        """Declare a topic's encoding and schema (once; later calls must agree)."""
        spec = _ChannelSpec(topic, message_encoding, schema_name, schema_encoding, schema_data)
        with self._lock:
            known = self._specs.setdefault(topic, spec)
            if known != spec:
                raise ValueError(f"topic {topic!r} re-declared with another schema/encoding")

    def _channel_id(self, topic: str) -> int:
        channel_id = self._file_channels.get(topic)
        if channel_id is None:
            spec = self._specs[topic]
            schema_id = self._writer.register_schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
            )
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=spec.message_encoding, schema_id=schema_id
            )
            self._file_channels[topic] = channel_id
        return channel_id

    def write(
        self,
        topic: str,
        data: bytes,
        *,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message on a declared topic (log time: now, wall clock, by default)."""
        log_time = time.time_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._writer is None:
                raise RuntimeError("flight log is closed")
            self._maybe_rotate()
            self._writer.add_message(
                channel_id=self._channel_id(topic),
                log_time=log_time,
                data=data,
                publish_time=log_time if publish_time_ns is None else publish_time_ns,
                sequence=sequence % 2**32,
            )
            self._unflushed += len(data)
            self.messages_written += 1

    def _maybe_rotate(self) -> None:
        age = time.monotonic() - self._opened_at
        if age >= self.rotate_after_s or self._stream.tell() + self._unflushed >= (
            self.rotate_after_bytes
        ):
            self._close_current()
            self._unflushed = 0
            self._open_next()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS."""
        with self._lock:
            if self._writer is not None:
                self._writer.flush()
                self._unflushed = 0
            self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        # Wake exactly when the next flush is due (writes do not flush by themselves).
        while not self._stop.wait(
            max(0.0, self._last_flush + self.flush_period_s - time.monotonic())
        ):
            if time.monotonic() - self._last_flush >= self.flush_period_s:
                try:
                    self.flush()
                    with self._lock:
                        if self._writer is not None:
                            self._maybe_rotate()
                except OSError as error:  # e.g. disk full: reported in the node's health
                    self.last_error = f"flush failed: {error}"

    def close(self) -> None:
        """Finish the current file (summary and footer written: a complete MCAP)."""
        self._stop.set()
        if self._flusher.is_alive() and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=2 * self.flush_period_s)
        with self._lock:
            self._close_current()

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class FlightLogMessage:
    """One message of a flight log: topic, schema name, encoding, the bytes, times in ns."""

    topic: str
    schema_name: str
    message_encoding: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


@dataclass
class LogReadout:
    """What `read_flight_log` found: messages in file order and whether the file was cut."""

    path: Path
    messages: list[FlightLogMessage] = field(default_factory=list)
    truncated: bool = False
    problem: str = ""

    def topics(self) -> set[str]:
        return {m.topic for m in self.messages}

    def on(self, topic: str) -> list[FlightLogMessage]:
        return [m for m in self.messages if m.topic == topic]


def _records(reader: Any) -> Iterator[FlightLogMessage]:
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        yield FlightLogMessage(
            topic=channel.topic,
            schema_name=schema.name if schema is not None else "",
            message_encoding=channel.message_encoding,
            data=message.data,
            log_time_ns=message.log_time,
            publish_time_ns=message.publish_time,
            sequence=message.sequence,
        )


def read_flight_log(path: str | Path) -> LogReadout:
    """Every readable message of one MCAP file; a cut file gives truncated=True, not an error.

    A complete file is read through its summary (mcap SeekingReader). A cut file (no footer)
    makes SeekingReader fail (it parses the file's last bytes as a footer: observed
    RecordLengthLimitExceeded with mcap 1.6), so it is read linearly with NonSeekingReader,
    which yields every message of every complete chunk and then raises at the cut.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, SeekingReader

    readout = LogReadout(path=Path(path))
    with open(readout.path, "rb") as stream:
        try:
            seeking = SeekingReader(stream)
            if seeking.get_summary() is not None:
                readout.messages.extend(_records(seeking))
                return readout
        except (McapError, EOFError, ValueError, OSError) as error:
            readout.truncated = True
            readout.problem = f"no summary ({type(error).__name__}: {error})"
        stream.seek(0)
        try:
            readout.messages.extend(_records(NonSeekingReader(stream)))
        except (McapError, EOFError, ValueError, OSError) as error:
            # Everything before the cut has been kept.
            readout.truncated = True
            cut = f"cut after {len(readout.messages)} messages ({type(error).__name__})"
            readout.problem = f"{readout.problem}; {cut}" if readout.problem else cut
    return readout


def read_flight_logs(directory: str | Path, prefix: str = "") -> list[LogReadout]:
    """read_flight_log for every *.mcap in a folder, in file-name (= time) order."""
    return [read_flight_log(p) for p in sorted(Path(directory).glob(f"{prefix}*.mcap"))]
