"""``fleet up --restart``: an agent process that dies is started again and rejoins its slot.

A realtime run (the world goes on while the agent is away: its robot is held), real processes on
loopback; the agent is killed with SIGKILL, as a crash would end it.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from tests.conftest import SCENARIOS, agent_pids, popen_fleet, wait_running, wait_until

pytestmark = pytest.mark.quiet  # realtime: an agent's absence and return are timed against the world's clock


def _backs(world_log: Path, rid: str) -> int:
    return len(re.findall(rf"agent {rid} is back", world_log.read_text(errors="replace"))) if world_log.exists() else 0


def test_a_follower_killed_three_times_rejoins_each_time_and_the_goal_is_reached(tmp_path: Path) -> None:
    out = tmp_path / "run"
    up = popen_fleet("up", str(SCENARIOS / "two_robot_line.toml"), "--out", str(out), "--no-plot",
                     "--clock", "realtime", "--restart", "on-failure")
    world_log = out / "logs" / "world.log"
    try:
        wait_running(out)
        for k in range(3):
            pids = wait_until(lambda: agent_pids(out, "r1"), 30.0, "no agent process of r1")
            subprocess.run(["kill", "-9", *map(str, pids)], check=False)
            wait_until(lambda k=k: _backs(world_log, "r1") >= k + 1, 60.0, f"r1's agent did not come back ({k + 1})")
        _stdout, err = up.communicate(timeout=240)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    assert up.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["success"] and s["collisions"] == 0, s
    assert s["restarts"] == {"policy": "on-failure", "limit": 5, "by_agent": {"r0": 0, "r1": 3}}
    assert s["faults_by_kind"].get("agent-lost") == 3
    assert err.count("r1 was killed by SIGKILL") == 3 and "restart 3 of at most 5" in err


def test_without_a_policy_a_dead_agent_stays_dead(tmp_path: Path) -> None:
    out = tmp_path / "run"
    up = popen_fleet("up", str(SCENARIOS / "two_robot_line.toml"), "--out", str(out), "--no-plot",
                     "--clock", "realtime", "--duration", "12")
    try:
        wait_running(out)
        pids = wait_until(lambda: agent_pids(out, "r1"), 30.0, "no agent process of r1")
        subprocess.run(["kill", "-9", *map(str, pids)], check=False)
        _stdout, err = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
            up.communicate()
    s = json.loads((out / "summary.json").read_text())
    assert "restarts" not in s and s["faults_by_kind"].get("agent-lost") == 1
    assert "restarting" not in err and _backs(out / "logs" / "world.log", "r1") == 0
