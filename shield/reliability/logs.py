"""Flight logs (MCAP) in, the initial state of each docking mission out.

Minimal channel layout (what this reader needs; logs from other systems convert to it):

- An MCAP file (https://mcap.dev), chunked or not, any compression the `mcap` library reads.
- One channel per vehicle with topic ``rov/<vehicle>/mission`` and message encoding
  ``json``; its schema (optional) is a JSON schema with encoding ``jsonschema``.
- Each message on it is one UTF-8 JSON object, a MissionEvent::

      {"stamp": 12.5, "seq": 3, "event": "start", "mission_id": "m-0007",
       "initial_state": [x, y, z, psi, u, v, w, r], "outcome": null}

  ``event`` is ``"start"`` or ``"end"``; ``mission_id`` a string (an integer is accepted);
  ``initial_state`` has the 8 docking-state components in the order
  x, y, z [m, cage frame], psi [rad], u, v, w [m/s, body frame], r [rad/s] (required on
  "start", ignored on "end"); ``outcome`` is ``"docked" | "collision" | "timeout"`` on
  "end", ``null`` otherwise.  ``stamp`` and ``seq`` are optional here.
- The log time of each message is wall-clock nanoseconds.

The initial state of a mission is the ``initial_state`` of its "start" event (the writer puts
there the observation-interval centre at start, or the simulator's ``sim/truth`` state when
there is one).  Every other channel (camera, shield decisions, Foxglove scene entities, ...)
is ignored, so a full recorder log is a valid input.

Robustness: each file is read on its own. A file that is not MCAP, fails a CRC check, or
has no mission channel ("foreign") is reported as a `FileProblem` and skipped whole. A file
cut short (the recorder was killed mid-write: no footer, a partial last chunk) is reported,
and the mission events in its complete chunks before the cut are kept (they passed their CRC
checks); a file cut inside its first chunk has nothing to keep and is skipped. A malformed
mission message (bad JSON, missing field, wrong length, non-finite number) is reported and
skipped, the rest of that file kept. An "end" is matched to its "start" across files (the
recorder rotates files); the same start seen twice (a file given twice) is kept once and
reported. Nothing from the other files is lost.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

__all__ = [
    "MISSION_TOPIC_PATTERN",
    "N_STATE",
    "FileProblem",
    "LogReadResult",
    "Mission",
    "MissionRecord",
    "mission_event_schema",
    "read_flight_logs",
    "write_mission_log",
]

N_STATE = 8
MISSION_TOPIC_PATTERN = re.compile(r"^rov/([^/]+)/mission$")
OUTCOMES = ("docked", "collision", "timeout")

ProblemKind = Literal[
    "missing",
    "unreadable",
    "not_mcap",
    "truncated",
    "corrupt",
    "foreign",
    "bad_message",
    "duplicate",
    "unmatched_end",
]


@dataclass(frozen=True)
class Mission:
    """One docking mission found in a log.

    initial_state: the 8 docking-state components at the start event (see module docstring).
    outcome: from the matching "end" event, or None when the log has no end for it.
    """

    source: str
    vehicle: str
    mission_id: str
    initial_state: tuple[float, ...]
    start_log_time_ns: int
    outcome: str | None


@dataclass(frozen=True)
class FileProblem:
    """Something wrong with one file. skipped=True: the whole file contributed nothing."""

    path: str
    kind: ProblemKind
    detail: str
    skipped: bool


@dataclass(frozen=True)
class LogReadResult:
    missions: tuple[Mission, ...]
    problems: tuple[FileProblem, ...]
    files_read: tuple[str, ...]

    def initial_states(self) -> np.ndarray:
        """(n_missions, 8) float64 array of the missions' initial states, in reading order."""
        if not self.missions:
            return np.zeros((0, N_STATE))
        return np.array([m.initial_state for m in self.missions], dtype=np.float64)


@dataclass(frozen=True)
class MissionRecord:
    """What `write_mission_log` writes for one mission (a start and, with outcome, an end)."""

    mission_id: str
    initial_state: Sequence[float]
    outcome: str | None = "docked"
    start_time_ns: int = 0
    duration_ns: int = 30_000_000_000


