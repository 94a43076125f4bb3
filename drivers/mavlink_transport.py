"""Byte transports for MAVLink, with pymavlink's connection-string syntax.

Client side (the driver):
    tcp:HOST:PORT      connect to a TCP server (ArduSub SITL, BlueOS's router)
    udpout:HOST:PORT   send to HOST:PORT; this side must send first (it does: heartbeat)
    udpin:HOST:PORT    listen on HOST:PORT, reply to every peer that sent to us
Server side (the stub):
    tcpin:HOST:PORT    listen; any number of clients; reconnects are accepted
    udpin:HOST:PORT    as above
    udpout:HOST:PORT   like ArduSub SITL's udpclient
Serial ports (driver side): /dev/ttyACM0 (115200 baud), /dev/ttyACM0:921600, /dev/ttyACM0,921600
or serial:/dev/ttyACM0:921600 (POSIX termios, drivers/mavlink_serial.py; no pyserial needed).

Every transport gives `recv(timeout_s) -> [(peer, bytes)]`, `send(bytes)` (to every peer),
`close()`. A peer is an opaque hashable; a closed TCP stream raises LinkDownError on the client.
"""

from __future__ import annotations

import contextlib
import errno
import selectors
import socket
import time
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "Endpoint",
    "LinkDownError",
    "Transport",
    "TransportError",
    "open_client",
    "open_server",
    "parse_endpoint",
]

_UDP_MAX = 65535
# A UDP peer that has been silent this long no longer receives our messages.
_UDP_PEER_TIMEOUT_S = 10.0
_SCHEMES = ("tcp", "tcpin", "udpin", "udpout", "udp", "serial")


def _close_quietly(selector: object, sock: socket.socket) -> None:
    """Close a link's selector and socket; closing never fails (the link is going anyway)."""
    with contextlib.suppress(Exception):
        selector.close()  # type: ignore[attr-defined]
    with contextlib.suppress(OSError):
        sock.close()


class TransportError(ValueError):
    """A connection string is malformed or names something we cannot open."""


class LinkDownError(ConnectionError):
    """The byte stream closed (TCP EOF/reset); reopen the transport."""


@dataclass(frozen=True)
class Endpoint:
    scheme: str  # tcp | tcpin | udpin | udpout | serial
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_endpoint(url: str) -> Endpoint:
    """Split a pymavlink-style connection string; raise TransportError saying what is wrong."""
    if not isinstance(url, str) or not url:
        raise TransportError(f"connection string must be a non-empty string, got {url!r}")
    if url.startswith("/dev/") or url.startswith("serial:"):
        return _parse_serial(url)
    if url.upper().startswith("COM"):
        raise TransportError(f"{url!r}: Windows serial ports are not supported")
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in _SCHEMES:
        raise TransportError(
            f"{url!r}: expected SCHEME:HOST:PORT with SCHEME in tcp, tcpin, udpin, udpout"
        )
    scheme, host, port_text = parts
    if scheme == "udp":  # pymavlink's legacy spelling: listen
        scheme = "udpin"
    try:
        port = int(port_text)
    except ValueError as err:
        raise TransportError(f"{url!r}: port {port_text!r} is not an integer") from err
    if not 0 <= port <= 65535:
        raise TransportError(f"{url!r}: port {port} is outside 0..65535")
    if not host:
        raise TransportError(f"{url!r}: empty host")
    return Endpoint(scheme, host, port)


def _parse_serial(url: str) -> Endpoint:
    """/dev/ttyACM0, /dev/ttyACM0:921600, /dev/ttyACM0,921600 or serial:/dev/ttyACM0:921600."""
    from drivers.mavlink_serial import BAUD_RATES

    path = url.removeprefix("serial:")
    baud_text = ""
    for separator in (",", ":"):
        if separator in path:
            path, baud_text = path.rsplit(separator, 1)
            break
    try:
        baud = int(baud_text) if baud_text else 115200
    except ValueError as err:
        raise TransportError(f"{url!r}: baud rate {baud_text!r} is not an integer") from err
    if baud not in BAUD_RATES:
        raise TransportError(f"{url!r}: baud rate {baud} is not one of {BAUD_RATES}")
    if not path.startswith("/dev/"):
        raise TransportError(f"{url!r}: a serial device path starts with /dev/")
    return Endpoint("serial", path, baud)


class Transport(Protocol):
    """A MAVLink byte pipe (see the module docstring for the schemes)."""

    endpoint: Endpoint

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]: ...

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


class _TcpClient:
    def __init__(self, endpoint: Endpoint, connect_timeout_s: float) -> None:
        self.endpoint = endpoint
        try:
            self._sock = socket.create_connection(
                (endpoint.host, endpoint.port), timeout=connect_timeout_s
            )
        except OSError as err:
            raise LinkDownError(f"{endpoint}: cannot connect: {err}") from err
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._sock, selectors.EVENT_READ)

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        if not self._selector.select(max(timeout_s, 0.0)):
            return []
        try:
            data = self._sock.recv(_UDP_MAX)
        except BlockingIOError:
            return []
        except OSError as err:
            raise LinkDownError(f"{self.endpoint}: {err}") from err
        if not data:
            raise LinkDownError(f"{self.endpoint}: closed by the vehicle side")
        return [("tcp", data)]

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendall(data)
        except BlockingIOError:
            pass  # the send buffer is full: drop, MAVLink is loss-tolerant
        except OSError as err:
            raise LinkDownError(f"{self.endpoint}: {err}") from err

    def close(self) -> None:
        _close_quietly(self._selector, self._sock)


