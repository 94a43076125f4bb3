"""The one codec of the rovshield bus: every message is one UTF-8 JSON object.

Wire format (version 1):
    {"type": "<class name>", "v": 1, "<field>": <value>, ...}
    floats      JSON numbers (never NaN/Infinity: refused on both sides)
    vectors     JSON arrays; matrices arrays of arrays
    bytes       base64 strings (Frame.data: raw pixels or the JPEG file), standard alphabet
    Command     nested objects without the "type"/"v" envelope
A frame of 640x480 mono8 is ~410 kB of JSON; use encoding "jpeg" for colour or bigger frames.

`decode(payload, expected_type)` refuses, with `CodecError.reason`:
    "corrupt"          not UTF-8, not JSON, not an object, bad base64
    "wrong_type"       a different message type than expected, or a field of the wrong kind
    "missing_field"    a required field is absent
    "unexpected_field" a field the message type does not have (a sender from another version)
    "non_finite"       NaN / Infinity anywhere (JSON extensions refused too)
    "bad_shape"        arrays of the wrong size
    "bad_value"        out of range / not one of the allowed choices
"""

from __future__ import annotations

import base64
import binascii
import json
from typing import Any, TypeVar

from bus.fields import FieldSpec, MessageError, field_specs
from bus.messages import MESSAGE_TYPES

__all__ = ["CODEC_VERSION", "CodecError", "decode", "decode_any", "encode", "to_jsonable"]

CODEC_VERSION = 1
T = TypeVar("T")


class CodecError(ValueError):
    """A payload could not be decoded (or a message encoded). `reason`: a code, see module."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _field_to_json(spec: FieldSpec, value: Any) -> Any:
    if value is None:
        return None
    if spec.kind == "bytes":
        return base64.b64encode(value).decode("ascii")
    if spec.kind == "vector":
        return list(value)
    if spec.kind == "matrix":
        return [list(row) for row in value]
    if spec.kind == "message":
        return _fields_to_json(value)
    if spec.kind == "metrics":
        return dict(value)
    return value


def _fields_to_json(msg: Any) -> dict[str, Any]:
    return {
        spec.name: _field_to_json(spec, getattr(msg, spec.name)) for spec in field_specs(type(msg))
    }


def to_jsonable(msg: Any) -> dict[str, Any]:
    """The message as a JSON-ready dict with the type envelope (what `encode` serialises)."""
    if type(msg).__name__ not in MESSAGE_TYPES or MESSAGE_TYPES[type(msg).__name__] is not type(
        msg
    ):
        raise CodecError("wrong_type", f"{type(msg).__name__} is not a bus message")
    return {"type": type(msg).__name__, "v": CODEC_VERSION, **_fields_to_json(msg)}


def encode(msg: Any) -> bytes:
    """UTF-8 JSON bytes of a message (CodecError if it holds non-finite numbers)."""
    try:
        text = json.dumps(to_jsonable(msg), allow_nan=False, separators=(",", ":"))
    except ValueError as error:  # a float field that check_message did not see (never, but)
        raise CodecError("non_finite", f"{type(msg).__name__}: {error}") from None
    return text.encode("utf-8")


def _refuse_constant(name: str) -> Any:
    raise CodecError("non_finite", f"JSON constant {name} is not allowed")


def _field_from_json(spec: FieldSpec, value: Any, where: str) -> Any:
    if value is None:
        return None  # the message's own check refuses None where it is not optional
    if spec.kind == "bytes":
        if not isinstance(value, str):
            raise CodecError("wrong_type", f"{where}: expected a base64 string")
        try:
            return base64.b64decode(value.encode("ascii"), validate=True)
        except (binascii.Error, UnicodeEncodeError) as error:
            raise CodecError("corrupt", f"{where}: bad base64 ({error})") from None
    if spec.kind == "message":
        if not isinstance(value, dict):
            raise CodecError("wrong_type", f"{where}: expected an object")
        return _build(spec.message_type, value, where)  # type: ignore[arg-type]
    if spec.kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _build(cls: type[T], obj: dict[str, Any], where: str) -> T:
    specs = field_specs(cls)
    names = {spec.name for spec in specs}
    unexpected = sorted(set(obj) - names)
    if unexpected:
        raise CodecError("unexpected_field", f"{where}: unknown field(s) {unexpected}")
    kwargs = {}
    for spec in specs:
        if spec.name not in obj:
            if spec.has_default:
                continue
            raise CodecError("missing_field", f"{where}.{spec.name} is missing")
        kwargs[spec.name] = _field_from_json(spec, obj[spec.name], f"{where}.{spec.name}")
    try:
        return cls(**kwargs)
    except MessageError as error:
        raise CodecError(error.reason, f"{where}.{error}") from None


def _parse(payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    try:
        text = bytes(payload).decode("utf-8")
        obj = json.loads(text, parse_constant=_refuse_constant)
    except UnicodeDecodeError as error:
        raise CodecError("corrupt", f"not UTF-8 ({error})") from None
    except json.JSONDecodeError as error:
        raise CodecError("corrupt", f"not JSON ({error})") from None
    except RecursionError:
        raise CodecError("corrupt", "JSON nested too deeply") from None
    if not isinstance(obj, dict):
        raise CodecError("corrupt", f"expected a JSON object, got {type(obj).__name__}")
    if obj.get("v") != CODEC_VERSION:
        raise CodecError("wrong_type", f"codec version {obj.get('v')!r}, expected {CODEC_VERSION}")
    return obj


def decode(payload: bytes | bytearray | memoryview, expected_type: type[T]) -> T:
    """Decode a payload that must hold an `expected_type` message (CodecError otherwise)."""
    obj = _parse(payload)
    name = obj.pop("type", None)
    if name != expected_type.__name__:
        raise CodecError("wrong_type", f"got type {name!r}, expected {expected_type.__name__!r}")
    obj.pop("v")
    return _build(expected_type, obj, expected_type.__name__)


def decode_any(payload: bytes | bytearray | memoryview) -> Any:
    """Decode a payload of any bus message type (the recorder uses it)."""
    obj = _parse(payload)
    name = obj.pop("type", None)
    cls = MESSAGE_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise CodecError("wrong_type", f"unknown message type {name!r}")
    obj.pop("v")
    return _build(cls, obj, cls.__name__)
