"""Golden logs: short real recordings under tests/golden/ that ``replay check`` must reproduce.

``make golden`` (or ``python -m replay.golden``) records each one again with ``fleet up`` after
an intended behaviour change; tests/test_replay_golden.py checks them.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOLDEN_DIR = ROOT / "tests" / "golden"
GOLDEN: dict[str, float] = {"two_robot_line": 10.0, "diamond": 12.0, "leader_alone": 15.0, "leader_failover": 30.0}
"""Scenario name -> recorded duration [s sim]: short, so each file stays well under 1 MB."""
GOLDEN_ARGS: dict[str, tuple[str, ...]] = {"leader_failover": ("--kill-agent", "r0@185")}
"""Extra ``fleet up`` arguments: the failover golden's leader agent dies at tick 185 (past its
waypoint), so the log holds an agent-lost, a leader succession and a re-formed triangle."""


def golden_path(name: str) -> Path:
    """Where the golden log of scenario ``name`` lives."""
    return GOLDEN_DIR / f"{name}.mcap"


def record(name: str, duration_s: float, out: Path, env: dict[str, str] | None = None) -> Path:
    """Record scenario ``name`` for ``duration_s`` with the real ``fleet up``; returns the log.

    ``env``: the environment of ``fleet up`` and so of every process of the run (default: ours).

    Raises:
        RuntimeError: ``fleet up`` wrote no log.
    """
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(
            [sys.executable, "-m", "fleet", "up", str(ROOT / "scenarios" / f"{name}.toml"), "--out", tmp,
             "--duration", str(duration_s), "--no-plot", *GOLDEN_ARGS.get(name, ())],
            cwd=ROOT, capture_output=True, text=True, timeout=300, check=False, env=env)
        log = Path(tmp) / "run.mcap"
        if not log.exists():
            raise RuntimeError(f"fleet up {name} wrote no log (rc {proc.returncode}): {proc.stderr.strip()}")
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, out)
    return out


def main(argv: list[str] | None = None) -> int:
    """Regenerate the golden logs (all, or the scenarios named)."""
    ap = argparse.ArgumentParser(prog="python -m replay.golden", description=__doc__)
    ap.add_argument("names", nargs="*", help=f"scenarios (default: all of {', '.join(GOLDEN)})")
    a = ap.parse_args(argv)
    unknown = [n for n in a.names if n not in GOLDEN]
    if unknown:
        ap.error(f"not a golden scenario: {', '.join(unknown)}")
    for name in a.names or GOLDEN:
        path = record(name, GOLDEN[name], golden_path(name))
        print(f"golden: {path.relative_to(ROOT)}: {path.stat().st_size / 1024:.0f} KiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