def mission_event_schema() -> dict[str, Any]:
    """The JSON schema of the MissionEvent messages on ``rov/<vehicle>/mission``."""
    return {
        "title": "MissionEvent",
        "type": "object",
        "properties": {
            "stamp": {"type": "number"},
            "seq": {"type": "integer"},
            "event": {"type": "string", "enum": ["start", "end"]},
            "mission_id": {"type": "string"},
            "initial_state": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": N_STATE,
                "maxItems": N_STATE,
            },
            "outcome": {"type": ["string", "null"], "enum": [*OUTCOMES, None]},
        },
        "required": ["event", "mission_id", "initial_state"],
    }


def _expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files as given; a directory stands for its *.mcap files (sorted, recursive)."""
    out: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*.mcap") if q.is_file()))
        else:
            out.append(p)
    return out


class _ForeignLayoutError(Exception):
    """The file is MCAP but its mission channel is not in the documented layout."""


def _classify_read_error(exc: BaseException) -> tuple[ProblemKind, str]:
    from mcap.exceptions import EndOfFile, InvalidMagic
    from mcap.stream_reader import CRCValidationError

    if isinstance(exc, InvalidMagic):
        return "not_mcap", "not an MCAP file (bad magic bytes)"
    if isinstance(exc, (EndOfFile, struct.error)):
        # struct.error: the reader asked for more bytes than the file has left.
        return "truncated", "file ends in the middle of a record (truncated?)"
    if isinstance(exc, CRCValidationError):
        return "corrupt", f"CRC check failed: {exc}"
    return "corrupt", f"{type(exc).__name__}: {exc}"


def _parse_event(payload: bytes) -> dict[str, Any]:
    """Decode and check one MissionEvent; ValueError says what is wrong."""
    try:
        obj = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not UTF-8 JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    event = obj.get("event")
    if event not in ("start", "end"):
        raise ValueError(f"event must be 'start' or 'end', got {event!r}")
    mission_id = obj.get("mission_id")
    if isinstance(mission_id, bool) or not isinstance(mission_id, (str, int)):
        raise ValueError(f"mission_id must be a string, got {mission_id!r}")
    out: dict[str, Any] = {"event": event, "mission_id": str(mission_id)}
    if event == "start":
        state = obj.get("initial_state")
        if not isinstance(state, list) or len(state) != N_STATE:
            raise ValueError(f"initial_state must be a list of {N_STATE} numbers, got {state!r}")
        values = []
        for i, v in enumerate(state):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"initial_state[{i}] is not a finite number: {v!r}")
            values.append(float(v))
        out["initial_state"] = tuple(values)
    else:
        outcome = obj.get("outcome")
        if outcome is not None and outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {OUTCOMES} or null, got {outcome!r}")
        out["outcome"] = outcome
    return out


@dataclass(frozen=True)
class _Event:
    path: str
    log_time: int
    vehicle: str
    event: str
    mission_id: str
    initial_state: tuple[float, ...] | None
    outcome: str | None


def _read_events(path: Path) -> tuple[list[_Event], list[FileProblem]]:
    """The parsed mission events of one file and what was wrong with it."""
    from mcap.reader import NonSeekingReader

    name = str(path)
    if not path.exists():
        return [], [FileProblem(name, "missing", "no such file", True)]
    if path.is_file() and path.stat().st_size == 0:
        return [], [FileProblem(name, "not_mcap", "empty file", True)]
    raw: list[tuple[int, str, bytes]] = []
    problems: list[FileProblem] = []
    try:
        with path.open("rb") as stream:
            # Linear read with CRC checks: a truncated file fails at its cut, whatever its
            # summary says, after yielding every complete chunk before it.
            reader = NonSeekingReader(stream, validate_crcs=True)
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                match = MISSION_TOPIC_PATTERN.match(channel.topic)
                if match is None:
                    continue
                if channel.message_encoding != "json":
                    raise _ForeignLayoutError(
                        f"channel {channel.topic!r} has message encoding "
                        f"{channel.message_encoding!r}, expected 'json'"
                    )
                raw.append((message.log_time, match.group(1), bytes(message.data)))
    except OSError as exc:
        return [], [FileProblem(name, "unreadable", str(exc), True)]
    except _ForeignLayoutError as exc:
        return [], [FileProblem(name, "foreign", str(exc), True)]
    except Exception as exc:  # noqa: BLE001 - any decoder failure is reported for this file
        kind, detail = _classify_read_error(exc)
        if kind != "truncated" or not raw:
            return [], [FileProblem(name, kind, detail, True)]
        # A recorder killed mid-write leaves a file cut inside its last chunk: the complete
        # chunks before the cut are intact (CRC-checked), so their events are kept.
        problems.append(
            FileProblem(name, kind, f"{detail}; {len(raw)} mission events before it kept", False)
        )
    if not raw and not problems:
        return [], [FileProblem(name, "foreign", "no rov/<vehicle>/mission channel", True)]
    events: list[_Event] = []
    for log_time, vehicle, payload in sorted(raw, key=lambda e: e[0]):
        try:
            ev = _parse_event(payload)
        except ValueError as exc:
            where = f"rov/{vehicle}/mission at log time {log_time}"
            problems.append(FileProblem(name, "bad_message", f"{where}: {exc}", False))
            continue
        events.append(
            _Event(
                name,
                log_time,
                vehicle,
                ev["event"],
                ev["mission_id"],
                ev.get("initial_state"),
                ev.get("outcome"),
            )
        )
    return events, problems


def read_flight_logs(paths: Iterable[str | Path]) -> LogReadResult:
    """Read every mission from the given MCAP files (a directory means its *.mcap files).

    Missions are returned in file order, then log-time order. An "end" is matched to its
    "start" across files (a rotating recorder may split a mission over two files). The same
    start (vehicle, mission_id, log time) seen twice is kept once and reported.
    """
    problems: list[FileProblem] = []
    files_read: list[str] = []
    starts: dict[tuple[str, str], _Event] = {}
    order: list[tuple[str, str]] = []
    ends: list[_Event] = []
    for path in _expand_paths(paths):
        events, file_problems = _read_events(path)
        problems.extend(file_problems)
        if not any(p.skipped for p in file_problems):
            files_read.append(str(path))
        repeated: list[str] = []
        for ev in events:
            key = (ev.vehicle, ev.mission_id)
            if ev.event == "end":
                ends.append(ev)
            elif key not in starts:
                starts[key] = ev
                order.append(key)
            elif starts[key].log_time == ev.log_time:
                repeated.append(ev.mission_id)
            else:
                detail = f"second start of mission {ev.mission_id!r} (first in {starts[key].path})"
                problems.append(FileProblem(str(path), "duplicate", detail, False))
        if repeated:
            detail = f"{len(repeated)} mission(s) already read from an earlier file, e.g. "
            problems.append(FileProblem(str(path), "duplicate", detail + repr(repeated[0]), False))
    outcomes: dict[tuple[str, str], str | None] = {}
    for ev in ends:
        key = (ev.vehicle, ev.mission_id)
        if key not in starts:
            detail = f"end of mission {ev.mission_id!r} without a start in any file"
            problems.append(FileProblem(ev.path, "unmatched_end", detail, False))
        else:
            outcomes[key] = ev.outcome
    missions = tuple(
        Mission(
            starts[k].path,
            k[0],
            k[1],
            starts[k].initial_state or (),
            starts[k].log_time,
            outcomes.get(k),
        )
        for k in order
    )
    return LogReadResult(missions, tuple(problems), tuple(files_read))


def write_mission_log(
    path: str | Path,
    missions: Sequence[MissionRecord],
    vehicle: str = "rov1",
    chunk_size: int = 1024 * 1024,
) -> None:
    """Write missions in the minimal layout (a converter target for other systems' logs)."""
    from mcap.writer import Writer

    with Path(path).open("wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size)
        writer.start(profile="", library="rovshield-reliability")
        schema_id = writer.register_schema(
            name="MissionEvent",
            encoding="jsonschema",
            data=json.dumps(mission_event_schema()).encode(),
        )
        channel_id = writer.register_channel(
            topic=f"rov/{vehicle}/mission", message_encoding="json", schema_id=schema_id
        )
        seq = 0
        for m in missions:
            state = [float(v) for v in m.initial_state]
            t0 = int(m.start_time_ns)
            start = {
                "stamp": t0 * 1e-9,
                "seq": seq,
                "event": "start",
                "mission_id": m.mission_id,
                "initial_state": state,
                "outcome": None,
            }
            writer.add_message(channel_id, t0, json.dumps(start).encode(), t0, sequence=seq)
            seq += 1
            if m.outcome is not None:
                t1 = t0 + int(m.duration_ns)
                end = {
                    "stamp": t1 * 1e-9,
                    "seq": seq,
                    "event": "end",
                    "mission_id": m.mission_id,
                    "initial_state": state,
                    "outcome": m.outcome,
                }
                writer.add_message(channel_id, t1, json.dumps(end).encode(), t1, sequence=seq)
                seq += 1
        writer.finish()
