"""The world's output on its way to ``logs/world.log``: zenoh's lines about refused connections counted.

A fleet that authenticates its processes (``fleet up``'s per-run credentials, or ``--secure DIR``)
turns an outsider away in zenoh's TLS handshake or its authentication step, below anything the
fleet's own code sees. Zenoh says so only in its log. So ``fleet up`` starts the world with a zenoh
log filter (:data:`ZENOH_FILTER`, through ``RUST_LOG``) that reports exactly those two places, reads
the world's output through a pipe, and counts each refusal. The count goes into ``summary.json``
(``connections``); a flood of refused attempts writes the first few lines, then at most one line a
second saying how many more it did not write (so whoever hammers the port cannot fill the disk).
Every other line goes to the log as it came.

Wall-clock time here bounds logging only; nothing recorded or simulated depends on it.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from typing import IO

TLS_TARGET = "zenoh_link_tls::unicast"
"""Zenoh's TLS listener: a failed handshake (no certificate, another CA, not TLS at all) is a warning here."""
ACCEPT_TARGET = "zenoh_transport::unicast::establishment::accept"
"""Zenoh's session establishment: a link that fails it (a wrong password, a peer that goes silent) is a
debug line here, and so is every link it accepts."""
ZENOH_FILTER = f"{TLS_TARGET}=warn,{ACCEPT_TARGET}=debug"
"""The directives ``fleet up`` adds to the world's ``RUST_LOG``: these two places, and nothing more of them."""
ACCEPTED = "New transport link accepted"
VERBATIM = 3
"""Refusals written in full before the rest are summed, one line a second."""
EXCERPT = 300
"""Bytes of a refusal line kept (a peer's address and zenoh's reason; the rest is zenoh's source path)."""

_ANSI = re.compile(rb"\x1b\[[0-9;]*m")
_ZENOH_LINE = re.compile(rb"^\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+.*?\b(" + re.escape(TLS_TARGET.encode())
                         + rb"|" + re.escape(ACCEPT_TARGET.encode()) + rb"): (.*)$")


def world_env(environ: dict[str, str]) -> dict[str, str]:
    """``environ`` with :data:`ZENOH_FILTER` added to ``RUST_LOG`` (after the person's own directives, if any;
    with none, only zenoh's errors besides)."""
    user = environ.get("RUST_LOG", "").strip()
    return dict(environ, RUST_LOG=f"{user or 'error'},{ZENOH_FILTER}")


class LinkLog:
    """Copies ``src`` (a child's output, bytes) line by line to ``dest``, counting zenoh's refused and accepted
    connections. :meth:`feed` is the pure part (a line in, what to write out); :meth:`start` runs it on a thread."""

    def __init__(self, src: IO[bytes] | None, dest: IO[bytes], period_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.src, self.dest, self.period_s, self.clock = src, dest, period_s, clock
        self.refused = 0
        self.accepted = 0
        self._unwritten = 0
        self._next_s = 0.0
        self._thread: threading.Thread | None = None

    def feed(self, line: bytes) -> bytes:
        """What of ``line`` goes into the log (``b""``: nothing, it is counted instead)."""
        plain = _ANSI.sub(b"", line.rstrip(b"\n"))
        m = _ZENOH_LINE.match(plain)
        if m is None:
            return line
        if m.group(2) == ACCEPT_TARGET.encode() and m.group(3).startswith(ACCEPTED.encode()):
            self.accepted += 1
            return b""
        self.refused += 1
        now = self.clock()
        if self.refused <= VERBATIM or now >= self._next_s:
            self._next_s = now + self.period_s
            more, self._unwritten = self._unwritten, 0
            text = plain[:EXCERPT]
            note = f" ({more} more refused connections not written since the last such line)".encode() if more else b""
            return b"zenoh refused a connection: " + text + note + b"\n"
        self._unwritten += 1
        return b""

    def run(self) -> None:
        """Until ``src`` ends: feed every line and write what it gives; then close ``src``."""
        assert self.src is not None
        with self.src:  # closed once it ends
            for line in iter(self.src.readline, b""):
                out = self.feed(line)
                if out:
                    self.dest.write(out)
                    self.dest.flush()
        if self._unwritten:
            self.dest.write(f"zenoh refused {self._unwritten} more connections not written above\n".encode())
            self.dest.flush()

    def start(self) -> LinkLog:
        self._thread = threading.Thread(target=self.run, name="world-log", daemon=True)
        self._thread.start()
        return self

    def join(self, timeout_s: float = 5.0) -> None:
        """Wait for the child's output to end (it has exited), so the log file holds all of it."""
        if self._thread is not None:
            self._thread.join(timeout_s)

    def counts(self) -> dict[str, int]:
        return {"refused": self.refused, "accepted": self.accepted}

