"""Hand a process its secret (its role's zenoh config, keys inline) without a file, an argument, an
environment variable or an inherited descriptor that another process of the same user could read.

The launcher listens on an abstract Unix socket (:class:`Handover`) and registers each child's pid
with its secret as it starts it. The child is given only the socket's name
(``--zenoh-config-from @NAME``). It first makes itself non-dumpable (:func:`harden`: from then on no
process of its user may ptrace it or open its ``/proc/PID/mem``, ``environ`` or ``fd``), refuses to go
on if something already traces it, and only then connects. The launcher reads the connecting
process's pid from the kernel (``SO_PEERCRED``) and sends the secret to that pid alone, once. A
process that connects under any other pid gets nothing and is counted. Before :func:`harden` the
child holds nothing worth reading: the secret does not exist in it yet.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import secrets
import socket
import struct
import sys
import threading

from schemas.errors import FleetError

log = logging.getLogger("transport.handover")
PR_SET_DUMPABLE = 4
HANDOVER_TIMEOUT_S = 120.0
"""How long a child waits for its secret, and a connection for its pid to be registered [s]."""


def harden() -> bool:
    """Make this process non-dumpable (Linux); False where that is not possible."""
    if sys.platform != "linux":
        return False
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_DUMPABLE, 0, 0, 0, 0) == 0
    except OSError:
        return False


def tracer() -> int:
    """The pid tracing this process (0: none)."""
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("TracerPid:"):
                return int(line.split()[1])
    return 0


def _recv_exactly(s: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            break
        buf += chunk
    return bytes(buf)


def _address(name: str) -> str:
    if not name.startswith("@") or len(name) < 2:
        raise FleetError(f"--zenoh-config-from {name!r}: not the name fleet up gives (@NAME)")
    return "\0" + name[1:]


def receive(name: str, timeout_s: float = HANDOVER_TIMEOUT_S) -> str:
    """This process's secret from the launcher's :class:`Handover` at ``name`` (``@...``), after :func:`harden`.

    Raises:
        FleetError: this process is traced, the launcher is not there, or it sent nothing (not registered).
    """
    harden()
    if (pid := tracer()) != 0:
        raise FleetError(f"process {pid} traces this one: its credentials are not asked for")
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        try:
            s.settimeout(timeout_s)
            s.connect(_address(name))
            head = _recv_exactly(s, 4)
            n = struct.unpack("!I", head)[0] if len(head) == 4 else -1
            data = _recv_exactly(s, n) if n >= 0 else b""
        except OSError as exc:
            raise FleetError(f"--zenoh-config-from {name}: no credentials from fleet up ({exc.strerror or exc})") \
                from None
    if n < 0 or len(data) != n:
        raise FleetError(f"--zenoh-config-from {name}: fleet up sent no credentials for this process")
    return data.decode("utf-8")


def _parent_of(pid: int) -> int:
    """``pid``'s parent (0: unknown)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return 0


class Handover:
    """The launcher's side: one listening abstract socket; each registered pid gets its secret, once."""

    def __init__(self) -> None:
        self.name = "@pioneer-fleet-" + secrets.token_hex(12)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(_address(self.name))
        self._sock.listen(64)
        self._secrets: dict[int, bytes] = {}
        self._cond = threading.Condition()
        self._closed = False
        self.refused = 0  # connections from a pid that was not handed a secret (or asked twice)
        self.handed = 0
        threading.Thread(target=self._accept, daemon=True, name="handover").start()

    def register(self, pid: int, secret: str) -> None:
        """``pid`` (a child just started) may fetch ``secret``, once."""
        with self._cond:
            self._secrets[pid] = secret.encode("utf-8")
            self._cond.notify_all()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return  # closed
            threading.Thread(target=self._serve, args=(conn,), daemon=True, name="handover-conn").start()

    def _serve(self, conn: socket.socket) -> None:
        with conn, contextlib.suppress(OSError):
            pid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))[0]
            with self._cond:  # a child of ours may ask before its pid is registered: a moment's wait
                mine = _parent_of(pid) == os.getpid()
                self._cond.wait_for(lambda: pid in self._secrets or self._closed or not mine,
                                    timeout=HANDOVER_TIMEOUT_S)
                secret = self._secrets.pop(pid, None)
                if secret is None:
                    self.refused += 1
                else:
                    self.handed += 1
            if secret is None:
                log.warning("handover: process %d asked for credentials it was not given", pid)
                return
            conn.sendall(struct.pack("!I", len(secret)) + secret)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._secrets.clear()
            self._cond.notify_all()
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
