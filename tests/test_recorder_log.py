"""Flight-log writer, scene entities and the Recorder core, read back with the mcap library."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bus import keys
from bus.codec import encode
from bus.config import ConfigError
from bus.messages import Command, Frame, MissionEvent, ShieldDecision
from bus.pubsub import Received
from shield.recorder.flightlog import FlightLogWriter, read_flight_log, read_flight_logs
from shield.recorder.recorder import Recorder
from shield.recorder.scene import CAGE_TOPIC, REACH_TOPIC, load_cage_walls
from shield.recorder.settings import recorder_settings


def _received(key: str, message: object) -> Received:
    return Received(message=message, key=key, received=time.monotonic(), payload=encode(message))


def _decision(seq: int, verdict: str = "approve", steps: int = 3) -> ShieldDecision:
    sent = Command.neutral(stamp=time.monotonic(), seq=seq, source="shield")
    return ShieldDecision(
        stamp=time.monotonic(),
        seq=seq,
        verdict=verdict,
        reason="verified",
        proposed=sent,
        sent=sent,
        verified=True,
        reach_lower=[[-2.0 + 0.1 * k] * 8 for k in range(steps)],
        reach_upper=[[-1.9 + 0.1 * k] * 8 for k in range(steps)],
        compute_ms=3.0,
    )


def test_recorder_writes_every_key_with_json_schema_and_scenes(tmp_path: Path) -> None:
    command_key = keys.key("rov0", keys.SHIELD_COMMAND)
    decision_key = keys.key("rov0", keys.SHIELD_DECISION)
    mission_key = keys.key("rov0", keys.MISSION)
    with FlightLogWriter(tmp_path, flush_period_s=0.2) as log:
        recorder = Recorder(log, load_cage_walls())
        for seq in range(5):
            recorder.record(_received(command_key, Command.neutral(stamp=1.0, seq=seq, source="s")))
            recorder.record(
                _received(decision_key, _decision(seq, "veto" if seq == 3 else "approve"))
            )
        start = MissionEvent(
            stamp=2.0, seq=0, event="start", mission_id="m7", initial_state=[-2.0] + [0.0] * 7
        )
        recorder.record(_received(mission_key, start))
        # A valid message on a key that carries another type is not recorded.
        recorder.record(_received(command_key, start))
        assert recorder.counts["skipped.wrong_type_for_key"] == 1
    (path,) = log.files
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None  # a cleanly closed file is complete
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {command_key, decision_key, mission_key, CAGE_TOPIC, REACH_TOPIC}
        for topic in (command_key, decision_key, mission_key):
            channel = by_topic[topic]
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == keys.message_type_for_key(topic)
        assert summary.schemas[by_topic[REACH_TOPIC].schema_id].name == "foxglove.SceneUpdate"
        messages = list(reader.iter_messages())
    per_topic: dict[str, list] = {}
    for _schema, channel, message in messages:
        per_topic.setdefault(channel.topic, []).append(message)
    assert [m.sequence for m in per_topic[command_key]] == list(range(5))
    assert [json.loads(m.data)["seq"] for m in per_topic[decision_key]] == list(range(5))
    assert len(per_topic[REACH_TOPIC]) == 5 and len(per_topic[CAGE_TOPIC]) == 1
    (mission,) = per_topic[mission_key]
    assert json.loads(mission.data)["initial_state"][0] == -2.0
    # Log times are wall clock ns (within the last minute).
    assert abs(mission.log_time - time.time_ns()) < 60e9
    # The reach entity carries the entity id and frame (protobuf strings are plain bytes).
    assert b"reach" in per_topic[REACH_TOPIC][0].data and b"cage" in per_topic[REACH_TOPIC][0].data


def test_reliability_reader_finds_the_missions(tmp_path: Path) -> None:
    logs = pytest.importorskip("shield.reliability.logs")
    mission_key = keys.key("rov0", keys.MISSION)
    initial = [-2.5, 0.1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0]
    with FlightLogWriter(tmp_path) as log:
        recorder = Recorder(log, load_cage_walls())
        for event, outcome, seq in (("start", None, 0), ("end", "docked", 1)):
            recorder.record(
                _received(
                    mission_key,
                    MissionEvent(
                        stamp=1.0 + seq,
                        seq=seq,
                        event=event,
                        mission_id="m1",
                        initial_state=initial,
                        outcome=outcome,
                    ),
                )
            )
    result = logs.read_flight_logs(log.files)
    assert len(result.missions) == 1, result.problems
    (mission,) = result.missions
    assert list(mission.initial_state) == initial and mission.outcome == "docked"


def test_rotation_makes_several_complete_files_each_with_the_cage(tmp_path: Path) -> None:
    key = keys.key("rov0", keys.POLICY_PROPOSAL)
    with FlightLogWriter(tmp_path, rotate_after_bytes=3000, compression="none") as log:
        recorder = Recorder(log, load_cage_walls())
        for seq in range(200):
            recorder.record(_received(key, Command.neutral(stamp=1.0, seq=seq, source="policy")))
    assert len(log.files) >= 3
    readouts = read_flight_logs(tmp_path)
    assert [r.path for r in readouts] == sorted(log.files)
    sequences = []
    for readout in readouts:
        assert not readout.truncated, readout.problem
        assert len(readout.on(CAGE_TOPIC)) == 1  # every file stands alone
        sequences += [m.sequence for m in readout.on(key)]
    assert sequences == list(range(200))  # nothing lost or repeated across the rotation


def test_time_rotation(tmp_path: Path) -> None:
    key = keys.key("rov0", keys.POLICY_PROPOSAL)
    with FlightLogWriter(tmp_path, rotate_after_s=0.3, flush_period_s=0.1) as log:
        recorder = Recorder(log, load_cage_walls())
        for seq in range(8):
            recorder.record(_received(key, Command.neutral(stamp=1.0, seq=seq, source="policy")))
            time.sleep(0.1)
    assert len(log.files) >= 2
    total = sum(len(read_flight_log(p).on(key)) for p in log.files)
    assert total == 8


def test_frame_decimation(tmp_path: Path) -> None:
    key = keys.key("rov0", keys.CAMERA_FRAME)
    with FlightLogWriter(tmp_path) as log:
        recorder = Recorder(log, load_cage_walls(), frame_decimation=3)
        for seq in range(7):
            frame = Frame(stamp=1.0, seq=seq, width=2, height=1, encoding="mono8", data=b"ab")
            recorder.record(_received(key, frame))
    assert [m.sequence for m in read_flight_log(log.files[0]).on(key)] == [0, 3, 6]


def test_cage_walls_surround_the_inner_space() -> None:
    walls = dict((name, (centre, size)) for name, centre, size in load_cage_walls())
    assert set(walls) == {"back", "port", "starboard", "top", "bottom"}
    (bx, _, _), (bt, _, _) = walls["back"]
    assert bx - bt / 2 == pytest.approx(0.86)  # inner face of the back wall at inner length
    (_, py, _), (_, pt, _) = walls["port"]
    assert py + pt / 2 == pytest.approx(-0.31)  # inner face of the port wall at -W/2


def test_recorder_settings_validation() -> None:
    assert recorder_settings({}).flush_period_s == 0.7
    with pytest.raises(ConfigError, match="live.host"):
        recorder_settings({"live": {"enabled": True, "host": "0.0.0.0"}}, "rec.toml")
    with pytest.raises(ConfigError, match=r"rec.toml: key recorder.flush_period_s"):
        recorder_settings({"recorder": {"flush_period_s": 0}}, "rec.toml")
    with pytest.raises(ConfigError, match="compression"):
        recorder_settings({"recorder": {"compression": "gzip"}})
    with pytest.raises(ConfigError, match="unknown table"):
        recorder_settings({"recordr": {}})


def test_summary_finds_gaps_restarts_and_the_cli_reports_them(tmp_path: Path) -> None:
    import subprocess
    import sys

    from shield.recorder.check import summarise

    key = keys.key("rov0", keys.POLICY_PROPOSAL)
    with FlightLogWriter(tmp_path) as log:
        recorder = Recorder(log, load_cage_walls())
        for seq in (0, 1, 2, 5, 6, 9, 0, 1):  # lost 3-4 and 7-8, then a publisher restart
            recorder.record(_received(key, Command.neutral(stamp=1.0, seq=seq, source="p")))
    summary = summarise(read_flight_logs(tmp_path))[key]
    assert summary.gaps == [(3, 4), (7, 8)] and summary.missing == 4 and summary.restarts == 1
    assert summary.count == 8
    done = subprocess.run(
        [sys.executable, "-m", "shield.cli", "log-info", str(tmp_path), "--json"],
        capture_output=True,
        timeout=60,
    )
    assert done.returncode == 1  # a gap: not ok
    report = json.loads(done.stdout)
    assert report["ok"] is False and report["topics"][key]["gaps"] == [[3, 4], [7, 8]]
    assert report["topics"][CAGE_TOPIC]["count"] == 1


def test_a_failed_write_is_counted_not_raised(tmp_path: Path) -> None:
    key = keys.key("rov0", keys.POLICY_PROPOSAL)
    log = FlightLogWriter(tmp_path)
    recorder = Recorder(log, load_cage_walls())
    log.close()  # writing now fails (as with a vanished disk)
    recorder.record(_received(key, Command.neutral(stamp=1.0, seq=0, source="p")))
    assert recorder.counts["write_error"] == 1 and "write failed" in log.last_error
