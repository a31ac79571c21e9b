"""Whole fleets through ``fleet up``: real processes, real zenoh on loopback, real MCAP; and the
lockstep engine's summary equals theirs, so the in-process scenario tests (tests/test_scenarios.py)
speak for ``fleet up``."""

from __future__ import annotations

import pytest

from engine.lockstep import run_in_process
from schemas.config import load_scenario
from tests.conftest import SCENARIOS

SAME = ("success", "end_reason", "ticks", "sim_s", "collisions", "min_clearance_m", "formation_rms_m",
        "formation_rms_run_m", "final_slot_errors_m", "goal_distance_m", "faults", "faults_by_kind", "leader", "lost")


@pytest.mark.parametrize("scenario", ["two_robot_line", "diamond"])
def test_fleet_up_succeeds(fleet_up_once, scenario: str) -> None:
    s, out = fleet_up_once(scenario)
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
    assert (out / "run.mcap").stat().st_size > 0
    assert (out / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("scenario", ["two_robot_line", "diamond"])
def test_the_engine_run_is_the_fleet_up_run(fleet_up_once, scenario: str) -> None:
    """The in-process lockstep engine gives the world summary ``fleet up`` gives (real processes,
    real zenoh, the default 0.3 s actuation delay)."""
    real, _ = fleet_up_once(scenario)
    mine = run_in_process(load_scenario(SCENARIOS / f"{scenario}.toml"), ns="fleet/default").summary
    for key in SAME:
        assert real[key] == mine[key], key
