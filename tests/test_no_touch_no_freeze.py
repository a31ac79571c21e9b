"""Never plan through an obstacle, never freeze: the planner forbids the cells where the body would hold
an echo once its own path would cross one (a gap the margins shut stays a way), and the leader creeps
through a gap the APF holds it in front of."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agents import follower, leader, mapping, planner, safety, stall
from engine.lockstep import run_in_process
from evaluate.suites import world_of
from schemas.config import DriveLimits
from schemas.messages import Circle
from tests.test_follower import NO_ECHO, make_cfg, pose


def _grid(wall_ys: np.ndarray, x: float = 4.0) -> mapping.Grid:
    """A map of (0, 0) .. (8, 0) with a one-cell wall at ``x`` over ``wall_ys``."""
    g = mapping.new_grid([(0.0, 0.0), (8.0, 0.0)])
    lo = np.zeros((g.ny, g.nx))
    for y in wall_ys:
        lo[mapping.cell_of(g, x, float(y))] = 3.0
    lo.setflags(write=False)
    return mapping.with_logodds(g, lo)


def _cells_of(g: mapping.Grid, path: list[tuple[float, float]]) -> list[tuple[int, int]]:
    return [mapping.cell_of(g, x, y) for x, y, _ in planner._along(path, 0)]


def _min_echo_distance(g: mapping.Grid, path: list[tuple[float, float]]) -> float:
    occ = np.argwhere(mapping.occupied(g))
    return min(min(math.hypot(x - (g.x0_m + (j + 0.5) * 0.1), y - (g.y0_m + (i + 0.5) * 0.1)) for i, j in occ)
               for x, y, _ in planner._along(path, 0))


def test_a_wall_across_the_whole_map_is_not_planned_through() -> None:
    """The wall spans the grid: the old search (lethal cells merely dear) went through it. Now the path
    stops at the reachable cell nearest the goal, in front of the wall, never within the forbidden
    distance of an echo."""
    g = _grid(np.arange(-6.0, 6.0, 0.05))
    cost = planner.cost_map(g, 0.33, (), 0.29)
    path = planner.plan(g, cost, (0.0, 0.0), (8.0, 0.0))
    assert path and planner.partial(path, g, (8.0, 0.0))
    assert _min_echo_distance(g, path) >= 0.15
    assert 3.6 < path[-1][0] < 4.0 and abs(path[-1][1]) < 0.2  # just short of the wall, facing the goal
    assert not planner.partial(planner.plan(g, cost, (0.0, 0.0), (2.0, 0.0)), g, (2.0, 0.0))


def test_a_robot_pressed_against_a_wall_still_gets_a_path() -> None:
    """Its own cell is lethal (0.2 m from the wall's cells): it may leave through the lethal cells near it."""
    g = _grid(np.arange(-3.0, 3.0, 0.05))
    cost = planner.cost_map(g, 0.33, (), 0.29)
    assert cost[mapping.cell_of(g, 3.8, 0.0)] == planner.LETHAL_COST
    path = planner.plan(g, cost, (3.8, 0.0), (8.0, 0.0))
    assert path and not planner.partial(path, g, (8.0, 0.0))
    assert path[-1][0] > 7.9 and max(abs(y) for _, y in path) > 3.0  # round the wall's end, not through it


def test_a_gap_the_margins_shut_stays_a_way_a_wall_does_not() -> None:
    """A 0.5 m opening in a wall across the map (centre cells 0.25 m from the jambs' cells): shut under the
    hard margin (0.29 m) but no echo in the way, so the path goes through (at the lethal cost, as it
    always did), never within the forbidden 0.15 m of an echo; a whole wall is not gone through."""
    ys = np.arange(-6.0, 6.0, 0.05)
    g = _grid(ys[np.abs(ys) > 0.2])
    cost = planner.cost_map(g, 0.33, (), 0.29)
    path = planner.plan(g, cost, (0.0, 0.0), (8.0, 0.0))
    assert not planner.partial(path, g, (8.0, 0.0))
    assert any(cost[c] == planner.LETHAL_COST for c in _cells_of(g, path))
    assert _min_echo_distance(g, path) >= 0.15
    whole = _grid(ys)
    assert planner.partial(planner.plan(whole, planner.cost_map(whole, 0.33, (), 0.29), (0.0, 0.0), (8.0, 0.0)),
                           whole, (8.0, 0.0))


def test_swept_free_sees_remembered_echoes_and_map_cells() -> None:
    g = _grid(np.arange(-0.3, 0.3, 0.05), x=1.0)
    none = np.zeros(0)
    assert not leader.swept_free(0.0, 0.0, 2.0, 0.0, 1.2, none, none, g, 0.25)  # the map's wall ahead
    assert leader.swept_free(0.0, 0.0, 2.0, 0.0, 0.6, none, none, g, 0.25)  # short of it
    echo = np.array([0.5]), np.array([0.27])
    assert not leader.swept_free(0.0, 0.0, 2.0, 0.0, 0.6, *echo, g, 0.25)  # an echo beside the swept capsule
    assert leader.swept_free(0.0, 0.0, 0.0, 2.0, 0.2, *echo, g, 0.25)


@pytest.mark.parametrize("creep", [True, False])
def test_a_leader_held_in_a_gap_creeps_through(creep: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The leader starts in a 0.75 m gap between two posts 0.1 m ahead of its axle (the walled arena's
    walls round it, nothing else). Without the creep the two posts' repulsion holds it against the pull
    through the gap (0 m/s in avoid) and it is still at the start after 60 s; with it, it reaches the goal
    without a contact."""
    if not creep:
        monkeypatch.setattr(leader, "CREEP_AFTER_S", math.inf)
    w = world_of("walled", 11, 32).scenario
    posts = (Circle(x_m=0.1, y_m=0.45, r_m=0.075), Circle(x_m=0.1, y_m=-0.45, r_m=0.075))
    scn = msgspec.structs.replace(w, obstacles=msgspec.structs.replace(w.obstacles, circles=posts), duration_s=60.0)
    s = run_in_process(scn).summary
    assert s["collisions"] == 0
    assert bool(s["success"]) is creep, s
    if not creep:
        assert s["goal_distance_m"] > 13.5  # held where it started


def test_stall_recovery_does_not_drive_into_a_remembered_echo() -> None:
    """A forward manoeuvre (ARIA's drives blind for its first 25 cycles) stops at once when a remembered
    echo ahead is within HARD_M of the hull; without the memory it drives on."""
    rec = stall.start(stall.Recovery(index=2, fired_s=0.0), 1.0, 0.0, np.zeros(0), np.zeros(0))  # entry 3: (1, 0)
    assert stall.SEQUENCE[rec.index] == (1, 0)
    near = (np.array([0.0]), np.array([0.25 + stall.HARD_M - 0.01]))
    _, v, _ = stall.step(rec, 1.0, 0.0, np.zeros(0), np.zeros(0), 0.25, 0.8, near)
    assert v == 0.0
    _, v, _ = stall.step(rec, 1.0, 0.0, np.zeros(0), np.zeros(0), 0.25, 0.8)
    assert v == stall.SPEED_MPS


def test_the_brake_guard_limits_only_a_straight_way_into_a_point() -> None:
    """A point dead ahead with way s left before the body (and its margin) meets it: at most sqrt(2 a s);
    the same point beside the robot or behind it, a point the straight way passes by, or a robot turning
    in place, is not limited; off the wedge ahead the margin is the small side one (a creep past a post)."""
    r, a, none = 0.25, 0.6, np.zeros(0)
    way = 0.05

    def at(fwd: float, left: float) -> tuple[np.ndarray, np.ndarray]:
        return np.array([fwd]), np.array([left])

    ahead = at(r + safety.BRAKE_MARGIN_M + way, 0.0)
    assert safety.brake_guard(0.4, 0.0, 0.0, 0.0, *ahead, r, a) == pytest.approx(math.sqrt(2 * a * way))
    assert safety.brake_guard(0.1, 0.0, 0.0, 0.0, *ahead, r, a) == 0.1  # slow enough to brake in time
    assert safety.brake_guard(0.4, 0.0, 0.0, math.pi / 2, *ahead, r, a) == 0.4  # beside: driving past it
    assert safety.brake_guard(0.4, 0.0, 0.0, math.pi, *ahead, r, a) == 0.4  # behind
    assert safety.brake_guard(0.0, 0.0, 0.0, 0.0, *ahead, r, a) == 0.0  # turning in place
    assert safety.brake_guard(0.4, 0.0, 0.0, 0.0, none, none, r, a) == 0.4
    assert safety.brake_guard(0.4, 0.0, 0.0, 0.0, *at(0.3, r + 0.02), r, a) == 0.4  # passed by, 0.02 m off
    assert safety.brake_guard(0.4, 0.0, 0.0, 0.0, *at(0.2, r - 0.02), r, a) < 0.4  # the body would meet it
    assert safety.brake_guard(0.4, 0.0, 0.0, 0.0, *at(r + 0.01, 0.0), r, a) == 0.0  # within the margin


@pytest.mark.parametrize("guard", [True, False])
def test_a_leader_turning_toward_a_wall_end_it_saw_brakes_before_it(guard: bool, monkeypatch: pytest.MonkeyPatch,
                                                                    ) -> None:
    """Walled world 43 of seed 23: at 22 s the leader, back at the start box's door,
    turns toward the goal with the end of the door's jamb (a wall met end on: no sonar ray sees it) straight
    ahead; its sonar saw the jamb's face a few seconds before. Without the brake guard its body touches the
    jamb's end at 22.6 s; with it, it brakes short of what it saw."""
    if not guard:
        monkeypatch.setattr(leader, "brake_guard", lambda v, *_args: v)
    scn = msgspec.structs.replace(world_of("walled", 23, 43).scenario, duration_s=30.0)
    s = run_in_process(scn).summary
    assert (s["collisions"] == 0) is guard, s["collisions"]


def test_a_follower_brakes_for_an_echo_it_saw_and_no_longer_sees() -> None:
    """A follower heading for a slot far ahead, its sonar empty now, 0.33 m short of a point it saw half a
    second ago (0.08 m past its body's radius: no way left): it does not drive on; without that memory it
    does."""
    cfg = make_cfg(limits=DriveLimits(), goal=(5.0, 0.0))
    lead = pose(3.0, 0.0, 0.0, v=0.4)
    seen = np.array([[0.33], [0.0], [0.5]])
    seen.setflags(write=False)
    for near, moves in ((seen, False), (follower.initial_follower_state().near, True)):
        st = msgspec.structs.replace(follower.initial_follower_state(), near=near)
        slot = (-1.0, 0.0, 0.0, 0.0)
        _, v, _, _ = follower.follower_step(st, 1.0, 0.1, pose(0.0, 0.0, 0.0), lead, (lead,), NO_ECHO, slot, cfg)
        assert (v > 0.0) is moves, v
