"""Every shipped scenario through ``fleet up``: real processes, real zenoh on loopback, real MCAP.

Run with ``-s`` to see one table row per scenario (success, sim time to goal, minimum clearance,
formation RMS). Also: the CBF safety filter against the paper-literal follower, a formation
switch read back from the log, an operator's switch request while a fleet runs, and a stall
recovery seen in the agent state messages.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import pytest

from agents.formations import current_offsets
from fleet.bus import free_port
from replay.mcapio import read_log
from schemas.codec import decode_as
from schemas.config import load_scenario
from schemas.messages import AgentState, Event, Formation, FormationRequest, Pose
from tests.conftest import ROOT, SCENARIOS, fleet_up, run_fleet
from world.metrics import slot_error_m

# Every file of scenarios/ and what it reproduces (the test below keeps the two in step).
SCENARIO_TABLE: dict[str, str] = {
    "leader_alone": "Fig. 5: the leader alone past several obstacles to a goal",
    "two_robot_line": "leader and one follower in a line, open space",
    "diamond": "four robots in a diamond, a post on the leader's line",
    "fig6_transformations": "Fig. 6: diamond -> triangle -> line -> triangle -> trapezoid (4 robots)",
    "fig7a_channel": "Fig. 7a: two robots in formation through a channel between two walls",
    "fig7b_there_and_back": "Fig. 7b: two robots to a goal and back (a waypoint)",
    "fig8_two": "Fig. 8: two robots in formation to a goal",
    "fig8_three": "Fig. 8: three robots in a triangle to a goal",
    "u_trap": "a U-shaped trap in front of the goal (escape)",
    "cluttered_diamond": "a cluttered field crossed in a diamond",
    "corridor_switch": "a narrow corridor: triangle -> column and back, switched by waypoint",
    "goal_near_wall": "a goal 0.7 m from a wall (goal scaling)",
    "shell_post": "a post on a follower's path (shell + CBF)",
    "leader_failover": "a diamond with a waypoint (tests/test_failover.py kills its leader)",
}

Runner = Callable[[str], tuple[dict, Path]]


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory: pytest.TempPathFactory) -> Runner:
    """``fleet up`` a shipped scenario once per module; returns (summary, output folder)."""
    cache: dict[str, tuple[dict, Path]] = {}

    def run(name: str) -> tuple[dict, Path]:
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            cache[name] = (fleet_up(name, out), out)
        return cache[name]

    return run


_printed_header: list[bool] = []


def _row(name: str, s: dict) -> None:
    if not _printed_header:
        _printed_header.append(True)
        print(f"\n{'scenario':22s} {'success':7s} {'sim s':>6s} {'min clear m':>11s} {'RMS m':>6s} "
              f"{'coll':>4s} {'wall s':>6s}", end="")  # fmt: skip
    print(f"\n{name:22s} {s['success']!s:7s} {s['sim_s']:6.1f} {s['min_clearance_m']:11.3f} "
          f"{s['formation_rms_m']:6.3f} {s['collisions']:4d} {s['wall_s']:6.1f}", end=" ")  # fmt: skip


def test_every_scenario_file_is_listed_and_reproducible() -> None:
    files = {p.stem: p for p in SCENARIOS.glob("*.toml")}
    assert set(files) == set(SCENARIO_TABLE)
    for name, path in files.items():
        text = path.read_text()
        assert text.startswith("#"), f"{name}: starts with a comment saying what it reproduces"
        scn = load_scenario(path)
        assert scn.name == name
        assert scn.clock == "lockstep"
        assert "\nseed = " in text, f"{name}: fixed seed"


@pytest.mark.parametrize("name", list(SCENARIO_TABLE))
def test_scenario_succeeds_without_collision(fleet_run: Runner, name: str) -> None:
    s, out = fleet_run(name)
    _row(name, s)
    assert s["success"] is True, s
    assert s["end_reason"] == "goal"
    assert s["collisions"] == 0
    assert s["min_clearance_m"] > 0.1
    assert s["faults"] == 0
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]
    assert (out / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cbf_filter_is_what_saves_the_follower(fleet_run: Runner, tmp_path: Path) -> None:
    """shell_post: the paper-literal follower (eq. 13 shell alone, follower.cbf = false) runs into
    the post on its path; the default (shell + h-point CBF) passes it."""
    s, _ = fleet_run("shell_post")
    assert s["collisions"] == 0
    assert s["success"] is True
    variant = tmp_path / "shell_post_paper.toml"
    variant.write_text((SCENARIOS / "shell_post.toml").read_text() + "\n[follower]\ncbf = false\n")
    out = tmp_path / "paper"
    proc = run_fleet("up", str(variant), "--out", str(out), "--duration", "40")
    paper = json.loads((out / "summary.json").read_text())
    print(f"\nshell_post  default: collisions {s['collisions']}, min clearance {s['min_clearance_m']} m; "
          f"paper (cbf = false): collisions {paper['collisions']}, min clearance {paper['min_clearance_m']} m")
    assert proc.returncode == 3  # fleet up: a collision is a failed run
    assert paper["collisions"] >= 1
    assert paper["min_clearance_m"] < 0.01


def _log(path: Path) -> tuple[dict[int, dict[str, Pose]], list[Formation], list[AgentState], list[Event], list]:
    poses: dict[int, dict[str, Pose]] = defaultdict(dict)
    forms, states, events, requests = [], [], [], []
    for m in read_log(path):
        if m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            poses[p.tick][p.robot_id] = p
        elif m.topic.endswith("/formation"):
            forms.append(decode_as(m.data, Formation))
        elif m.topic.endswith("/state"):
            states.append(decode_as(m.data, AgentState))
        elif m.topic.endswith("/event"):
            events.append(decode_as(m.data, Event))
        elif m.topic.endswith("/formation/request"):
            requests.append(decode_as(m.data, FormationRequest))
    return dict(poses), sorted(forms, key=lambda f: f.tick), states, events, requests


def _slot_errors(poses: dict[str, Pose], f: Formation, t_ns: int, offset_m: float) -> dict[str, float]:
    lead = poses[f.leader_id]
    lp = (lead.x_m, lead.y_m, lead.theta_rad)
    return {rid: slot_error_m((poses[rid].x_m, poses[rid].y_m, poses[rid].theta_rad), lp, o, offset_m)
            for rid, o in current_offsets(f, t_ns).items()}  # fmt: skip


def _min_centre_distance(poses: dict[str, Pose]) -> float:
    ps = list(poses.values())
    return min(math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) for i, a in enumerate(ps) for b in ps[i + 1:])


def test_diamond_to_triangle_switch_from_the_log(fleet_run: Runner) -> None:
    """fig6: after the diamond -> triangle switch every follower is within 0.05 m of its new slot
    within 15 s, and no two robot centres ever come closer than 0.8 m (poses from run.mcap)."""
    _, out = fleet_run("fig6_transformations")
    poses, forms, *_ = _log(out / "run.mcap")
    names = [f.name for f in forms]
    assert names == ["diamond", "triangle", "line", "triangle", "trapezoid"]
    tri, nxt = forms[1], forms[2]
    assert tri.ramp_s == pytest.approx(8.0, abs=0.02)
    assert sorted(round(s.left_m, 9) for s in tri.slots) == [-1.0, 0.0, 1.0]
    assert all(s.forward_m == pytest.approx(-math.sqrt(3.0)) for s in tri.slots)
    settled = None
    for tick in range(tri.tick, nxt.tick):
        errs = _slot_errors(poses[tick], tri, 10**15, 0.2)  # from the new slots, the ramp's end points
        inside = max(errs.values()) < 0.05
        settled = (tick if settled is None else settled) if inside else None
    assert settled is not None, "the followers never settled in their triangle slots"
    assert (settled - tri.tick) * 0.1 <= 15.0
    closest = min(_min_centre_distance(p) for p in poses.values())
    print(f"\nfig6 diamond -> triangle: all within 0.05 m after {(settled - tri.tick) * 0.1:.1f} s "
          f"(ramp {tri.ramp_s:.1f} s); closest robot centres over the run {closest:.3f} m")
    assert closest > 0.8


OPERATOR = """# operator switch test: a diamond on a long straight run
name = "operator"
duration_s = 150
seed = 4
formation = "diamond"

