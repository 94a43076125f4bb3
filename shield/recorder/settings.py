"""Recorder settings (configs/recorder.toml), validated with errors naming file, key and range."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bus.config import ConfigError

__all__ = ["LOOPBACK_HOSTS", "RecorderSettings", "recorder_settings"]

LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


@dataclass(frozen=True)
class RecorderSettings:
    """See configs/recorder.toml for the meaning of each field."""

    directory: str = "logs"
    prefix: str = "rovshield"
    flush_period_s: float = 0.7
    rotate_after_s: float = 600.0
    rotate_after_mb: float = 256.0
    compression: str = "zstd"
    frame_decimation: int = 1
    live_enabled: bool = False
    live_host: str = "127.0.0.1"
    live_port: int = 8765


def _number(table: Mapping[str, Any], key: str, where: str, lo: float, hi: float, default: float):  # noqa: ANN202
    value = table.get(key.split(".")[-1], default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise ConfigError(f"{where}: key {key} = {value!r}; allowed: a number in [{lo}, {hi}]")
    return value


def recorder_settings(
    settings: Mapping[str, Any], where: str = "<recorder config>"
) -> RecorderSettings:
    """RecorderSettings from the parsed recorder TOML (tables [recorder] and [live])."""
    unknown = sorted(set(settings) - {"recorder", "live"})
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {unknown}; allowed: recorder, live")
    rec = settings.get("recorder", {})
    live = settings.get("live", {})
    for name, value, kind in (
        ("recorder.directory", rec.get("directory", "logs"), str),
        ("recorder.prefix", rec.get("prefix", "rovshield"), str),
        ("live.host", live.get("host", "127.0.0.1"), str),
        ("live.enabled", live.get("enabled", False), bool),
    ):
        if not isinstance(value, kind) or (kind is str and not value):
            raise ConfigError(f"{where}: key {name} must be a non-empty {kind.__name__}")
    compression = rec.get("compression", "zstd")
    if compression not in ("zstd", "lz4", "none"):
        raise ConfigError(
            f"{where}: key recorder.compression = {compression!r}; allowed: zstd, lz4, none"
        )
    host = live.get("host", "127.0.0.1")
    if host not in LOOPBACK_HOSTS:
        raise ConfigError(
            f"{where}: key live.host = {host!r}; allowed: {', '.join(LOOPBACK_HOSTS)} "
            "(the live server is loopback only; use an SSH tunnel from another machine)"
        )
    decimation = _number(rec, "recorder.frame_decimation", where, 1, 1000, 1)
    if int(decimation) != decimation:
        raise ConfigError(f"{where}: key recorder.frame_decimation must be an integer")
    return RecorderSettings(
        directory=rec.get("directory", "logs"),
        prefix=rec.get("prefix", "rovshield"),
        flush_period_s=float(_number(rec, "recorder.flush_period_s", where, 0.05, 10.0, 0.7)),
        rotate_after_s=float(_number(rec, "recorder.rotate_after_s", where, 1.0, 86400.0, 600.0)),
        rotate_after_mb=float(_number(rec, "recorder.rotate_after_mb", where, 1.0, 65536.0, 256.0)),
        compression=compression,
        frame_decimation=int(decimation),
        live_enabled=live.get("enabled", False),
        live_host=host,
        live_port=int(_number(live, "live.port", where, 0, 65535, 8765)),
    )
