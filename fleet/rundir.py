"""Run directories: one per run, never overwritten by accident, never shared by two runs.

``fleet up`` writes into ``runs/<scenario>/<YYYYmmdd-HHMMSS>/`` by default (as ``ros2 bag``
names its bags) and points ``runs/<scenario>/latest`` at it. An explicit ``--out DIR`` that
already holds something is refused unless ``--force``, which clears what an earlier run wrote
there. A lock (``DIR/.lock``, ``flock``) keeps a second run out of a directory in use.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import time
from pathlib import Path

from schemas.errors import FleetError

RUN_FILE = "run.json"
"""Written at start: endpoint, namespace, pid, so ``fleet formation set --out DIR`` finds the run."""
LOCK_FILE = ".lock"
RUN_OUTPUTS = ("run.json", "summary.json", "world.json", "run.mcap", "trajectories.png", "layout.json",
               ".world-ready", "logs")
"""What a run writes into its directory (what ``--force`` clears)."""


def stamp(now: float | None = None) -> str:
    """Local time as ``YYYYmmdd-HHMMSS``."""
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(now))


def default_out(name: str, root: Path = Path("runs"), now: float | None = None) -> Path:
    """A new directory ``root/name/STAMP`` (``STAMP-2``, ``-3``... if taken)."""
    base = root / name / stamp(now)
    out, n = base, 1
    while out.exists():
        n += 1
        out = base.with_name(f"{base.name}-{n}")
    return out


class RunLock:
    """Holds ``DIR/.lock`` for the life of a run; ``release`` (or process exit) frees it."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self._fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(self._fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(self._fd)
            raise FleetError(f"{out} is in use by a running fleet up ({holder}): choose another --out") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"pid {os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        """Free the lock."""
        with contextlib.suppress(OSError):
            os.close(self._fd)


def _clear(out: Path) -> None:
    for name in RUN_OUTPUTS:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)


def claim(out: Path, force: bool) -> RunLock:
    """Create or take over ``out`` for a new run, locked.

    Raises:
        FleetError: ``out`` holds files and ``force`` is off, another run holds it, it is not a
            directory, or it cannot be created.
    """
    if out.exists() and not out.is_dir():
        raise FleetError(f"--out {out} is a file, not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = RunLock(out)
    except PermissionError:
        raise FleetError(f"cannot write to {out}: permission denied") from None
    except OSError as exc:
        raise FleetError(f"cannot use {out}: {exc.strerror or exc}") from None
    held = [p.name for p in out.iterdir() if p.name != LOCK_FILE]
    if held and not force:
        lock.release()
        shown = ", ".join(sorted(held)[:4]) + (", ..." if len(held) > 4 else "")
        raise FleetError(f"{out} already holds a run ({shown}): choose another --out, or --force to replace it")
    if held:
        _clear(out)
    return lock


def point_latest(out: Path) -> None:
    """Make ``out.parent/latest`` a symlink to ``out`` (best effort)."""
    link = out.parent / "latest"
    with contextlib.suppress(OSError):
        if link.is_symlink() or not link.exists():
            tmp = out.parent / f".latest-{os.getpid()}"
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(out.name)
            tmp.replace(link)


def find_run(out: Path) -> dict[str, object]:
    """The endpoint and namespace of the run in ``out`` (from its run.json).

    Raises:
        FleetError: no run was started there.
    """
    try:
        return json.loads((out / RUN_FILE).read_text())
    except FileNotFoundError:
        raise FleetError(f"no run in {out} (no {RUN_FILE}): give the fleet up --out directory, or --connect") from None
    except (OSError, ValueError) as exc:
        raise FleetError(f"cannot read {out / RUN_FILE}: {exc}") from None
