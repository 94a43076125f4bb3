"""Checking flight logs: channels, message counts and sequence gaps per bus key.

`summarise(readouts)` merges one or more files of a run (in order, e.g. rotated files) and
reports for each topic the count, the first and last sequence number, the gaps (missing seq
ranges) and restarts (seq going backwards: a publisher restarted and counts from 0 again).
Bus messages carry `seq` +1 per message per publisher, and the recorder writes it as the MCAP
sequence (mod 2^32), so a gap means lost messages (before the recorder: the bus dropped
them; or in the recorder: a crash cut the file). Scene topics carry no sequence and are only
counted. Frames recorded with frame_decimation > 1 show gaps by design.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from shield.recorder.flightlog import LogReadout

__all__ = ["TopicSummary", "summarise"]


@dataclass
class TopicSummary:
    """One topic of a run: counts, seq range, missing seq ranges, restarts."""

    topic: str
    schema_name: str
    count: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    gaps: list[tuple[int, int]] = field(default_factory=list)  # missing [from, to] inclusive
    restarts: int = 0

    @property
    def missing(self) -> int:
        return sum(hi - lo + 1 for lo, hi in self.gaps)

    def to_json(self) -> dict[str, object]:
        return {
            "schema": self.schema_name,
            "count": self.count,
            "first_seq": self.first_seq,
            "last_seq": self.last_seq,
            "missing": self.missing,
            "gaps": [list(g) for g in self.gaps],
            "restarts": self.restarts,
        }


def summarise(readouts: Iterable[LogReadout]) -> dict[str, TopicSummary]:
    """Per-topic summary over the files of one run, read in the given order."""
    topics: dict[str, TopicSummary] = {}
    for readout in readouts:
        for message in readout.messages:
            summary = topics.get(message.topic)
            if summary is None:
                summary = topics[message.topic] = TopicSummary(message.topic, message.schema_name)
            summary.count += 1
            if not message.topic.startswith("rov/"):
                continue  # scene entities: no sequence numbers
            seq = message.sequence
            if summary.last_seq is None:
                summary.first_seq = seq
            elif seq <= summary.last_seq:
                summary.restarts += 1
            elif seq > summary.last_seq + 1:
                summary.gaps.append((summary.last_seq + 1, seq - 1))
            summary.last_seq = seq
    return topics
