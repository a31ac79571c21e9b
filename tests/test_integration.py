"""Whole fleets through ``fleet up``: real processes, real zenoh on loopback, real MCAP."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import fleet_up


@pytest.mark.parametrize("scenario", ["two_robot_line", "diamond"])
def test_fleet_up_succeeds(tmp_path: Path, scenario: str) -> None:
    s = fleet_up(scenario, tmp_path)
    shown = ("success", "sim_s", "wall_s", "collisions", "min_clearance_m", "formation_rms_m")
    print(scenario, {k: s[k] for k in shown})
    assert s["success"] is True, s
    assert s["collisions"] == 0
    assert s["faults"] == 0
    assert s["end_reason"] == "goal"
    pids = list(s["agent_pids"].values())
    assert len(pids) == len(s["robots"]) == len(set(pids))
    assert s["world_pid"] not in pids
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]
    assert (tmp_path / "run.mcap").stat().st_size > 0
    assert (tmp_path / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
