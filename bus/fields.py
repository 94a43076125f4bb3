"""Field descriptions and checks shared by the messages, the codec and the JSON schemas.

Every message is a frozen dataclass whose fields are described by their type annotation plus
optional metadata made by the helpers here (`vector(8)`, `matrix(None, 8)`, `choice(...)`,
`bounded(lo, hi)`). `check_message(msg)` runs in each message's `__post_init__`: it normalises
sequences (lists, numpy arrays) into tuples of Python floats and refuses non-finite numbers,
wrong shapes, wrong types and values outside their choices or range, raising `MessageError`
with a `reason` code and the field's name. So an invalid message cannot be built, on either
side of the bus, and the codec has one place that decides what "valid" means.

Reason codes (also used by `bus.codec.CodecError`):
    "wrong_type"  a value of the wrong kind (e.g. a string where a float belongs)
    "non_finite"  NaN or +-inf anywhere
    "bad_shape"   an array of the wrong length / shape
    "bad_value"   outside the allowed choices or range
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from collections.abc import Mapping, Sequence
from functools import cache
from typing import Any

__all__ = [
    "FieldSpec",
    "MessageError",
    "bounded",
    "check_message",
    "choice",
    "field_specs",
    "matrix",
    "vector",
]


class MessageError(ValueError):
    """A message field is invalid. `reason` is a code (see module docstring), `field` its name."""

    def __init__(self, reason: str, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail} ({reason})")
        self.reason = reason
        self.field = field
        self.detail = detail


def vector(length: int | None, **kwargs: Any) -> Any:
    """Field metadata: a tuple of `length` finite floats (None = any length)."""
    return dataclasses.field(metadata={"shape": (length,)}, **kwargs)


def matrix(rows: int | None, cols: int, **kwargs: Any) -> Any:
    """Field metadata: a tuple of `rows` tuples of `cols` finite floats (None rows = any)."""
    return dataclasses.field(metadata={"shape": (rows, cols)}, **kwargs)


def choice(*values: str, **kwargs: Any) -> Any:
    """Field metadata: a string (or None if the annotation allows it) among `values`."""
    return dataclasses.field(metadata={"choices": tuple(values)}, **kwargs)


def bounded(lo: float, hi: float, **kwargs: Any) -> Any:
    """Field metadata: a finite number in [lo, hi]."""
    return dataclasses.field(metadata={"range": (lo, hi)}, **kwargs)


@dataclasses.dataclass(frozen=True)
class FieldSpec:
    """What one field holds. kind: float|int|bool|str|bytes|vector|matrix|message|metrics."""

    name: str
    kind: str
    optional: bool = False
    shape: tuple[int | None, ...] = ()
    choices: tuple[str, ...] = ()
    value_range: tuple[float, float] | None = None
    message_type: type | None = None
    has_default: bool = False


_SCALAR_KINDS = {float: "float", int: "int", bool: "bool", str: "str", bytes: "bytes"}


def _kind_of(annotation: Any, meta: Mapping[str, Any]) -> tuple[str, bool, type | None]:
    """(kind, optional, nested message type) from a resolved type annotation."""
    optional = False
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        optional = len(args) < len(typing.get_args(annotation))
        if len(args) != 1:
            raise TypeError(f"unsupported union annotation {annotation!r}")
        annotation = args[0]
        origin = typing.get_origin(annotation)
    if annotation in _SCALAR_KINDS:
        return _SCALAR_KINDS[annotation], optional, None
    if origin is tuple:
        return ("matrix" if len(meta.get("shape", ())) == 2 else "vector"), optional, None
    if origin is dict:
        return "metrics", optional, None
    if dataclasses.is_dataclass(annotation):
        return "message", optional, annotation
    raise TypeError(f"unsupported field annotation {annotation!r}")


@cache
def field_specs(cls: type) -> tuple[FieldSpec, ...]:
    """The FieldSpecs of a message dataclass, in declaration order (cached per class)."""
    hints = typing.get_type_hints(cls)
    specs = []
    for f in dataclasses.fields(cls):
        kind, optional, nested = _kind_of(hints[f.name], f.metadata)
        shape = tuple(f.metadata.get("shape", ()))
        if kind in ("vector", "matrix") and not shape:
            raise TypeError(f"{cls.__name__}.{f.name}: tuple fields need vector()/matrix()")
        has_default = (
            f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        )
        specs.append(
            FieldSpec(
                name=f.name,
                kind=kind,
                optional=optional,
                shape=shape,
                choices=tuple(f.metadata.get("choices", ())),
                value_range=f.metadata.get("range"),
                message_type=nested,
                has_default=has_default,
            )
        )
    return tuple(specs)


def _finite_float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise MessageError("wrong_type", name, f"expected a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise MessageError("non_finite", name, f"non-finite number {number!r}")
    return number


def _float_row(value: Any, length: int | None, name: str) -> tuple[float, ...]:
    if not _is_sequence(value):
        raise MessageError("wrong_type", name, f"expected a sequence, got {type(value).__name__}")
    row = tuple(_finite_float(v, f"{name}[{i}]") for i, v in enumerate(_as_list(value)))
    if length is not None and len(row) != length:
        raise MessageError("bad_shape", name, f"expected {length} values, got {len(row)}")
    return row


def _as_list(value: Any) -> list[Any]:
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        value = tolist()
        if not isinstance(value, list):
            raise MessageError("bad_shape", "value", "expected an array, got a scalar")
    return list(value)


def _is_sequence(value: Any) -> bool:
    return (isinstance(value, Sequence) and not isinstance(value, (str, bytes))) or hasattr(
        value, "tolist"
    )


def _check_value(spec: FieldSpec, value: Any, name: str) -> Any:
    kind = spec.kind
    if kind == "float":
        number = _finite_float(value, name)
        if spec.value_range is not None and not (
            spec.value_range[0] <= number <= spec.value_range[1]
        ):
            lo, hi = spec.value_range
            raise MessageError("bad_value", name, f"{number} outside [{lo}, {hi}]")
        return number
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise MessageError("wrong_type", name, f"expected an int, got {type(value).__name__}")
        if spec.value_range is not None and not (
            spec.value_range[0] <= value <= spec.value_range[1]
        ):
            lo, hi = spec.value_range
            raise MessageError("bad_value", name, f"{value} outside [{lo}, {hi}]")
        return int(value)
    if kind == "bool":
        if not isinstance(value, bool) and type(value).__name__ != "bool_":
            raise MessageError("wrong_type", name, f"expected a bool, got {type(value).__name__}")
        return bool(value)
    if kind == "str":
        if not isinstance(value, str):
            raise MessageError("wrong_type", name, f"expected a string, got {type(value).__name__}")
        if spec.choices and value not in spec.choices:
            raise MessageError("bad_value", name, f"{value!r} not one of {list(spec.choices)}")
        return value
    if kind == "bytes":
        if isinstance(value, (bytearray, memoryview)):
            return bytes(value)
        if not isinstance(value, bytes):
            raise MessageError("wrong_type", name, f"expected bytes, got {type(value).__name__}")
        return value
    if kind == "vector":
        if not _is_sequence(value):
            raise MessageError("wrong_type", name, f"expected a list, got {type(value).__name__}")
        return _float_row(value, spec.shape[0], name)
    if kind == "matrix":
        if not _is_sequence(value):
            raise MessageError("wrong_type", name, f"expected a list, got {type(value).__name__}")
        rows = _as_list(value)
        n_rows, n_cols = spec.shape
        if n_rows is not None and len(rows) != n_rows:
            raise MessageError("bad_shape", name, f"expected {n_rows} rows, got {len(rows)}")
        out = []
        for i, row in enumerate(rows):
            if not _is_sequence(row):
                raise MessageError("wrong_type", f"{name}[{i}]", "expected a list (a row)")
            out.append(_float_row(row, n_cols, f"{name}[{i}]"))
        return tuple(out)
    if kind == "message":
        if not isinstance(value, spec.message_type):  # type: ignore[arg-type]
            expected = spec.message_type.__name__  # type: ignore[union-attr]
            raise MessageError("wrong_type", name, f"expected {expected}")
        return value
    if kind == "metrics":
        if not isinstance(value, Mapping):
            raise MessageError("wrong_type", name, "expected a mapping of name -> number")
        metrics = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise MessageError("wrong_type", name, f"metric name {k!r} is not a string")
            metrics[k] = _finite_float(v, f"{name}[{k!r}]")
        return metrics
    raise AssertionError(f"unknown kind {kind}")  # field_specs only produces the kinds above


def check_message(msg: Any) -> None:
    """Validate and normalise a frozen message dataclass in place (call from __post_init__)."""
    for spec in field_specs(type(msg)):
        value = getattr(msg, spec.name)
        if value is None:
            if spec.optional:
                continue
            raise MessageError("wrong_type", spec.name, "must not be None")
        checked = _check_value(spec, value, spec.name)
        if checked is not value:
            object.__setattr__(msg, spec.name, checked)
