"""The one codec: round trips for every message type, and each refusal reason."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import keys
from bus.codec import CodecError, decode, decode_any, encode
from bus.fields import MessageError
from bus.messages import (
    MESSAGE_TYPES,
    N_STATES,
    Command,
    Frame,
    Health,
    MissionEvent,
    ShieldDecision,
    SimTruth,
    StateEstimate,
    Telemetry,
)
from bus.schema import json_schema

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
unit = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
vec8 = st.lists(finite, min_size=N_STATES, max_size=N_STATES)


def _command(seq: int = 3) -> Command:
    return Command(stamp=12.5, seq=seq, surge=0.25, sway=-0.5, heave=0.0, yaw=1.0, source="policy")


def _estimate(**changes: object) -> StateEstimate:
    fields = dict(
        stamp=1.0,
        seq=7,
        mean=np.arange(8.0) * 0.1,
        covariance=np.eye(8) * 0.01,
        lower=np.arange(8.0) * 0.1 - 0.05,
        upper=np.arange(8.0) * 0.1 + 0.05,
        valid=True,
        age_s=0.02,
    )
    fields.update(changes)
    return StateEstimate(**fields)


def examples() -> list[object]:
    """One message of every type (all fields set, optional ones too)."""
    command = _command()
    return [
        Frame(stamp=1.0, seq=0, width=3, height=2, encoding="mono8", data=bytes(range(6))),
        Frame(stamp=1.0, seq=1, width=640, height=480, encoding="jpeg", data=b"\xff\xd8\xff\x00"),
        _estimate(),
        command,
        ShieldDecision(
            stamp=2.0,
            seq=1,
            verdict="veto",
            reason="step 3 may touch the left wall",
            proposed=command,
            sent=Command.neutral(stamp=2.0, seq=4, source="fallback:neutral"),
            fallback="neutral",
            verified=True,
            reach_lower=[[0.0] * 8, [0.1] * 8],
            reach_upper=[[0.5] * 8, [0.6] * 8],
            compute_ms=4.2,
            estimate_seq=7,
            proposal_seq=3,
        ),
        ShieldDecision(
            stamp=2.0,
            seq=2,
            verdict="fail_closed",
            reason="no estimate",
            proposed=None,
            sent=Command.neutral(stamp=2.0, seq=5, source="fallback:neutral"),
            verified=False,
            reach_lower=[],
            reach_upper=[],
            compute_ms=0.0,
        ),
        Telemetry(stamp=3.0, seq=0, connected=True, armed=False, mode="MANUAL"),
        Telemetry(
            stamp=3.0,
            seq=1,
            connected=True,
            armed=True,
            mode="MANUAL",
            roll=0.0,
            pitch=0.01,
            yaw=-1.5,
            depth_m=0.4,
            pose=[-1.0, 0.0, 0.3, 0.1],
            battery_v=15.9,
            sent=command,
            command_age_s=0.05,
            heartbeat_age_s=0.2,
            deadman=False,
        ),
        SimTruth(stamp=4.0, seq=0, state=[0.0] * 8, collided=False, docked=False, sim_time_s=1.5),
        MissionEvent(stamp=5.0, seq=0, event="start", mission_id="m1", initial_state=[0.0] * 8),
        MissionEvent(
            stamp=6.0,
            seq=1,
            event="end",
            mission_id="m1",
            initial_state=[0.0] * 8,
            outcome="docked",
        ),
        Health(stamp=7.0, seq=0, node="shield", status="alarm", detail="x", metrics={"n": 2.0}),
    ]


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_every_message_round_trips_exactly(message: object) -> None:
    payload = encode(message)
    assert decode(payload, type(message)) == message
    assert decode_any(payload) == message


def test_every_message_type_has_an_example_and_every_topic_a_type() -> None:
    assert {type(m).__name__ for m in examples()} == set(MESSAGE_TYPES)
    assert set(keys.TOPIC_TYPE_NAMES.values()) <= set(MESSAGE_TYPES)


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_encoded_form_validates_against_its_json_schema(message: object) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema(type(message))
    jsonschema.validate(json.loads(encode(message)), schema)
    # The schema is strict enough to notice a wrong field.
    broken = json.loads(encode(message))
    broken["stamp"] = "soon"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


@settings(max_examples=60, deadline=None)
@given(mean=vec8, half=st.lists(st.floats(0, 1e6), min_size=8, max_size=8), age=st.floats(0, 1e3))
def test_estimate_round_trip_keeps_every_float_bit_exact(
    mean: list[float], half: list[float], age: float
) -> None:
    lower = [m - h for m, h in zip(mean, half, strict=True)]
    upper = [m + h for m, h in zip(mean, half, strict=True)]
    if not all(math.isfinite(v) for v in lower + upper):
        return
    msg = StateEstimate(
        stamp=age,
        seq=1,
        mean=mean,
        covariance=[mean] * 8,
        lower=lower,
        upper=upper,
        valid=True,
        age_s=age,
    )
    back = decode(encode(msg), StateEstimate)
    assert back.mean == tuple(mean) and back.lower == tuple(lower) and back.upper == tuple(upper)


@settings(max_examples=60, deadline=None)
@given(values=st.lists(unit, min_size=4, max_size=4), seq=st.integers(0, 2**63 - 1))
def test_command_round_trip(values: list[float], seq: int) -> None:
    msg = Command.from_values(np.array(values), stamp=1.0, seq=seq, source="policy")
    assert decode(encode(msg), Command).as_tuple() == tuple(values)


def _reason(payload: bytes, expected: type) -> str:
    with pytest.raises(CodecError) as caught:
        decode(payload, expected)
    return caught.value.reason


def _with(message: object, **changes: object) -> bytes:
    obj = json.loads(encode(message))
    obj.update(changes)
    return json.dumps(obj).encode()


def test_corrupt_payloads_are_refused_as_corrupt() -> None:
    good = encode(_command())
    assert _reason(b"", Command) == "corrupt"
    assert _reason(good[:-5], Command) == "corrupt"
    assert _reason(b"\xff\xfe" + good, Command) == "corrupt"
    assert _reason(b"[1, 2, 3]", Command) == "corrupt"
    frame = examples()[0]
    assert _reason(_with(frame, data="not base64!!"), Frame) == "corrupt"


def test_wrong_type_is_refused() -> None:
    assert _reason(encode(_command()), StateEstimate) == "wrong_type"
    assert _reason(_with(_command(), v=2), Command) == "wrong_type"
    assert _reason(_with(_command(), surge="fast"), Command) == "wrong_type"
    assert _reason(_with(_command(), seq=1.5), Command) == "wrong_type"
    assert _reason(_with(_estimate(), valid=1), StateEstimate) == "wrong_type"
    with pytest.raises(CodecError):
        decode_any(_with(_command(), type="Bogus"))


def test_missing_and_unexpected_fields_are_refused() -> None:
    obj = json.loads(encode(_estimate()))
    del obj["upper"]
    assert _reason(json.dumps(obj).encode(), StateEstimate) == "missing_field"
    assert _reason(_with(_command(), thrust=1.0), Command) == "unexpected_field"


def test_non_finite_numbers_are_refused_everywhere() -> None:
    for constant in ("NaN", "Infinity", "-Infinity"):
        text = encode(_estimate()).decode().replace('"age_s":0.02', f'"age_s":{constant}')
        assert _reason(text.encode(), StateEstimate) == "non_finite"
        text = encode(_estimate()).decode().replace('"mean":[0.0', f'"mean":[{constant}')
        assert _reason(text.encode(), StateEstimate) == "non_finite"
    huge = encode(_command()).decode().replace('"surge":0.25', '"surge":1e999')
    assert _reason(huge.encode(), Command) == "non_finite"
    with pytest.raises(MessageError) as caught:
        _estimate(mean=[float("nan")] + [0.0] * 7)
    assert caught.value.reason == "non_finite" and caught.value.field == "mean[0]"


def test_wrong_array_sizes_are_refused() -> None:
    assert _reason(_with(_estimate(), mean=[0.0] * 7), StateEstimate) == "bad_shape"
    assert _reason(_with(_estimate(), covariance=[[0.0] * 8] * 7), StateEstimate) == "bad_shape"
    assert _reason(_with(_estimate(), covariance=[[0.0] * 7] * 8), StateEstimate) == "bad_shape"
    decision = examples()[4]
    assert _reason(_with(decision, reach_upper=[[1.0] * 8]), ShieldDecision) == "bad_shape"
    frame = examples()[0]
    assert _reason(_with(frame, width=4), Frame) == "bad_shape"


def test_out_of_range_and_bad_choices_are_refused() -> None:
    assert _reason(_with(_command(), yaw=1.0000001), Command) == "bad_value"
    assert _reason(_with(_command(), seq=-1), Command) == "bad_value"
    assert _reason(_with(_estimate(), age_s=-0.1), StateEstimate) == "bad_value"
    assert _reason(_with(_estimate(), lower=[1.0] * 8), StateEstimate) == "bad_value"
    assert _reason(_with(examples()[4], verdict="maybe"), ShieldDecision) == "bad_value"
    start = examples()[9]
    assert _reason(_with(start, outcome="docked"), MissionEvent) == "bad_value"
    end = examples()[10]
    assert _reason(_with(end, outcome=None), MissionEvent) == "bad_value"


def test_nested_command_is_checked_too() -> None:
    obj = json.loads(encode(examples()[4]))
    obj["sent"]["heave"] = 3.0
    assert _reason(json.dumps(obj).encode(), ShieldDecision) == "bad_value"
    obj["sent"] = 5
    assert _reason(json.dumps(obj).encode(), ShieldDecision) == "wrong_type"


def test_messages_are_frozen_and_arrays_are_tuples() -> None:
    msg = _estimate()
    assert isinstance(msg.mean, tuple) and all(type(v) is float for v in msg.mean)
    assert isinstance(msg.covariance[0], tuple)
    with pytest.raises(AttributeError):
        msg.valid = False  # type: ignore[misc]


def test_bus_sizes_match_the_plant_state_definition() -> None:
    state = pytest.importorskip("shield.plant.state")
    assert len(state.STATE_NAMES) == N_STATES
    assert len(state.COMMAND_NAMES) == 4


def test_keys() -> None:
    key = keys.key("rov0", keys.SHIELD_COMMAND)
    assert key == "rov/rov0/shield/command"
    assert keys.topic_of(key) == "shield/command" and keys.vehicle_of(key) == "rov0"
    assert keys.message_type_for_key(keys.health_key("rov0", "policy")) == "Health"
    assert keys.message_type_for_key("rov/rov0/perception/estimate") == "StateEstimate"
    for bad in ("", "a/b", "rov*", " x"):
        with pytest.raises(keys.BadKeyError):
            keys.key(bad, keys.MISSION)
    with pytest.raises(keys.BadKeyError):
        keys.key("rov0", "nonsense/topic")
    with pytest.raises(keys.BadKeyError):
        keys.message_type_for_key("rov/rov0/nonsense")


@settings(max_examples=300, deadline=None)
@given(
    index=st.integers(0, len(examples()) - 1),
    position=st.floats(0, 1),
    replacement=st.binary(min_size=0, max_size=4),
    cut=st.booleans(),
)
def test_mangled_payloads_decode_or_raise_codec_error_only(
    index: int, position: float, replacement: bytes, cut: bool
) -> None:
    message = examples()[index]
    payload = encode(message)
    at = int(position * len(payload))
    mangled = payload[:at] if cut else payload[:at] + replacement + payload[at + 1 :]
    try:
        back = decode(mangled, type(message))
    except CodecError as error:
        assert error.reason in {
            "corrupt",
            "wrong_type",
            "missing_field",
            "unexpected_field",
            "non_finite",
            "bad_shape",
            "bad_value",
        }
    else:
        # Whatever survives the mangling is a fully valid message of the right type.
        assert type(back) is type(message)
        assert decode(encode(back), type(message)) == back
