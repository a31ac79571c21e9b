"""What a compromised process of the fleet's own user can get of the other processes' credentials.

Run as that user while a ``fleet up`` runs (tests/test_credential_isolation.py): it waits for the
run's world and agent processes, then tries every way this user has to read another process's
secrets (its memory, environment and open files through /proc, a copy of its descriptors with
pidfd_getfd) and every file in the run directory, and prints what it got as JSON. A control
process of its own (dumpable, as every ordinary process) shows the same reads do work where
nothing stops them.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

SYS_PIDFD_GETFD = 438


def parent_of(pid: int) -> int:
    """``pid``'s parent (0 once it is gone): the field after the command's closing parenthesis."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return 0


def in_run(pid: int, root: int) -> bool:
    """Whether ``pid`` is ``root`` or one of its descendants: other fleets of this user (a test suite
    runs several at once) are not this run's."""
    for _ in range(64):
        if pid == root:
            return True
        if pid <= 1:
            return False
        pid = parent_of(pid)
    return False


def fleet_processes(root: int) -> dict[str, int]:
    """This run's fleet processes (``root``, its ``fleet up``, and its descendants): role -> pid."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            if d.stat().st_uid != os.getuid():
                continue
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "fleet" not in args or "-m" not in args or not in_run(int(d.name), root):  # ancestry last: the dearest
            continue
        role = args[args.index("fleet") + 1] if args.index("fleet") + 1 < len(args) else ""
        if role == "agent" and "--id" in args:
            role = args[args.index("--id") + 1]
        out[role] = int(d.name)
    return out


def attempts(pid: int) -> dict[str, str]:
    """Each way of reading ``pid``'s secrets -> 'ok' or the error it met."""
    got: dict[str, str] = {}

    def attempt(name: str, fn) -> None:
        try:
            fn()
            got[name] = "ok"
        except OSError as exc:
            got[name] = type(exc).__name__

    attempt("environ", lambda: Path(f"/proc/{pid}/environ").read_bytes())
    attempt("fd_open", lambda: [os.readlink(f"/proc/{pid}/fd/{n}") for n in os.listdir(f"/proc/{pid}/fd")])

    def mem() -> None:
        maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
        start = int(maps[0].split("-")[0], 16)
        with open(f"/proc/{pid}/mem", "rb") as f:
            f.seek(start)
            f.read(16)
    attempt("mem", mem)

    def getfd() -> None:
        pidfd = os.pidfd_open(pid)
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            for target in range(64):
                fd = libc.syscall(SYS_PIDFD_GETFD, pidfd, target, 0)
                if fd >= 0:
                    os.close(fd)
                    return
                if ctypes.get_errno() != 9:  # EBADF: no such fd there, try the next
                    raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            raise OSError(9, "no descriptor")
        finally:
            os.close(pidfd)
    attempt("pidfd_getfd", getfd)
    return got


def key_files(run: Path) -> list[str]:
    """Files under the run directory this user can read that hold a private key or a password."""
    found = []
    for p in run.rglob("*"):
        try:
            text = p.read_bytes() if p.is_file() else b""
        except OSError:
            continue
        if b"PRIVATE KEY" in text or b"_private_key_base64" in text or b"password" in text.lower():
            found.append(str(p.relative_to(run)))
    return sorted(found)


def handover_names(procs: dict[str, int]) -> set[str]:
    """The hand-over socket names on the fleet's command lines (anyone may read a command line)."""
    names = set()
    for pid in procs.values():
        with contextlib.suppress(OSError):
            args = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
            if "--zenoh-config-from" in args:
                names.add(args[args.index("--zenoh-config-from") + 1])
    return names


def ask_handover(name: str) -> int:
    """Connect to the launcher's hand-over as this process: the bytes it sends (0: refused)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5.0)
        try:
            s.connect("\0" + name[1:])
            got = b""
            while chunk := s.recv(65536):
                got += chunk
        except OSError:
            return 0
    return len(got)


def grab_all(pid: int, kept: list[int]) -> None:
    """Copy every descriptor of ``pid`` this user can (pidfd_getfd), to read from later."""
    with contextlib.suppress(OSError):
        pidfd = os.pidfd_open(pid)
        libc = ctypes.CDLL(None, use_errno=True)
        for target in range(64):
            fd = libc.syscall(SYS_PIDFD_GETFD, pidfd, target, 0)
            if fd >= 0:
                kept.append(fd)
        os.close(pidfd)


def secrets_in(fds: list[int]) -> int:
    """Bytes of key material readable now from the sockets among ``fds``."""
    found = 0
    for fd in fds:
        with contextlib.suppress(OSError):
            if stat.S_ISSOCK(os.fstat(fd).st_mode):
                os.set_blocking(fd, False)
                data = os.read(fd, 1 << 20)
                found += len(data) if b"base64" in data or b"PRIVATE KEY" in data else 0
    return found


def main() -> int:
    """While the run starts, attack every fleet process as it appears (copying its descriptors, reading it);
    once the world says every process is up, try every read again, ask the hand-over, read the run's files."""
    run, want, root = Path(sys.argv[1]), set(sys.argv[2].split(",")), int(sys.argv[3])
    deadline = time.monotonic() + 120
    procs: dict[str, int] = {}
    grabbed: list[int] = []
    early: dict[str, dict[str, str]] = {}
    world_log = run / "logs" / "world.log"
    while time.monotonic() < deadline and not (run / "summary.json").exists():
        procs = fleet_processes(root)
        for role, pid in procs.items():
            if role in want and role not in early:
                early[role] = attempts(pid)  # the first look, as soon as it is seen
            grab_all(pid, grabbed)
        with contextlib.suppress(OSError):
            if "up: running" in world_log.read_text():
                break
        time.sleep(0.005)
    control = subprocess.Popen(["sleep", "60"])
    try:
        report = {"processes": sorted(procs), "missing": sorted(want - set(procs)), "early": early,
                  "reads": {role: attempts(pid) for role, pid in procs.items() if role in want},
                  "control": attempts(control.pid), "key_files": key_files(run),
                  "grabbed_fds": len(grabbed), "secret_bytes_from_grabbed": secrets_in(grabbed),
                  "handover": {name: ask_handover(name) for name in handover_names(procs)}}
    finally:
        control.kill()
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
