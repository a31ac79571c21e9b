"""Generated worlds: seeded, deterministic, and passable for the robot."""

from __future__ import annotations

import msgspec
import pytest

from evaluate import passability
from evaluate.suites import SUITES, world_of
from world.generate import KINDS, generate


def test_same_seed_same_world_other_seed_other_world() -> None:
    a, b = generate("dense", 7, 3, robots=3), generate("dense", 7, 3, robots=3)
    assert msgspec.json.encode(a) == msgspec.json.encode(b)
    assert msgspec.json.encode(generate("dense", 8, 3, robots=3)) != msgspec.json.encode(a)
    assert msgspec.json.encode(generate("dense", 7, 4, robots=3)) != msgspec.json.encode(a)


def test_dense_fields_are_as_the_issue_describes() -> None:
    """10 m deep fields of 0.15 m posts, 200-350 of them, walls on three sides, passage 0.37-0.6 m."""
    for i in range(10):
        w = generate("dense", 1, i)
        posts = w.scenario.obstacles.circles
        assert 200 <= len(posts) <= 350
        assert all(c.r_m == 0.075 and 2.0 <= c.x_m <= 12.0 for c in posts)
        assert len(w.scenario.obstacles.segments) == 3
        assert 0.37 <= w.passage_m <= 0.6


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_generated_world_is_passable(kind: str) -> None:
    """A grid search over the map inflated by the robot radius joins every robot's start to the
    goal, and the largest disc that gets through is at least as big as the carved passage says
    (less one cell of rasterisation), and never smaller than the robot plus a margin."""
    robots = (1, 2, 3, 4, 5)
    for i in range(10):
        w = generate(kind, 3, i, robots=robots[i % 5])
        r = passability.check(w.scenario)
        assert r["passable"], (kind, i)
        assert r["bottleneck_m"] >= min(w.passage_m, 1.5) - passability.CELL_M, (kind, i, r, w.passage_m)
        assert r["bottleneck_m"] >= 0.37 - passability.CELL_M


def test_the_ci_gate_suite_is_passable() -> None:
    for i in range(20):
        assert passability.check(world_of("ci", 2, i).scenario)["passable"], i


def test_a_blocked_world_is_found_impassable() -> None:
    """The check can fail: close the doorway and there is no way through."""
    w = generate("doorway", 3, 0)
    segs = (*w.scenario.obstacles.segments,
            msgspec.structs.replace(w.scenario.obstacles.segments[0], x1_m=7.0, y1_m=-4.0, x2_m=7.0, y2_m=4.0))
    x = max(s.x1_m for s in w.scenario.obstacles.segments[3:5])
    wall = msgspec.structs.replace(segs[-1], x1_m=x + 0.05, x2_m=x + 0.05)
    scn = msgspec.structs.replace(w.scenario, obstacles=msgspec.structs.replace(w.scenario.obstacles,
                                                                                segments=(*segs[:-1], wall)))
    assert not passability.check(scn)["passable"]


def test_every_suite_names_known_kinds() -> None:
    assert all(e.kind in KINDS and 1 <= e.robots <= 5 for es in SUITES.values() for e in es)
    assert len(SUITES["ci"]) == 10


@pytest.mark.parametrize("suite", ["dense", "walled", "corridor", "goalwall"])
def test_the_blocked_clearance_grid_is_exact_where_the_check_reads_it(suite: str) -> None:
    """clearance_grid measures each block against its nearby obstacles only: every cell within
    BOTTLENECK_MAX_M of an obstacle has exactly the clearance the whole set gives, every other reads above it."""
    import numpy as np

    from world.geometry import ObstacleSet, clearances

    for i in range(3):
        scn = world_of(suite, 2, i).scenario
        grid, x0, y0 = passability.clearance_grid(scn, 0.1)
        ny, nx = grid.shape
        gx, gy = np.meshgrid(x0 + 0.1 * np.arange(nx), y0 + 0.1 * np.arange(ny))
        o = scn.obstacles
        full = clearances(np.stack([gx.ravel(), gy.ravel()], axis=1),
                          ObstacleSet.from_map(o.circles, o.boxes, o.segments)).reshape(ny, nx)
        near = full <= passability.BOTTLENECK_MAX_M
        assert near.any() and (suite != "dense" or (~near).any())  # dense fields have open ground; walled ones not
        assert np.array_equal(grid[near], full[near]) and bool((grid[~near] > passability.BOTTLENECK_MAX_M).all())
