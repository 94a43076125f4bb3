"""JSON schemas of the bus messages, derived from the dataclass fields (bus.fields).

`json_schema(MessageClass)` describes exactly what `bus.codec.encode` writes (the "type"/"v"
envelope included), so an MCAP channel carrying the raw bus payloads can declare it; Foxglove
reads JSON-schema channels ("jsonschema" schema encoding) for its plots and panels.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

from bus.codec import CODEC_VERSION
from bus.fields import FieldSpec, field_specs

__all__ = ["json_schema", "json_schema_bytes"]

_SCALAR = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}


def _number_row(length: int | None) -> dict[str, Any]:
    row: dict[str, Any] = {"type": "array", "items": {"type": "number"}}
    if length is not None:
        row["minItems"] = row["maxItems"] = length
    return row


def _field_schema(spec: FieldSpec) -> dict[str, Any]:
    schema: dict[str, Any]
    if spec.kind in _SCALAR:
        schema = {"type": _SCALAR[spec.kind]}
        if spec.choices:
            schema["enum"] = list(spec.choices)
        if spec.value_range is not None:
            lo, hi = spec.value_range
            if math.isfinite(lo):
                schema["minimum"] = lo
            if math.isfinite(hi):
                schema["maximum"] = hi
    elif spec.kind == "bytes":
        schema = {"type": "string", "contentEncoding": "base64"}
    elif spec.kind == "vector":
        schema = _number_row(spec.shape[0])
    elif spec.kind == "matrix":
        rows, cols = spec.shape
        schema = {"type": "array", "items": _number_row(cols)}
        if rows is not None:
            schema["minItems"] = schema["maxItems"] = rows
    elif spec.kind == "message":
        schema = _object_schema(spec.message_type)  # type: ignore[arg-type]
    elif spec.kind == "metrics":
        schema = {"type": "object", "additionalProperties": {"type": "number"}}
    else:  # pragma: no cover - field_specs produces only the kinds above
        raise AssertionError(spec.kind)
    if spec.optional:
        schema = {"anyOf": [schema, {"type": "null"}]}
    return schema


def _object_schema(cls: type) -> dict[str, Any]:
    specs = field_specs(cls)
    return {
        "type": "object",
        "title": cls.__name__,
        "properties": {spec.name: _field_schema(spec) for spec in specs},
        "required": [spec.name for spec in specs if not spec.has_default],
        "additionalProperties": False,
    }


@cache
def json_schema(cls: type) -> dict[str, Any]:
    """The JSON schema (draft 2020-12 subset) of a bus message's encoded form."""
    schema = _object_schema(cls)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = f"rovshield.bus.{cls.__name__}"
    schema["properties"] = {
        "type": {"const": cls.__name__},
        "v": {"const": CODEC_VERSION},
        **schema["properties"],
    }
    schema["required"] = ["type", "v", *schema["required"]]
    return schema


@cache
def json_schema_bytes(cls: type) -> bytes:
    """json_schema(cls) serialised (what an MCAP Schema record holds); cached per class."""
    import json

    return json.dumps(json_schema(cls), sort_keys=True).encode("utf-8")
