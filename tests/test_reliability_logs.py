"""Flight-log reading: the minimal layout, and bad files reported and skipped one by one."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.writer import Writer

from shield.reliability.logs import MissionRecord, read_flight_logs, write_mission_log


def _records(n: int, seed: int, prefix: str = "m") -> list[MissionRecord]:
    rng = np.random.default_rng(seed)
    outcomes = ["docked", "collision", "timeout", None]
    return [
        MissionRecord(f"{prefix}{i}", rng.normal(size=8).tolist(), outcomes[i % 4], i * 10**11)
        for i in range(n)
    ]


def test_round_trip_keeps_states_ids_and_outcomes(tmp_path):
    recs = _records(12, 0)
    write_mission_log(tmp_path / "a.mcap", recs, vehicle="rov7")
    result = read_flight_logs([tmp_path / "a.mcap"])
    assert result.problems == ()
    assert [m.mission_id for m in result.missions] == [r.mission_id for r in recs]
    assert [m.outcome for m in result.missions] == [r.outcome for r in recs]
    assert {m.vehicle for m in result.missions} == {"rov7"}
    np.testing.assert_array_equal(
        result.initial_states(), np.array([r.initial_state for r in recs])
    )


def _raw_log(path, events, extra_topic=None, encoding="json"):
    """Write events [(log_time, payload bytes)] on rov/rov1/mission with the raw mcap Writer."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        if extra_topic is not None:
            other = w.register_channel(topic=extra_topic, message_encoding="json", schema_id=0)
            w.add_message(other, 1, b'{"width": 2}', 1)
        ch = w.register_channel(topic="rov/rov1/mission", message_encoding=encoding, schema_id=0)
        for t, payload in events:
            w.add_message(ch, t, payload, t)
        w.finish()


def _start(mid, state, t=0):
    return (t, json.dumps({"event": "start", "mission_id": mid, "initial_state": state}).encode())


def test_other_channels_are_ignored_and_start_without_end_is_kept(tmp_path):
    _raw_log(
        tmp_path / "r.mcap",
        [_start("a", [0.5] * 8, 5), _start(3, [1.0] * 8, 9)],
        extra_topic="rov/rov1/camera/frame",
    )
    result = read_flight_logs([tmp_path / "r.mcap"])
    assert result.problems == ()
    assert [m.mission_id for m in result.missions] == ["a", "3"]
    assert all(m.outcome is None for m in result.missions)


def test_bad_messages_are_reported_and_the_rest_of_the_file_kept(tmp_path):
    events = [
        _start("good1", [0.1] * 8, 1),
        (2, b"{not json"),
        _start("short", [0.1] * 7, 3),
        (
            4,
            json.dumps(
                {"event": "start", "mission_id": "nan", "initial_state": [math.nan] + [0.0] * 7}
            ).encode(),
        ),
        (5, json.dumps({"event": "launch", "mission_id": "x"}).encode()),
        (6, json.dumps({"event": "end", "mission_id": "ghost", "outcome": "docked"}).encode()),
        _start("good2", [0.2] * 8, 7),
    ]
    _raw_log(tmp_path / "b.mcap", events)
    result = read_flight_logs([tmp_path / "b.mcap"])
    assert [m.mission_id for m in result.missions] == ["good1", "good2"]
    kinds = sorted(p.kind for p in result.problems)
    assert kinds == ["bad_message"] * 4 + ["unmatched_end"]
    assert not any(p.skipped for p in result.problems)
    assert any("initial_state[0]" in p.detail for p in result.problems)


