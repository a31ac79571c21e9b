"""Hosts for tests: Linux network namespaces joined to one base host, each by its own link.

``Net`` makes a base namespace and one namespace per host, joined to the base by a veth pair
(``10.77.I.2`` on the host, ``10.77.I.1`` on the base) or by a relay process (``linkrelay.py``:
two TUN devices, one in each namespace, and a process that forwards packets between them with
delay and loss, since this kernel has no ``netem``). Names carry a per-run tag, so parallel or
leftover runs never clash; ``close`` stops every process started here and deletes every
namespace, also after a failure (use it in a fixture's finalizer). Needs root.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
from pathlib import Path

RELAY = Path(__file__).resolve().parent / "linkrelay.py"


def stop_processes(procs: list[subprocess.Popen], grace_s: float) -> None:
    """SIGTERM every process still running, in the given order; reap each, SIGKILL what is left
    after ``grace_s``; close their pipes."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        for pipe in (p.stdout, p.stderr):
            if pipe is not None:
                pipe.close()


def ip(*args: str) -> None:
    """Run ``ip ARGS``; a failure raises with ip's own message."""
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")


class Net:
    """A base host and hosts linked to it; every address is 10.77.x.y inside these namespaces."""

    def __init__(self) -> None:
        self.tag = f"pf{os.getpid() % 100000}x{secrets.token_hex(2)}"
        self.namespaces: list[str] = []
        self.index: dict[str, int] = {}
        self.procs: list[subprocess.Popen] = []
        self.relays: dict[str, subprocess.Popen] = {}
        self.base = self._netns("base")

    def _netns(self, name: str) -> str:
        ns = f"{self.tag}-{name}"
        ip("netns", "add", ns)
        self.namespaces.append(ns)
        ip("-n", ns, "link", "set", "lo", "up")
        return ns

    def ns(self, host: str) -> str:
        """The namespace of ``host`` (``base`` included)."""
        return self.base if host == "base" else f"{self.tag}-{host}"

    def add_host(self, host: str) -> str:
        """A host joined to the base by a veth pair; returns the base's address as it sees it."""
        i = len(self.index) + 1
        self.index[host] = i
        ns = self._netns(host)
        ip("-n", self.base, "link", "add", f"h{i}", "type", "veth", "peer", "name", "eth0", "netns", ns)
        ip("-n", self.base, "addr", "add", f"10.77.{i}.1/24", "dev", f"h{i}")
        ip("-n", ns, "addr", "add", f"10.77.{i}.2/24", "dev", "eth0")
        ip("-n", self.base, "link", "set", f"h{i}", "up")
        ip("-n", ns, "link", "set", "eth0", "up")
        return f"10.77.{i}.1"

    def add_relayed_host(self, host: str, *relay_args: str) -> str:
        """A host joined to the base through ``linkrelay.py RELAY_ARGS`` (delay, loss)."""
        i = len(self.index) + 1
        self.index[host] = i
        ns = self._netns(host)
        relay = subprocess.Popen(["ip", "netns", "exec", self.base, sys.executable, str(RELAY), f"r{i}a", f"r{i}b",
                                  *relay_args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(relay)
        self.relays[host] = relay
        line = relay.stdout.readline()  # type: ignore[union-attr]
        assert line.strip() == "ready", relay.communicate(timeout=5)[1]
        ip("-n", self.base, "link", "set", f"r{i}b", "netns", ns)
        ip("-n", self.base, "addr", "add", f"10.77.{i}.1", "peer", f"10.77.{i}.2", "dev", f"r{i}a")
        ip("-n", ns, "addr", "add", f"10.77.{i}.2", "peer", f"10.77.{i}.1", "dev", f"r{i}b")
        ip("-n", self.base, "link", "set", f"r{i}a", "up")
        ip("-n", ns, "link", "set", f"r{i}b", "up")
        return f"10.77.{i}.1"

    def relay_stats(self, host: str) -> dict:
        """Stop ``host``'s relay and return what it forwarded and dropped."""
        relay = self.relays[host]
        relay.send_signal(signal.SIGTERM)
        out, err = relay.communicate(timeout=10)
        lines = out.strip().splitlines()
        assert lines, err
        return json.loads(lines[-1])

    def set_link(self, host: str, up: bool) -> None:
        """Plug or pull ``host``'s cable (its veth end on the base goes down; TCP sessions survive)."""
        ip("-n", self.base, "link", "set", f"h{self.index[host]}", "up" if up else "down")

    def popen(self, host: str, args: list[str], log: Path | None = None, **kw: object) -> subprocess.Popen:
        """Start ``args`` inside ``host``; its output goes to ``log`` unless ``kw`` says otherwise."""
        f = open(log, "w") if log is not None else None  # noqa: SIM115 - the child gets its own copy
        if f is not None:
            kw.setdefault("stdout", f)
            kw.setdefault("stderr", subprocess.STDOUT)
        try:
            proc = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *args], **kw)  # type: ignore[call-overload]
        finally:
            if f is not None:
                f.close()
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        """Stop every process (SIGTERM, then SIGKILL after 5 s) and delete every namespace."""
        stop_processes(self.procs, 5.0)
        for ns in reversed(self.namespaces):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)
        self.namespaces.clear()
