"""Tests of agents.leader (sonar APF, goal scaling, vortex, escape, governor) and its helpers."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agents.apf import cluster_nearest, components, governor
from agents.leader import LeaderInfo, LeaderState, initial_leader_state, leader_step
from agents.sonar import SONAR_POSES, beam_points, update_memory
from fleetmath.drive import ideal
from schemas.config import AgentConfig, DriveLimits, FollowerParams, Goal, LeaderParams, SonarParams
from schemas.messages import Pose, SonarScan
from tests.refsim import integrate, scan_of

DT = 0.1
R = 0.25
Circles = list[tuple[float, float, float]]
Segments = list[tuple[float, float, float, float]]
FIG5: Circles = [(3.0, 0.3, 0.4), (5.5, -0.5, 0.5), (7.5, 0.6, 0.4)]
U_TRAP: Segments = [(5.0, -1.5, 5.0, 1.5), (3.0, 1.5, 5.0, 1.5), (3.0, -1.5, 5.0, -1.5)]


def make_cfg(goal: tuple[float, float], waypoints: tuple[tuple[float, float], ...] = (),
             **leader: object) -> AgentConfig:  # fmt: skip
    """Leader config with MobileSim limits, optional waypoints and LeaderParams overrides.

    These tests are about the paper's leader, the APF and its escape (``planner = false`` unless
    given): the planner on top of it is tested in tests/test_planner.py."""
    leader.setdefault("planner", False)
    return AgentConfig(
        robot_id="l", role="leader", leader_id="l", robots=("l",), dt_s=DT,
        goal=Goal(x_m=goal[0], y_m=goal[1]), robot_radius_m=R, limits=ideal(DriveLimits()),
        sonar=SonarParams(), leader=LeaderParams(**leader), follower=FollowerParams(),
        waypoints=tuple(Goal(x_m=x, y_m=y) for x, y in waypoints),
    )  # fmt: skip


def pose(x: float, y: float, th: float, v: float = 0.0, w: float = 0.0, rid: str = "l") -> Pose:
    """A Pose message for tests."""
    return Pose(tick=0, t_ns=0, robot_id=rid, x_m=x, y_m=y, theta_rad=th, v_mps=v, w_radps=w)






def segment_distance(px: float, py: float, x1: float, y1: float, x2: float, y2: float) -> float:
    """Distance from a point to a segment [m]."""
    ex, ey = x2 - x1, y2 - y1
    t = max(0.0, min(1.0, ((px - x1) * ex + (py - y1) * ey) / (ex * ex + ey * ey)))
    return math.hypot(px - x1 - t * ex, py - y1 - t * ey)


def simulate(
    circles: Circles,
    segments: Segments,
    goal: tuple[float, float],
    t_max: float,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    slots: tuple[tuple[float, float], ...] = (),
    waypoints: tuple[tuple[float, float], ...] = (),
    **leader: object,
) -> dict[str, object]:
    """Run the leader in a world of circles/segments until "done" or t_max [s]."""
    cfg = make_cfg(goal, waypoints, **leader)
    x, y, th = start
    st = initial_leader_state()
    clear, v_min, behaviours, t_done, cmds, path = math.inf, math.inf, set(), None, [], []
    for i in range(round(t_max / DT)):
        own = pose(x, y, th, st.v_prev_mps, st.w_prev_radps)
        st, v, w, info = leader_step(st, i * DT, DT, own, scan_of(x, y, th, circles, segments), slots, cfg)
        behaviours.add(info.behaviour)
        cmds.append((v, w))
        path.append((x, y, st.waypoint))
        v_min = min(v_min, v)
        if info.behaviour == "done":
            t_done = i * DT
            break
        x, y, th = integrate(x, y, th, v, w, DT)
        for cx, cy, r in circles:
            clear = min(clear, math.hypot(x - cx, y - cy) - r - R)
        for s in segments:
            clear = min(clear, segment_distance(x, y, *s) - R)
    return {"t_done": t_done, "clear": clear, "v_min": v_min, "behaviours": behaviours, "path": path,
            "pos": (x, y, th), "cmds": cmds, "goal_distance": math.hypot(goal[0] - x, goal[1] - y)}  # fmt: skip


def test_fig5_posts_reach_goal_without_contact() -> None:
    r = simulate(FIG5, [], (10.0, 0.0), 60.0)
    assert r["t_done"] is not None
    assert r["t_done"] < 60.0
    assert r["goal_distance"] <= 0.1
    assert r["clear"] > 0.1  # centre distance > R + r with margin
    assert r["v_min"] >= 0.0
    assert {"goal", "avoid", "done"} <= r["behaviours"]


def test_goal_scaling_reaches_goal_near_wall() -> None:
    wall = [(5.7, -3.0, 5.7, 3.0)]
    r = simulate([], wall, (5.0, 0.0), 40.0)
    assert r["t_done"] is not None
    assert r["t_done"] < 25.0
    assert r["clear"] > 0.3
    # The paper's field without scaling (and without the vortex) stalls short of that goal.
    r = simulate([], wall, (5.0, 0.0), 40.0, goal_scaling=False, vortex_kappa=0.0)
    assert r["t_done"] is None
    assert r["goal_distance"] > 0.1


def test_escape_leaves_u_trap() -> None:
    r = simulate([], U_TRAP, (8.0, 0.0), 140.0)
    assert r["t_done"] is not None
    assert "escape" in r["behaviours"]
    assert r["clear"] > 0.1
    assert r["v_min"] >= 0.0
    stuck = simulate([], U_TRAP, (8.0, 0.0), 60.0, escape=False)
    assert stuck["t_done"] is None
    assert stuck["pos"][0] < 5.0


def test_never_reverses_and_turns_in_place() -> None:
    r = simulate([], [], (-3.0, 0.0), 30.0, start=(0.0, 0.0, 0.0))
    assert r["t_done"] is not None
    assert r["v_min"] >= 0.0
    v, w = r["cmds"][5]
    assert v < 0.01
    assert w > 0.4


def test_governor_scales_with_slots_far_behind() -> None:
    slots = ((-4.0, 0.0), (-1.0, 1.0))
    v, w = governor(0.4, 0.3, slots, 0.8, 0.75, math.radians(100))
    sp = max(math.hypot(v - w * oy, w * ox) for ox, oy in slots)
    assert sp == pytest.approx(0.6)
    assert w / v == pytest.approx(0.3 / 0.4)
    assert governor(0.4, 0.05, slots, 0.8, 0.75, math.radians(100)) == (0.4, 0.05)
    v, w = governor(0.1, 1.7, (), 0.8, 0.75, math.radians(100))
    assert w == pytest.approx(0.8 * math.radians(100))
    assert v / w == pytest.approx(0.1 / 1.7)


def test_governor_in_leader_step() -> None:
    """Goal 90 deg to the left: with a slot 4 m behind, the turn rate is held to 0.6/4 rad/s."""
    slots = ((-4.0, 0.0),)
    free = simulate([], [], (0.0, 5.0), 3.0)
    gov = simulate([], [], (0.0, 5.0), 3.0, slots=slots)
    assert max(w for _, w in free["cmds"]) > 0.7
    speeds = [math.hypot(v, 4.0 * w) for v, w in gov["cmds"]]
    assert max(speeds) <= 0.6 + 1e-9
    assert max(speeds) > 0.55


def test_done_within_tolerance() -> None:
    cfg = make_cfg((1.0, 0.05))
    st = initial_leader_state()
    st, v, w, info = leader_step(st, 0.0, DT, pose(1.0, 0.0, 0.0), scan_of(1.0, 0.0, 0.0, []), (), cfg)
    assert isinstance(info, LeaderInfo)
    assert info.behaviour == "done"
    assert (v, w) == (0.0, 0.0)
    assert info.goal_distance_m == pytest.approx(0.05)
    assert info.nearest_obstacle_m == -1.0


def _fields(st: LeaderState) -> list[object]:
    return [np.array(getattr(st, f), dtype=object).tolist() for f in st.__struct_fields__]


def test_purity_and_determinism() -> None:
    cfg = make_cfg((10.0, 0.0))
    st = initial_leader_state()
    for i in range(5):
        x = 2.0 + 0.03 * i
        st, *_ = leader_step(st, i * DT, DT, pose(x, 0.0, 0.0, 0.3), scan_of(x, 0.0, 0.0, FIG5), (), cfg)
    before = _fields(st)
    args = (0.5, DT, pose(2.2, 0.0, 0.05, 0.3), scan_of(2.2, 0.0, 0.05, FIG5), ((-1.0, 0.0),), cfg)
    a = leader_step(st, *args)
    b = leader_step(st, *args)
    assert _fields(st) == before
    assert a[1:] == b[1:]
    assert _fields(a[0]) == _fields(b[0])
    assert a[3].behaviour == "avoid"
    assert 0.0 < a[3].nearest_obstacle_m < 1.0
    assert not a[0].memory.flags.writeable


def test_beam_points_geometry_and_validity() -> None:
    ranges = [5.0] * 16
    ranges[3], ranges[0], ranges[12] = 1.0, 0.05, 2.0  # 0.05 < min range: dropped
    scan = SonarScan(tick=0, t_ns=0, robot_id="l", ranges_m=tuple(ranges))
    px, py = beam_points(pose(1.0, 2.0, math.pi / 2), scan, (0, 3, 5, 12), 0.1, 5.0)
    sx, sy, a = SONAR_POSES[3]
    bx, by = sx + math.cos(a), sy + math.sin(a)
    by12 = SONAR_POSES[12][1] + 2.0 * math.sin(SONAR_POSES[12][2])
    assert px.tolist() == pytest.approx([1.0 - by, 1.0 - by12])
    assert py[0] == pytest.approx(2.0 + bx)
    # A return on another robot's body is ignored.
    other = pose(float(px[0]), float(py[0]) + 0.2, 0.0)
    px2, _ = beam_points(pose(1.0, 2.0, math.pi / 2), scan, (3,), 0.1, 5.0, (other,))
    assert px2.size == 0


def test_memory_expires_after_one_second() -> None:
    mem = np.zeros((3, 0))
    for k in range(15):
        mem = update_memory(mem, np.array([float(k)]), np.array([0.0]), k * DT, 1.0)
    assert mem.shape[1] == 10
    assert mem[0].tolist() == [float(k) for k in range(5, 15)]
    assert update_memory(mem, np.zeros(0), np.zeros(0), 10.0, 1.0).shape[1] == 0


def test_clusters_nearest_point_each_and_chaining() -> None:
    # Two posts 1.5 m apart: two clusters, the nearest point of each.
    mx = np.array([1.0, 1.1, 1.0, 1.0, 1.1])
    my = np.array([0.6, 0.7, -0.6, -0.7, -0.8])
    cl = cluster_nearest(0.0, 0.0, mx, my, 0.6, 1.2)
    assert [c[:2] for c in cl] == [(1.0, 0.6), (1.0, -0.6)] or [c[:2] for c in cl] == [(1.0, -0.6), (1.0, 0.6)]
    # A wall farther away linking both (points every 0.4 m) merges them into one cluster.
    wx = np.full(5, 1.5)
    wy = np.linspace(-0.8, 0.8, 5)
    cl = cluster_nearest(0.0, 0.0, np.concatenate((mx, wx)), np.concatenate((my, wy)), 0.6, 1.2)
    assert len(cl) == 1
    assert cl[0][2] == pytest.approx(math.hypot(1.0, 0.6))
    assert components(np.array([0.0, 0.5, 1.0, 3.0]), np.zeros(4), 0.6) == [0, 3]


def test_vortex_latch_holds_then_releases() -> None:
    """A wall squarely across the goal line: the leader picks a side and keeps it."""
    cfg = make_cfg((6.0, 0.0))
    wall = [(3.0, -2.0, 3.0, 2.0)]
    st, sides = initial_leader_state(), set()
    x, y, th = 1.6, 0.0, 0.0
    for i in range(40):
        st, v, w, _ = leader_step(st, i * DT, DT, pose(x, y, th), scan_of(x, y, th, [], wall), (), cfg)
        if st.vortex_side:
            sides.add(st.vortex_side)
        x, y, th = integrate(x, y, th, v, w, DT)
    assert len(sides) == 1
    for i in range(40, 70):  # nothing within rho0 any more: released after 2 s (+1 s memory)
        st, *_ = leader_step(st, i * DT, DT, pose(0.0, 0.0, math.pi), scan_of(0.0, 0.0, math.pi, []), (), cfg)
    assert st.vortex_side == 0


def test_stall_recover_backs_up_then_resumes() -> None:
    """A stall starts ARIA's sequence: BACK|TURN for 50 cycles, then the goal seeking resumes;
    a new stall within 5 s of the last start takes the next entry (FORWARD|TURN)."""
    cfg = make_cfg((10.0, 0.0))
    wall = [(0.6, -2.0, 0.6, 2.0)]  # touching wall ahead; free space behind and to the right
    st, x, y, th = initial_leader_state(), 0.0, 0.0, 0.0
    seen = []
    for i in range(60):
        own = Pose(tick=i, t_ns=0, robot_id="l", x_m=x, y_m=y, theta_rad=th, v_mps=0.0, w_radps=0.0, stalled=i < 1)
        st, v, w, info = leader_step(st, i * DT, DT, own, scan_of(x, y, th, [], wall), (), cfg)
        seen.append((info.behaviour, v, w, st.stall.index))
        x, y, th = integrate(x, y, th, v, w, DT)
        if i == 49:
            th_end = th
    assert [b for b, *_ in seen[:50]] == ["stall-recover"] * 50
    assert seen[49][3] == 0
    assert min(v for _, v, _, _ in seen[:50]) == pytest.approx(-0.15)
    assert seen[50][0] in ("goal", "avoid")
    assert abs(th_end) == pytest.approx(math.radians(45.0), abs=math.radians(3.5))
    own = Pose(tick=60, t_ns=0, robot_id="l", x_m=x, y_m=y, theta_rad=th, v_mps=0.0, w_radps=0.0, stalled=True)
    st, v, w, info = leader_step(st, 4.9, DT, own, scan_of(x, y, th, [], wall), (), cfg)
    assert info.behaviour == "stall-recover"
    assert st.stall.index == 1
    assert st.stall.move == 1
    off = make_cfg((10.0, 0.0), stall_recover=False)
    st, *_ = leader_step(initial_leader_state(), 0.0, DT, own, scan_of(x, y, th, [], wall), (), off)
    assert st.stall.count == 0


def test_waypoints_are_passed_at_speed_then_the_goal_is_reached() -> None:
    """Waypoints are targets in order, passed within waypoint_tolerance_m without slowing down
    (the quadratic well of d_slow is for the final goal only); the goal ends the run."""
    r = simulate(FIG5, [], (10.0, 0.0), 120.0, waypoints=((5.0, 2.5), (8.0, -2.0)))
    assert r["t_done"] is not None
    assert r["goal_distance"] <= 0.1
    assert r["clear"] > 0.1
    wps = [k for *_, k in r["path"]]
    assert wps == sorted(wps)
    assert wps[-1] == 2
    for k, (wx, wy) in enumerate(((5.0, 2.5), (8.0, -2.0)), start=1):
        i = wps.index(k)
        x, y, _ = r["path"][i]
        assert math.hypot(x - wx, y - wy) <= 0.3 + 0.05
        v_there = r["cmds"][i - 1][0]
        assert v_there > 0.3  # still near cruise speed when it passes
    assert "done" in r["behaviours"]


def test_a_waypoint_is_never_done_and_escape_resets_on_a_new_target() -> None:
    cfg = make_cfg((10.0, 0.0), ((1.0, 0.0),))
    st = initial_leader_state()
    st, _, _, info = leader_step(st, 0.0, DT, pose(0.95, 0.0, 0.0), scan_of(0.95, 0.0, 0.0, []), (), cfg)
    assert st.waypoint == 1  # within 0.3 m: passed
    assert info.behaviour == "goal"
    assert info.goal_distance_m == pytest.approx(9.05)  # reported to the final goal
    st = msgspec.structs.replace(initial_leader_state(), mode="wall", d_hit_m=3.0, wall_side=1)
    st, *_ = leader_step(st, 0.0, DT, pose(0.95, 0.0, 0.0), scan_of(0.95, 0.0, 0.0, []), (), cfg)
    assert st.mode == "apf"


def test_stall_refire_window_counts_from_the_last_active_cycle() -> None:
    """ARIA sets myLastFired on every cycle of a running manoeuvre: a stall 4 s after a 5 s
    manoeuvre ended takes the next entry, one 6 s after it restarts the sequence."""
    from agents.stall import Recovery, start, step

    none = np.zeros(0)
    rec = start(Recovery(), 0.0, 0.0, none, none)
    t = 0.0
    while rec.count:
        rec, *_ = step(rec, t, 0.0, none, none, R, 1.0)
        t += DT
    assert rec.fired_s == pytest.approx(4.9)
    assert start(rec, 4.9 + 4.0, 0.0, none, none).index == 1
    assert start(rec, 4.9 + 6.0, 0.0, none, none).index == 0


def test_stall_translation_is_decided_every_cycle() -> None:
    """BACK stops while a reading behind is 0-225 mm beyond the hull (second half of the cycles
    only) and resumes when it clears, as ARIA's doit() re-evaluates both parts every cycle."""
    from agents.stall import SEQUENCE, Recovery, step

    rec = Recovery(index=2, count=20, fired_s=0.0, move=SEQUENCE[2][0], turning=False)
    behind = (np.array([math.pi]), np.array([R + 0.1]))
    rec2, v, _ = step(rec, 0.1, 0.0, *behind, R, 1.0)
    assert (v, rec2.count) == (0.0, 0)  # no turn part either: the manoeuvre ends
    rec = Recovery(index=6, count=20, fired_s=0.0, move=-1, turning=True, target_rad=1.0)
    rec2, v, w = step(rec, 0.1, 0.0, *behind, R, 1.0)
    assert v == 0.0
    assert w > 0.0
    rec3, v, _ = step(rec2, 0.2, 0.0, np.zeros(0), np.zeros(0), R, 1.0)
    assert v == pytest.approx(-0.15)
    assert rec3.count == rec2.count - 1


def test_other_squads_robots_repel_the_leader_from_their_bodies() -> None:
    """robot_clusters: the nearest point of each other squad's body, its distance from our centre."""
    from agents.leader import robot_clusters

    own = Pose(tick=0, t_ns=0, robot_id="a0", x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0, w_radps=0.0)
    other = Pose(tick=0, t_ns=0, robot_id="b0", x_m=1.0, y_m=0.0, theta_rad=3.14, v_mps=0.3, w_radps=0.0)
    [(x, y, d)] = robot_clusters(own, (other,), 0.25)
    assert (x, y, d) == (0.75, 0.0, 0.75)
    assert robot_clusters(own, (), 0.25) == []