@pytest.mark.parametrize(
    "damage",
    [
        "truncate_half",
        "truncate_tail",
        "flip_bytes",
        "not_mcap",
        "empty",
        "foreign",
        "wrong_encoding",
        "missing",
    ],
)
def test_damaged_file_is_reported_and_skipped_without_losing_the_others(tmp_path, damage):
    write_mission_log(tmp_path / "good1.mcap", _records(5, 1, "a"))
    write_mission_log(tmp_path / "good2.mcap", _records(4, 2, "b"))
    bad = tmp_path / "bad.mcap"
    write_mission_log(bad, _records(6, 3, "c"))
    data = bad.read_bytes()
    if damage == "truncate_half":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "truncate_tail":
        bad.write_bytes(data[:-5])  # inside the footer: the one chunk is still whole
    elif damage == "flip_bytes":
        raw = bytearray(data)
        for k in range(len(raw) // 3, len(raw) // 3 + 16):
            raw[k] ^= 0x5A
        bad.write_bytes(bytes(raw))
    elif damage == "not_mcap":
        bad.write_text("timestamp,x,y\n1,2,3\n")
    elif damage == "empty":
        bad.write_bytes(b"")
    elif damage == "foreign":
        with bad.open("wb") as f:
            w = Writer(f)
            w.start()
            ch = w.register_channel(topic="/tf", message_encoding="json", schema_id=0)
            w.add_message(ch, 1, b"{}", 1)
            w.finish()
    elif damage == "wrong_encoding":
        _raw_log(bad, [_start("c0", [0.0] * 8)], encoding="cdr")
    else:
        bad.unlink()
    result = read_flight_logs([tmp_path / "good1.mcap", bad, tmp_path / "good2.mcap"])
    kept = [f"c{i}" for i in range(6)] if damage == "truncate_tail" else []
    assert [m.mission_id for m in result.missions] == [f"a{i}" for i in range(5)] + kept + [
        f"b{i}" for i in range(4)
    ]
    assert len(result.problems) == 1
    problem = result.problems[0]
    assert problem.path == str(bad) and problem.skipped == (damage != "truncate_tail")
    expected = {
        "truncate_half": "truncated",
        "truncate_tail": "truncated",
        "flip_bytes": "corrupt",
        "not_mcap": "not_mcap",
        "empty": "not_mcap",
        "foreign": "foreign",
        "wrong_encoding": "foreign",
        "missing": "missing",
    }
    assert problem.kind == expected[damage], problem


def test_same_file_twice_and_directories(tmp_path):
    write_mission_log(tmp_path / "a.mcap", _records(3, 4))
    (tmp_path / "sub").mkdir()
    write_mission_log(tmp_path / "sub" / "b.mcap", _records(2, 5, "z"))
    result = read_flight_logs([tmp_path, tmp_path / "a.mcap"])
    assert [m.mission_id for m in result.missions] == ["m0", "m1", "m2", "z0", "z1"]
    assert [p.kind for p in result.problems] == ["duplicate"]
    assert not result.problems[0].skipped


def test_messages_encoded_by_the_bus_codec_are_read(tmp_path):
    from bus.codec import encode
    from bus.messages import MissionEvent

    state = (-2.0, 0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0)
    start = MissionEvent(stamp=1.0, seq=0, event="start", mission_id="bus-1", initial_state=state)
    end = MissionEvent(
        stamp=9.0, seq=1, event="end", mission_id="bus-1", initial_state=state, outcome="collision"
    )
    _raw_log(tmp_path / "bus.mcap", [(10, encode(start)), (90, encode(end))])
    result = read_flight_logs([tmp_path / "bus.mcap"])
    assert result.problems == ()
    (mission,) = result.missions
    assert mission.initial_state == state and mission.outcome == "collision"


def test_a_killed_recorder_file_keeps_its_complete_chunks(tmp_path):
    recs = _records(40, 6)
    path = tmp_path / "killed.mcap"
    write_mission_log(path, recs, chunk_size=512)  # many small chunks
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    result = read_flight_logs([path])
    (problem,) = result.problems
    assert problem.kind == "truncated" and not problem.skipped
    ids = [m.mission_id for m in result.missions]
    assert 5 < len(ids) < 40 and ids == [r.mission_id for r in recs[: len(ids)]]
    np.testing.assert_array_equal(
        result.initial_states(), np.array([r.initial_state for r in recs[: len(ids)]])
    )


def test_an_end_in_the_next_rotated_file_is_matched(tmp_path):
    state = [0.1] * 8
    _raw_log(tmp_path / "1.mcap", [_start("split", state, 5)])
    end = json.dumps({"event": "end", "mission_id": "split", "outcome": "timeout"}).encode()
    _raw_log(tmp_path / "2.mcap", [(50, end)])
    result = read_flight_logs([tmp_path / "1.mcap", tmp_path / "2.mcap"])
    assert result.problems == ()
    assert [(m.mission_id, m.outcome) for m in result.missions] == [("split", "timeout")]
