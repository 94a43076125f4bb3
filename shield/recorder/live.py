"""Optional live view: a Foxglove WebSocket server on loopback with the recorded channels.

Only 127.0.0.1 / ::1 / localhost are accepted (RecorderSettings checks it; this class checks
again): the server has no authentication, so it must not listen on the tether. An operator
reaches it through an SSH tunnel (ssh -L 8765:127.0.0.1:8765 companion).
"""

from __future__ import annotations

import threading
from typing import Any

from shield.recorder.settings import LOOPBACK_HOSTS

__all__ = ["LiveServer"]


class LiveServer:
    """foxglove-sdk WebSocket server in its own context, one channel per recorded topic."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "rovshield") -> None:
        if host not in LOOPBACK_HOSTS:
            raise ValueError(f"live server host {host!r} is not loopback ({LOOPBACK_HOSTS})")
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self._server.port)

    def log_json(
        self, topic: str, schema_name: str, message_type: type, payload: bytes, wall_ns: int
    ) -> None:
        from bus.schema import json_schema_bytes

        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                schema = self._foxglove.Schema(
                    name=schema_name, encoding="jsonschema", data=json_schema_bytes(message_type)
                )
                channel = self._foxglove.Channel(
                    topic, schema=schema, message_encoding="json", context=self._context
                )
                self._channels[topic] = channel
        channel.log(payload, log_time=wall_ns)

    def log_scene(self, topic: str, scene: Any, wall_ns: int) -> None:
        from foxglove.channels import SceneUpdateChannel

        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                channel = SceneUpdateChannel(topic, context=self._context)
                self._channels[topic] = channel
        channel.log(scene, log_time=wall_ns)

    def close(self) -> None:
        self._server.stop()
