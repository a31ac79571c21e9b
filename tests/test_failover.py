"""Leader succession and lost followers: the pure rule, and the real fleet with its leader killed."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from agents.core import TickInputs, role_now
from engine.lockstep import Fleet, Script, lockstep
from replay.mcapio import read_log
from schemas import keys
from schemas.codec import decode_as
from schemas.config import Scenario, agent_config, decode_scenario, load_scenario
from schemas.keys import DEFAULT_NS as NS
from schemas.messages import Event, Formation, Pose
from tests.conftest import ROOT, SCENARIOS, agent_pids, wait_listening, wait_until
from transport.bus import BusOptions, make_config
from world.run import WorldRun

FAILOVER = SCENARIOS / "leader_failover.toml"


class _Kill(Script):
    """``kill``'s agent stops once its robot passes x = at_x (and comes back ``back_after`` ticks
    later, if >= 0), as the world's shell would see it: lost at once, held stopped."""

    def __init__(self, kill: str, at_x: float, back_after: int) -> None:
        self.kill, self.at_x, self.back_after = kill, at_x, back_after
        self.dead_since = -1

    def after(self, run: WorldRun, fleet: Fleet, cmds: dict) -> list:
        if self.dead_since >= 0:
            cmds.pop(self.kill, None)
        if self.dead_since < 0 and run._pose_of(self.kill)[0] > self.at_x:
            NEAREST_AT_LOSS[self.kill] = _nearest(run, self.kill)
            run.agent_lost(self.kill)
            self.dead_since = run.tick
            cmds.pop(self.kill, None)
        elif self.dead_since >= 0 and self.back_after >= 0 and run.tick == self.dead_since + self.back_after:
            run.agent_back(self.kill)
            fleet.restart(self.kill)
            self.dead_since, self.back_after, self.at_x = -1, -1, float("inf")
        return []


def _run_in_process(scn: Scenario, kill: str, at_x: float, back_after: int = -1) -> tuple[WorldRun, list[Event]]:
    """World and agents in one process (the lockstep engine); ``kill``'s agent dies past x = at_x."""
    run = WorldRun(scn, scn.seed, NS)
    events: list[Event] = []
    for step in lockstep(run, Fleet(scn, NS, run.robot_ids), _Kill(kill, at_x, back_after)):
        events += [m for _, m in step.messages if isinstance(m, Event) and m.kind not in ("start",)]
    return run, events


NEAREST_AT_LOSS: dict[str, str] = {}
"""The follower nearest each killed agent's robot when it was lost (ties: scenario order)."""


def _nearest(run: WorldRun, rid: str) -> str:
    x0, y0, _ = run._pose_of(rid)
    others = [r for r in run.robot_ids if r != rid]
    return min(others, key=lambda r: (math.hypot(run._pose_of(r)[0] - x0, run._pose_of(r)[1] - y0),
                                      run.robot_ids.index(r)))


def test_a_killed_leader_has_a_successor_that_finishes_the_mission() -> None:
    run, events = _run_in_process(load_scenario(FAILOVER), "r0", 7.0)
    s = run.summary()
    assert s["success"] and s["end_reason"] == "goal" and s["collisions"] == 0
    # The nearest follower takes over. r1 and r2 hold the diamond's two side slots: which is nearer
    # at the loss is a matter of millimetres (r2 by 7 mm with the planner and breadcrumbs).
    heir = NEAREST_AT_LOSS["r0"]
    assert heir in ("r1", "r2")
    assert s["leader"] == heir and s["lost"] == ["r0"]
    succ = [e for e in events if e.kind == "leader-succession"]
    assert len(succ) == 1 and succ[0].robot_id == heir and "from waypoint 1" in succ[0].detail
    rest = {"r1", "r2", "r3"} - {heir}
    assert run.formation.name == "triangle" and {sl.robot_id for sl in run.formation.slots} == rest
    assert run.formation.mission_waypoint == 1  # the successor did not go back to the passed waypoint


def test_the_succession_order_of_the_scenario_wins() -> None:
    text = FAILOVER.read_text().replace('follower_loss = "close"', 'follower_loss = "close"\nsuccession = ["r3"]')
    run, events = _run_in_process(decode_scenario(text), "r0", 7.0)
    assert [e.robot_id for e in events if e.kind == "leader-succession"] == ["r3"]
    assert run.summary()["success"] and run.summary()["collisions"] == 0


