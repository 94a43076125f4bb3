"""TOML reading for the perception settings: typed, range-checked access to one table.

Every error names the file, the dotted key and the allowed range (perception.config).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Table", "read_toml"]


class ConfigError(ValueError):
    """A configuration file is missing, unreadable or has a value out of range."""


def read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError as error:
        raise ConfigError(f"{path}: file not found") from error
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from error


class Table:
    """Typed, range-checked access to one TOML table; errors say file and dotted key."""

    def __init__(self, path: Path, data: dict[str, Any], name: str) -> None:
        self.path = path
        self.name = name
        value: Any = data
        for part in name.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: missing table [{name}]")
        self.data = value

    def _where(self, key: str) -> str:
        return f"{self.path}: {self.name}.{key}"

    def _raw(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is None:
            raise ConfigError(f"{self._where(key)} is missing")
        return default

    def number(
        self, key: str, lo: float, hi: float, default: float | None = None, open_lo: bool = False
    ) -> float:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self._where(key)} must be a number, got {value!r}")
        value = float(value)
        low_ok = value > lo if open_lo else value >= lo
        if not (math.isfinite(value) and low_ok and value <= hi):
            bracket = "(" if open_lo else "["
            raise ConfigError(f"{self._where(key)} = {value} is outside {bracket}{lo}, {hi}]")
        return value

    def integer(self, key: str, lo: int, hi: int, default: int | None = None) -> int:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ConfigError(f"{self._where(key)} = {value!r} must be an integer in [{lo}, {hi}]")
        return value

    def vector(
        self, key: str, length: int, lo: float, hi: float, default: Any = None
    ) -> tuple[float, ...]:
        value = self._raw(key, default)
        if not isinstance(value, list | tuple) or len(value) != length:
            raise ConfigError(f"{self._where(key)} must be a list of {length} numbers")
        out = []
        for item in value:
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise ConfigError(f"{self._where(key)} must hold numbers, got {item!r}")
            if not (math.isfinite(item) and lo <= item <= hi):
                raise ConfigError(f"{self._where(key)} element {item} is outside [{lo}, {hi}]")
            out.append(float(item))
        return tuple(out)

    def range_pair(self, key: str, lo: float, hi: float) -> tuple[float, float]:
        pair = self.vector(key, 2, lo, hi)
        if pair[0] > pair[1]:
            raise ConfigError(f"{self._where(key)} must be [low, high] with low <= high")
        return pair[0], pair[1]

    def choice(self, key: str, allowed: tuple[str, ...], default: str | None = None) -> str:
        value = self._raw(key, default)
        if value not in allowed:
            raise ConfigError(f"{self._where(key)} = {value!r} must be one of {allowed}")
        return value

    def text(self, key: str, default: str | None = None) -> str:
        value = self._raw(key, default)
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{self._where(key)} must be a non-empty string")
        return value
