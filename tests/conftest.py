"""Shared fixtures: scenario paths and a helper that runs the real ``fleet`` CLI in a subprocess."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


def wait_listening(endpoint: str, timeout_s: float = 60.0) -> None:
    """Block until something accepts TCP connections at ``tcp/127.0.0.1:PORT`` (a world or router
    just started: clients give up after 2 s, so a test connects only once it listens)."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return
        except OSError:
            assert time.monotonic() < deadline, f"nothing listens on {endpoint} after {timeout_s:.0f} s"
            time.sleep(0.05)


def agent_pids(out: Path, rid: str) -> list[int]:
    """The agent processes of robot ``rid`` in the ``fleet up --out OUT`` run (matched by that run's endpoint,
    so never another fleet's robot of that name; ``fleet up`` writes run.json before it starts the agents)."""
    endpoint = json.loads((out / "run.json").read_text())["endpoint"]
    got = subprocess.run(["pgrep", "-f", f"agent --id {rid} --connect {endpoint} "], capture_output=True, text=True,
                         check=False)
    return [int(p) for p in got.stdout.split()]


def popen_fleet(*args: str, cwd: Path = ROOT) -> subprocess.Popen[str]:
    """Start ``python -m fleet ARGS`` as a real process, its output piped (read it with communicate)."""
    return subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


T = TypeVar("T")


def wait_until(pred: Callable[[], T], timeout_s: float, what: str | Callable[[], str]) -> T:
    """Call ``pred`` every 50 ms until it returns something true, and return that; fail the test
    after ``timeout_s`` with ``what`` (a message, or a function giving one: what was seen)."""
    deadline = time.monotonic() + timeout_s
    while not (got := pred()):
        assert time.monotonic() < deadline, f"after {timeout_s:g} s: {what() if callable(what) else what}"
        time.sleep(0.05)
    return got


def wait_for_file(path: Path, timeout_s: float) -> None:
    """Block until ``path`` exists (a process wrote it); fail the test after ``timeout_s``."""
    wait_until(path.exists, timeout_s, f"{path} never appeared")


def wait_for_log(path: Path, text: str, timeout_s: float) -> None:
    """Block until the log file ``path`` (a process of fleet up writes it) holds ``text``."""
    wait_until(lambda: path.exists() and text in path.read_text(encoding="utf-8", errors="replace"), timeout_s,
               lambda: f"{path} never logged {text!r}")


def wait_running(out: Path, timeout_s: float = 60.0) -> None:
    """Block until the world of a ``fleet up --out OUT`` run has every process up and ticks."""
    wait_for_log(out / "logs" / "world.log", " up: running", timeout_s)


def run_fleet(*args: str, timeout: float = 300.0, cwd: Path = ROOT, env: dict[str, str] | None = None,
              ) -> subprocess.CompletedProcess[str]:
    """Run ``python -m fleet ARGS`` as a real process and capture its output (``env``: its environment)."""
    return subprocess.run([sys.executable, "-m", "fleet", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, check=False, env=env)


def fleet_up(scenario: str, out: Path, *extra: str, timeout: float = 300.0) -> dict:
    """``fleet up`` a shipped scenario (by name) or a scenario file (a path ending in .toml) into ``out``.

    Returns summary.json; fails the test if the run wrote none.
    """
    path = scenario if scenario.endswith(".toml") else str(SCENARIOS / f"{scenario}.toml")
    proc = run_fleet("up", path, "--out", str(out), *extra, timeout=timeout)
    summary = out / "summary.json"
    assert summary.exists(), f"no summary; rc={proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return json.loads(summary.read_text())


def channels(log: Path) -> dict[str, list[bytes]]:
    """Every channel of an MCAP log: topic -> its message bytes in file order."""
    from replay.mcapio import read_log

    out: dict[str, list[bytes]] = {}
    for m in read_log(log):
        out.setdefault(m.topic, []).append(m.data)
    return out


@pytest.fixture(scope="session")
def scenarios_dir() -> Path:
    return SCENARIOS


@pytest.fixture(scope="session")
def fleet_up_once(tmp_path_factory: pytest.TempPathFactory):
    """``fleet up`` a shipped scenario once per test session: (summary, output folder).

    The process smoke tests share these runs (tests/test_integration.py, tests/test_determinism.py)
    rather than each starting its own fleet.
    """
    cache: dict[str, tuple[dict, Path]] = {}

    def run(name: str) -> tuple[dict, Path]:
        if name not in cache:
            out = tmp_path_factory.mktemp(f"up-{name}")
            cache[name] = (fleet_up(name, out), out)
        return cache[name]

    return run