[goal]
x_m = 40.0
y_m = 0.0

[[robots]]
id = "r0"
role = "leader"
x_m = 0.0
y_m = 0.0

[[robots]]
id = "r1"
role = "follower"
x_m = -0.907
y_m = 0.707

[[robots]]
id = "r2"
role = "follower"
x_m = -0.907
y_m = -0.707

[[robots]]
id = "r3"
role = "follower"
x_m = -1.614
y_m = 0.0
"""


def test_operator_requests_a_switch_while_the_fleet_runs(tmp_path: Path) -> None:
    """``fleet up --listen EP`` in the background, then ``fleet formation set triangle --connect EP``."""
    scn = tmp_path / "operator.toml"
    scn.write_text(OPERATOR)
    out = tmp_path / "run"
    ep = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--listen", ep],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        logs = [out / "logs" / f"r{i}.log" for i in range(4)]
        while not all(p.exists() and "up as" in p.read_text() for p in logs):
            assert up.poll() is None, up.communicate()[0]
            assert time.monotonic() < deadline, "the agents never came up"
            time.sleep(0.1)
        time.sleep(0.3)  # the world is ticking by now
        req = run_fleet("formation", "set", "triangle", "--connect", ep, timeout=60.0)
        assert req.returncode == 0, req.stdout + req.stderr
        assert "formation triangle: accepted by the world" in req.stdout
        text = up.communicate(timeout=120.0)[0]
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0, text
    poses, forms, _, events, requests = _log(out / "run.mcap")
    assert [f.name for f in forms] == ["diamond", "triangle"]
    tri = forms[1]
    assert tri.tick > 0  # applied while running, not before the first tick
    assert [r.name for r in requests] == ["triangle"]
    assert any(e.kind == "formation" and e.detail == "triangle" and e.tick == tri.tick for e in events)
    last = max(poses)
    assert last * 0.1 > tri.ramp_s + tri.tick * 0.1  # the run outlived the ramp
    errs = _slot_errors(poses[last], tri, last * 100_000_000, 0.2)
    assert max(errs.values()) < 0.1
    print(f"\noperator switch applied at tick {tri.tick} (t = {tri.tick * 0.1:.1f} s), ramp {tri.ramp_s:.1f} s")


POLE = """# stall recovery: a 3 cm pole on the leader's line, thinner than the gaps between sonar rays
name = "stall_pole"
duration_s = 60
seed = 5
formation = "line"

