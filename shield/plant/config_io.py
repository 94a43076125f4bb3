"""Reading and validating the plant's TOML configs (configs/*.toml).

Every error names the file, the dotted key and the allowed range, so a typo in a config is
found where it was made.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "ConfigReader", "repo_config_path"]

_REPO_ROOT = Path(__file__).resolve().parents[2]


def repo_config_path(name: str) -> Path:
    """Path of configs/<name> in the repository (the default config of a loader)."""
    return _REPO_ROOT / "configs" / name


class ConfigError(ValueError):
    """A config file is missing, unreadable, or has a bad value (message names file and key)."""


class ConfigReader:
    """Typed, range-checked access to one parsed TOML file.

    Usage: `cfg = ConfigReader.open(path); cfg.number("vehicle.mass_kg", lo=0, lo_open=True)`.
    """

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self._data = data

    @classmethod
    def open(cls, path: str | Path) -> ConfigReader:
        path = Path(path)
        try:
            with path.open("rb") as handle:
                data = tomllib.load(handle)
        except FileNotFoundError as err:
            raise ConfigError(f"{path}: config file not found") from err
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: not valid TOML: {err}") from err
        return cls(path, data)

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.path}: key '{key}': {problem}")

    def raw(self, key: str) -> Any:
        node: Any = self._data
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.error(key, "missing")
            node = node[part]
        return node

    def number(
        self,
        key: str,
        lo: float = -math.inf,
        hi: float = math.inf,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        """A finite number in the range lo..hi (open ends where asked)."""
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"must be a number, got {value!r}")
        value = float(value)
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        allowed = f"allowed range {left}{lo}, {hi}{right}"
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}; {allowed}")
        if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
            raise self.error(key, f"{value} is out of range; {allowed}")
        return value

    def numbers(self, key: str, length: int, lo: float = -math.inf, hi: float = math.inf):
        """A list of `length` finite numbers, each in [lo, hi]."""
        value = self.raw(key)
        if not isinstance(value, list) or len(value) != length:
            raise self.error(key, f"must be a list of {length} numbers, got {value!r}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, int | float):
                raise self.error(f"{key}[{i}]", f"must be a number, got {item!r}")
            item = float(item)
            if not math.isfinite(item) or item < lo or item > hi:
                raise self.error(f"{key}[{i}]", f"{item} is out of range; allowed [{lo}, {hi}]")
            out.append(item)
        return tuple(out)

    def integer(self, key: str, lo: int, hi: int) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if value < lo or value > hi:
            raise self.error(key, f"{value} is out of range; allowed [{lo}, {hi}]")
        return value

    def flag(self, key: str) -> bool:
        value = self.raw(key)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def choice(self, key: str, allowed: tuple[str, ...]) -> str:
        value = self.raw(key)
        if value not in allowed:
            raise self.error(key, f"{value!r} is not one of {allowed}")
        return value
