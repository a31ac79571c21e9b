"""The walled arena (world kind ``walled``, suites walled, walled-pair, walled-formations): walls all
round, a start box, a fence whose one gap is the world's narrowest passage, drawn from 0.37-0.60 m."""

from __future__ import annotations

import itertools
import math

import msgspec
import pytest

from evaluate import passability
from evaluate.suites import SUITES, world_of
from schemas.config import Scenario
from world.generate import ARENA_END_X_M, ARENA_HALF_W_M, BACK_X_M, generate, walled_layout


def _closed(scn: Scenario) -> bool:
    """The four arena walls are there, end to end (a closed rectangle round the course)."""
    h, b, e = ARENA_HALF_W_M, BACK_X_M, ARENA_END_X_M
    want = {((b, -h), (b, h)), ((b, h), (e, h)), ((b, -h), (e, -h)), ((e, -h), (e, h))}
    have = {((s.x1_m, s.y1_m), (s.x2_m, s.y2_m)) for s in scn.obstacles.segments}
    return want <= have


def test_walls_all_round_and_everything_inside() -> None:
    for i in range(6):
        scn = generate("walled", 4, i, robots=1 + i % 4).scenario
        assert _closed(scn), i
        inside = [(r.x_m, r.y_m) for r in scn.robots] + [(scn.goal.x_m, scn.goal.y_m)]
        inside += [(c.x_m, c.y_m) for c in scn.obstacles.circles]
        assert all(BACK_X_M < x < ARENA_END_X_M and abs(y) < ARENA_HALF_W_M for x, y in inside), i
        # the start box: the robots start inside it, behind its door
        assert all(x < 1.0 and abs(y) < 2.0 for x, y in inside[:len(scn.robots)]), i


def test_a_wall_missing_is_noticed() -> None:
    """The check above can fail: drop the end wall."""
    scn = generate("walled", 4, 0).scenario
    segs = tuple(s for s in scn.obstacles.segments if not (s.x1_m == s.x2_m == ARENA_END_X_M))
    assert not _closed(msgspec.structs.replace(scn, obstacles=msgspec.structs.replace(scn.obstacles, segments=segs)))


@pytest.mark.parametrize("robots", [1, 2, 4])
def test_narrowest_passage_is_the_drawn_one(robots: int) -> None:
    """The grid search's bottleneck (the largest disc that gets from the start to the goal) is the
    drawn passage radius, within one cell of rasterisation, and the radius lies in 0.37-0.60 m."""
    for i in range(robots, robots + 4):
        w = generate("walled", 5, i, robots=robots)
        assert 0.37 <= w.passage_m <= 0.60
        r = passability.check(w.scenario)
        assert r["passable"], i
        assert w.passage_m - passability.CELL_M <= r["bottleneck_m"] <= w.passage_m + 1e-3, (i, r, w.passage_m)


def test_the_fence_is_closed_but_for_its_gap() -> None:
    """Across the fence's x, the free intervals a robot (radius 0.25 m) fits through: only the gap."""
    for i in range(5):
        w = generate("walled", 6, i)
        lay = walled_layout(6, i)
        assert math.isclose(lay["p"], w.passage_m, abs_tol=1e-4)
        fence = sorted(c.y_m for c in w.scenario.obstacles.circles if c.x_m == round(lay["fence_x"], 4))
        edges = [-ARENA_HALF_W_M, *fence, ARENA_HALF_W_M]
        gaps = [(b - a - 2 * 0.075 + (0.075 if k == 0 else 0) + (0.075 if k == len(edges) - 2 else 0), a, b)
                for k, (a, b) in enumerate(itertools.pairwise(edges))]
        wide = [g for g in gaps if g[0] >= 0.5]
        assert len(wide) == 1, (i, wide)
        assert math.isclose(wide[0][0], 2 * lay["p"], abs_tol=1e-3)
        assert wide[0][1] < lay["gap_y"] < wide[0][2]


def test_suites() -> None:
    assert [e.robots for e in SUITES["walled"]] == [1]
    assert [e.robots for e in SUITES["walled-pair"]] == [2]
    assert [e.robots for e in SUITES["walled-formations"]] == [2, 3, 4]
    assert world_of("walled-formations", 2, 4).scenario.robots.__len__() == 3
