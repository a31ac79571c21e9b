"""Byte transports to one robot: TCP socket, raw file descriptors (pty, pipes) and serial (pyserial).

Every transport has the same three calls; ``read`` returns b"" on timeout and every failure is an
ArcosError, so the link and the bridge above never see OSError or serial.SerialException.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
from typing import Protocol

from arcos.address import RobotAddress
from arcos.packet import ArcosError


class Transport(Protocol):
    """A byte stream to one robot. ``read`` returns b"" on timeout; errors raise ArcosError."""

    def read(self, timeout: float) -> bytes: ...  # raises ArcosError once the link is closed
    def write(self, data: bytes) -> None: ...  # all of data, ArcosError on a broken link
    def close(self) -> None: ...  # idempotent


class SocketTransport:
    """Transport over a connected stream socket (TCP or a socketpair end)."""

    concurrent_write = True
    """``write`` may run in another thread while a ``read`` waits, and it returns once the bytes are buffered
    (arcos/links.py then sends a command from the coordinator's thread at once)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._closed = False

    @classmethod
    def tcp(cls, host: str, port: int, connect_timeout: float = 2.0) -> SocketTransport:
        """Connect to ``host:port`` (MobileSim, a serial-to-TCP bridge or ArcosServer)."""
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout)
        except OSError as exc:
            raise ArcosError(f"cannot connect to {host}:{port}: {exc}") from None
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            sock.close()
            raise ArcosError(f"cannot configure {host}:{port}: {exc}") from None
        return cls(sock)

    def read(self, timeout: float) -> bytes:
        if self._closed:
            raise ArcosError("link closed")
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
            if not ready:
                return b""
            data = self.sock.recv(4096)
        except OSError as exc:
            raise ArcosError(f"link read failed: {exc}") from None
        if not data:
            raise ArcosError("link closed by peer")
        return data

    def write(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise ArcosError(f"link write failed: {exc}") from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.sock.close()


class FdTransport:
    """Transport over raw file descriptors (a pty master, a pipe pair); closes them if ``owns``."""

    concurrent_write = True
    """As :attr:`SocketTransport.concurrent_write`."""

    def __init__(self, read_fd: int, write_fd: int, owns: bool = True) -> None:
        self.read_fd, self.write_fd, self.owns = read_fd, write_fd, owns
        self._closed = False

    def read(self, timeout: float) -> bytes:
        if self._closed:
            raise ArcosError("link closed")
        try:
            ready, _, _ = select.select([self.read_fd], [], [], max(0.0, timeout))
            data = os.read(self.read_fd, 4096) if ready else None
        except OSError as exc:  # EIO on a pty master once the slave is closed
            raise ArcosError(f"link read failed: {exc}") from None
        if data is None:
            return b""
        if not data:
            raise ArcosError("link closed by peer")
        return data

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        try:
            while view:
                view = view[os.write(self.write_fd, view) :]
        except OSError as exc:
            raise ArcosError(f"link write failed: {exc}") from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.owns:
                for fd in {self.read_fd, self.write_fd}:
                    with contextlib.suppress(OSError):  # already closed elsewhere: still close the other
                        os.close(fd)


class SerialTransport:
    """Transport over a serial port via pyserial (a device path or any ``serial_for_url`` URL)."""

    concurrent_write = False
    """``write`` waits for the line (``flush``: about 15 ms for a VEL and an RVEL at 9600 baud) and ``read``
    reconfigures the port's timeout: only the link's worker thread uses it."""

    def __init__(self, url: str, baudrate: int = 9600) -> None:
        import serial  # pyserial; imported lazily so TCP-only users need not install it

        self._errors: tuple[type[BaseException], ...] = (serial.SerialException, OSError)
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0)
        except self._errors as exc:
            raise ArcosError(f"cannot open serial port {url}: {exc}") from None

    def read(self, timeout: float) -> bytes:
        try:
            self.port.timeout = max(0.0, timeout)
            first = self.port.read(1)
            if not first:
                return b""
            self.port.timeout = 0
            return first + self.port.read(self.port.in_waiting or 0)
        except self._errors as exc:
            raise ArcosError(f"serial read failed: {exc}") from None

    def write(self, data: bytes) -> None:
        try:
            self.port.write(data)
            self.port.flush()
        except self._errors as exc:
            raise ArcosError(f"serial write failed: {exc}") from None

    def close(self) -> None:
        with contextlib.suppress(*self._errors):  # a port whose device vanished may fail to close
            self.port.close()


def open_transport(address: RobotAddress, connect_timeout_s: float = 2.0) -> Transport:
    """Open the transport a parsed ``--robot`` address names (TCP or serial).

    Raises:
        ArcosError: the host does not answer or the serial device cannot be opened.
    """
    if address.scheme == "tcp":
        return SocketTransport.tcp(address.host, address.port, connect_timeout_s)
    return SerialTransport(address.path, address.baud)
