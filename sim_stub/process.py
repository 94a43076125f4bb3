"""Run the stub as a separate process (for integration tests and demos).

    with StubProcess.start(transport="tcp", speedup=5.0) as stub:
        driver = make_driver(DriverSettings(connection=stub.client_url))
        ...
        stub.status()   # the stub's status JSON (truth state, counters, events)

The stub listens on a free loopback port; `client_url` is what a driver connects to.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["StubProcess", "free_port"]

_REPO_ROOT = Path(__file__).resolve().parents[1]


def free_port(kind: str = "tcp") -> int:
    """A port on 127.0.0.1 that was free a moment ago (bind to port 0, read it, close)."""
    sock_type = socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, sock_type) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class StubProcess:
    """A `python -m sim_stub` child process on a loopback port."""

    def __init__(
        self, process: subprocess.Popen, server_url: str, client_url: str, status_path: Path
    ):
        self.process = process
        self.server_url = server_url
        self.client_url = client_url
        self.status_path = status_path

    @classmethod
    def start(
        cls,
        transport: str = "tcp",
        speedup: float = 1.0,
        port: int | None = None,
        extra_args: tuple[str, ...] = (),
        ready_timeout_s: float = 20.0,
    ) -> StubProcess:
        """transport: "tcp" (stub tcpin, client tcp), "udp" (stub udpin, client udpout) or
        "udpout" (stub udpout to a client listening with udpin)."""
        port = port if port is not None else free_port("tcp" if transport == "tcp" else "udp")
        if transport == "tcp":
            server, client = f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"
        elif transport == "udp":
            server, client = f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"
        elif transport == "udpout":
            server, client = f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
        else:
            raise ValueError(f"transport must be tcp, udp or udpout, got {transport!r}")
        status_dir = Path(tempfile.mkdtemp(prefix="rovshield-stub-"))
        status_path = status_dir / "status.json"
        command = [
            sys.executable,
            "-m",
            "sim_stub",
            "--mavlink",
            server,
            "--speedup",
            str(speedup),
            "--status-file",
            str(status_path),
            *extra_args,
        ]
        env = dict(os.environ, PYTHONPATH=str(_REPO_ROOT))
        log_path = status_dir / "stderr.log"
        with log_path.open("w") as log:
            process = subprocess.Popen(
                command, cwd=_REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log
            )
        stub = cls(process, server, client, status_path)
        deadline = time.monotonic() + ready_timeout_s
        while not status_path.exists():
            if process.poll() is not None:
                raise RuntimeError(f"stub exited early: {log_path.read_text()}")
            if time.monotonic() > deadline:
                stub.stop()
                raise RuntimeError(f"stub not ready after {ready_timeout_s} s")
            time.sleep(0.05)
        return stub

    def status(self) -> dict[str, Any]:
        """The latest status the stub wrote (every 0.1 s wall)."""
        for _ in range(20):
            with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
                return json.loads(self.status_path.read_text())
            time.sleep(0.02)
        raise RuntimeError(f"cannot read stub status {self.status_path}")

    def wait_for(
        self, predicate: Callable[[dict[str, Any]], Any], timeout_s: float, what: str = "condition"
    ) -> dict[str, Any]:
        """Poll status() until predicate(status) is true; return that status."""
        deadline = time.monotonic() + timeout_s
        status = self.status()
        while not predicate(status):
            if time.monotonic() > deadline:
                raise TimeoutError(f"stub: {what} not reached in {timeout_s} s; last: {status}")
            time.sleep(0.05)
            status = self.status()
        return status

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return int(self.process.returncode)

    def __enter__(self) -> StubProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