def test_a_lost_follower_closes_up_or_keeps_its_hole_and_a_restarted_one_rejoins() -> None:
    scn = load_scenario(FAILOVER)
    run, _ = _run_in_process(scn, "r3", 3.0)
    assert run.formation.name == "triangle" and len(run.formation.slots) == 2 and run.summary()["success"]
    keep = decode_scenario(FAILOVER.read_text().replace('follower_loss = "close"', 'follower_loss = "keep"'))
    run, _ = _run_in_process(keep, "r3", 3.0)
    assert run.formation.name == "diamond" and len(run.formation.slots) == 3 and run.summary()["success"]
    back, events = _run_in_process(scn, "r3", 3.0, back_after=50)
    assert back.formation.name == "diamond" and {sl.robot_id for sl in back.formation.slots} == {"r1", "r2", "r3"}
    assert [e.detail for e in events if e.kind == "formation"] == ["triangle", "diamond"]
    assert back.summary()["success"] and back.summary()["collisions"] == 0


def test_roles_follow_the_formation() -> None:
    cfg = agent_config(load_scenario(FAILOVER), "r1")
    f = Formation(tick=5, t_ns=0, name="triangle", leader_id="r1", slots=(), mission_waypoint=1)
    inp = TickInputs(tick=5, t_ns=0, poses=(), sonar=None, formation=f)  # type: ignore[arg-type]
    new, leader = role_now(inp, cfg)
    assert cfg.role == "follower" and new.role == "leader" and leader == "r1" and new.leader_id == "r1"


def _agent_pid(out: Path, rid: str, timeout_s: float = 30.0) -> int:
    """The pid of ``rid``'s agent process in the run at ``out``."""
    return wait_until(lambda: next(iter(agent_pids(out, rid)), None), timeout_s, f"no agent process for {rid}")


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_killing_the_leader_of_a_running_fleet_still_reaches_the_goal(tmp_path: Path, clock: str) -> None:
    out = tmp_path / clock
    # the shipped scenario with its goal 5 m nearer (4 m past the kill, not 9): the succession is the subject,
    # and the run is 12 s of sim time shorter (the realtime test about 40 s, not 55)
    text = FAILOVER.read_text()
    assert "\n[goal]\nx_m = 16.0\n" in text
    scn = tmp_path / "failover_near.toml"
    scn.write_text(text.replace("\n[goal]\nx_m = 16.0\n", "\n[goal]\nx_m = 11.0\n"))
    up = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--no-plot",
                           "--clock", clock, "--open"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)  # the test watches r0's poses from its own session
    deadline = time.monotonic() + 60
    while not (out / "run.json").exists():
        assert time.monotonic() < deadline and up.poll() is None, "fleet up did not start"
        time.sleep(0.05)
    endpoint = json.loads((out / "run.json").read_text())["endpoint"]
    wait_listening(endpoint)
    killed_at = None
    with zenoh.open(make_config(BusOptions(mode="client", connect=(endpoint,)))) as session:
        poses = session.declare_subscriber(keys.pose_key(NS, "r0"))
        pid = _agent_pid(out, "r0")
        for sample in poses:
            pose = decode_as(sample.payload.to_bytes(), Pose)
            if pose.x_m > 7.0:  # past its waypoint
                subprocess.run(["kill", "-9", str(pid)], check=False)
                killed_at = pose.t_ns / 1e9
                break
        poses.undeclare()
    _stdout, err = up.communicate(timeout=300)
    assert up.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    # r1 or r2 (the side slots, millimetres apart when the kill lands; its timing varies by a tick)
    assert s["success"] and s["collisions"] == 0 and s["leader"] in ("r1", "r2") and s["lost"] == ["r0"]
    assert s["faults_by_kind"].get("agent-lost") == 1
    events = [decode_as(m.data, Event) for m in read_log(out / "run.mcap") if m.topic == keys.event_key(NS)]
    lost = next(e for e in events if e.kind == "agent-lost")
    succ = next(e for e in events if e.kind == "leader-succession")
    assert succ.robot_id == s["leader"]
    # Detection: lockstep within 1 tick of the loss being known, realtime within 0.5 s of the kill.
    assert succ.tick - lost.tick <= 1
    assert killed_at is not None
    if clock == "realtime":
        assert succ.t_ns / 1e9 - killed_at <= 0.5 + 0.2  # 0.5 s, plus the sample's own age
    assert "leader-succession" in err  # the operator saw it happen
