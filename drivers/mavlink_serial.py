"""A serial-port MAVLink transport without pyserial: POSIX termios, raw 8N1, no flow control.

For an autopilot on USB or a UART (e.g. /dev/ttyACM0 at 115200) when no MAVLink router runs
on the companion computer. Same interface as drivers/mavlink_transport.py's transports.
"""

from __future__ import annotations

import contextlib
import errno
import os
import selectors

__all__ = ["BAUD_RATES", "SerialTransport"]

BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000)


class SerialTransport:
    """Raw byte pipe over a tty; a vanished device (unplugged USB) raises LinkDownError."""

    def __init__(self, endpoint) -> None:  # endpoint: drivers.mavlink_transport.Endpoint
        import termios

        from drivers.mavlink_transport import LinkDownError, TransportError

        self.endpoint = endpoint
        self._link_down = LinkDownError
        speed = getattr(termios, f"B{endpoint.port}", None)
        if speed is None:
            raise TransportError(f"{endpoint}: baud {endpoint.port} not supported here")
        try:
            self._fd = os.open(endpoint.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as err:
            raise LinkDownError(f"{endpoint}: cannot open {endpoint.host}: {err.strerror}") from err
        try:
            attrs = termios.tcgetattr(self._fd)
            # Raw mode: no echo, no line editing, no CR/LF translation, 8 data bits.
            attrs[0] = 0  # iflag
            attrs[1] = 0  # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # cflag
            attrs[3] = 0  # lflag
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        except termios.error as err:
            os.close(self._fd)
            raise TransportError(
                f"{endpoint}: {endpoint.host} is not a serial port: {err}"
            ) from err
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._fd, selectors.EVENT_READ)

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        if not self._selector.select(max(timeout_s, 0.0)):
            return []
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return []
        except OSError as err:
            raise self._link_down(f"{self.endpoint}: {err.strerror}") from err
        if not data:
            raise self._link_down(f"{self.endpoint}: device closed")
        return [("serial", data)]

    def send(self, data: bytes) -> None:
        try:
            os.write(self._fd, data)
        except BlockingIOError:
            pass  # output buffer full: drop the frame
        except OSError as err:
            if err.errno == errno.EAGAIN:
                return
            raise self._link_down(f"{self.endpoint}: {err.strerror}") from err

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._selector.close()
        with contextlib.suppress(OSError):
            os.close(self._fd)