class _Udp:
    """udpin (listen, answer peers) or udpout (fixed destination)."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peers: dict[tuple[str, int], float] = {}
        self._destination: tuple[str, int] | None = None
        try:
            if endpoint.scheme == "udpin":
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((endpoint.host, endpoint.port))
            else:
                self._destination = (socket.gethostbyname(endpoint.host), endpoint.port)
        except OSError as err:
            self._sock.close()
            raise TransportError(f"{endpoint}: {err}") from err
        self._sock.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._sock, selectors.EVENT_READ)

    @property
    def local_port(self) -> int:
        return self._sock.getsockname()[1]

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        out: list[tuple[object, bytes]] = []
        if not self._selector.select(max(timeout_s, 0.0)):
            return out
        while True:
            try:
                data, address = self._sock.recvfrom(_UDP_MAX)
            except BlockingIOError:
                return out
            except OSError as err:
                # ECONNREFUSED: an ICMP "port unreachable" for an earlier datagram (no one is
                # listening yet); keep the socket.
                if err.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    return out
                raise LinkDownError(f"{self.endpoint}: {err}") from err
            if self._destination is None:
                self._peers[address] = time.monotonic()
            out.append((address, data))

    def send(self, data: bytes) -> None:
        if self._destination is not None:
            targets = [self._destination]
        else:
            now = time.monotonic()
            targets = [a for a, seen in self._peers.items() if now - seen < _UDP_PEER_TIMEOUT_S]
        for address in targets:
            with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
                try:
                    self._sock.sendto(data, address)
                except OSError as err:
                    if err.errno not in (errno.ECONNREFUSED, errno.ENETUNREACH):
                        raise LinkDownError(f"{self.endpoint}: {err}") from err

    def close(self) -> None:
        _close_quietly(self._selector, self._sock)


class _TcpServer:
    """Listen; accept any number of clients; a client closing is not an error."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((endpoint.host, endpoint.port))
        except OSError as err:
            self._listener.close()
            raise TransportError(f"{endpoint}: {err}") from err
        self._listener.listen(8)
        self._listener.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, data=None)
        self._clients: dict[int, socket.socket] = {}
        self._next_id = 0
        self.closed_peers: list[object] = []  # ids of clients that went away (for parsers)

    @property
    def local_port(self) -> int:
        return self._listener.getsockname()[1]

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        out: list[tuple[object, bytes]] = []
        for key, _ in self._selector.select(max(timeout_s, 0.0)):
            if key.data is None:
                self._accept()
                continue
            client_id = key.data
            try:
                data = key.fileobj.recv(_UDP_MAX)  # type: ignore[union-attr]
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if data:
                out.append((client_id, data))
            else:
                self._drop(client_id)
        return out

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._next_id += 1
        self._clients[self._next_id] = sock
        self._selector.register(sock, selectors.EVENT_READ, data=self._next_id)

    def _drop(self, client_id: int) -> None:
        sock = self._clients.pop(client_id, None)
        if sock is not None:
            with contextlib.suppress(Exception):
                self._selector.unregister(sock)
            with contextlib.suppress(OSError):
                sock.close()
            self.closed_peers.append(client_id)

    def send(self, data: bytes) -> None:
        for client_id, sock in list(self._clients.items()):
            try:
                sock.sendall(data)
            except BlockingIOError:
                pass  # slow reader: drop this frame for it
            except OSError:
                self._drop(client_id)

    def close(self) -> None:
        for client_id in list(self._clients):
            self._drop(client_id)
        with contextlib.suppress(Exception):
            self._selector.close()
        with contextlib.suppress(OSError):
            self._listener.close()


def open_client(url: str, connect_timeout_s: float = 2.0) -> Transport:
    """Open the driver's side of a connection string (tcp, udpout, udpin)."""
    endpoint = parse_endpoint(url)
    if endpoint.scheme == "tcp":
        return _TcpClient(endpoint, connect_timeout_s)
    if endpoint.scheme in ("udpin", "udpout"):
        return _Udp(endpoint)
    if endpoint.scheme == "serial":
        from drivers.mavlink_serial import SerialTransport

        return SerialTransport(endpoint)
    raise TransportError(f"{url!r}: a vehicle client cannot use {endpoint.scheme}:")


def open_server(url: str) -> Transport:
    """Open the vehicle's side of a connection string (tcp/tcpin listen, udpin, udpout)."""
    endpoint = parse_endpoint(url)
    if endpoint.scheme in ("tcp", "tcpin"):  # a vehicle "on tcp:H:P" listens there, like SITL
        return _TcpServer(Endpoint("tcpin", endpoint.host, endpoint.port))
    if endpoint.scheme in ("udpin", "udpout"):
        return _Udp(endpoint)
    raise TransportError(f"{url!r}: the vehicle side listens with tcpin:, udpin: or udpout:")
