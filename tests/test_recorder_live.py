"""The optional live Foxglove server: loopback only, and it advertises the recorded channels."""

from __future__ import annotations

import base64
import json
import os
import socket
import time

import pytest

from bus.codec import encode
from bus.messages import Command
from shield.recorder.live import LiveServer
from shield.recorder.scene import CAGE_TOPIC, cage_scene, load_cage_walls


def _text_frames(data: bytes) -> list[dict]:
    """JSON text frames of an unmasked server-to-client WebSocket byte stream."""
    frames, i = [], 0
    while i + 2 <= len(data):
        opcode, length = data[i] & 0x0F, data[i + 1] & 0x7F
        i += 2
        if length == 126:
            length, i = int.from_bytes(data[i : i + 2], "big"), i + 2
        elif length == 127:
            length, i = int.from_bytes(data[i : i + 8], "big"), i + 8
        if i + length > len(data):
            break
        if opcode == 1:
            frames.append(json.loads(data[i : i + length]))
        i += length
    return frames


@pytest.mark.integration
def test_live_server_advertises_scene_and_json_channels_on_loopback() -> None:
    server = LiveServer("127.0.0.1", 0)
    try:
        now = time.time_ns()
        server.log_scene(CAGE_TOPIC, cage_scene(load_cage_walls(), now), now)
        payload = encode(Command.neutral(stamp=1.0, seq=0, source="policy"))
        server.log_json("rov/rov0/policy/proposal", "rovshield.bus.Command", Command, payload, now)
        with socket.create_connection(("127.0.0.1", server.port), timeout=3) as conn:
            key = base64.b64encode(os.urandom(16)).decode()
            conn.sendall(
                (
                    f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nUpgrade: websocket\r\n"
                    f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                    "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
                ).encode()
            )
            data = b""
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline and b'"advertise"' not in data:
                data += conn.recv(65536)
        head, _, body = data.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 101")
        frames = _text_frames(body)
        assert frames[0]["op"] == "serverInfo"
        channels = {c["topic"]: c for f in frames if f["op"] == "advertise" for c in f["channels"]}
        assert channels[CAGE_TOPIC]["schemaName"] == "foxglove.SceneUpdate"
        proposal = channels["rov/rov0/policy/proposal"]
        assert proposal["encoding"] == "json" and proposal["schemaEncoding"] == "jsonschema"
    finally:
        server.close()


def test_live_server_refuses_non_loopback_hosts() -> None:
    for host in ("0.0.0.0", "192.168.2.2", "::"):
        with pytest.raises(ValueError, match="not loopback"):
            LiveServer(host, 0)