[goal]
x_m = 8.0
y_m = 0.0

[[robots]]
id = "r0"
role = "leader"
x_m = 0.0
y_m = 0.0

[[obstacles.circles]]
x_m = 3.0
y_m = 0.0
r_m = 0.03
"""


def test_stall_recovery_in_a_fleet_run(tmp_path: Path) -> None:
    """The leader's state messages: goal, then stall-recover (backing up), then goal again, done."""
    scn = tmp_path / "stall_pole.toml"
    scn.write_text(POLE)
    out = tmp_path / "run"
    proc = run_fleet("up", str(scn), "--out", str(out))
    summary = json.loads((out / "summary.json").read_text())
    assert proc.returncode == 3  # a stall is a contact
    assert summary["success"] is True
    assert summary["collisions"] >= 1
    poses, _, states, _, _ = _log(out / "run.mcap")
    seq = [s.behaviour for s in sorted(states, key=lambda s: s.tick) if s.robot_id == "r0"]
    compact = [b for i, b in enumerate(seq) if i == 0 or b != seq[i - 1]]
    assert compact[0] == "goal"
    k = compact.index("stall-recover")
    assert compact[k + 1] in ("goal", "avoid")
    assert compact[-1] == "done"
    first = seq.index("stall-recover")
    assert poses[first]["r0"].stalled
    backing = [poses[t]["r0"].v_mps for t in range(first, first + 50) if seq[t] == "stall-recover"]
    assert min(backing) == pytest.approx(-0.15)
