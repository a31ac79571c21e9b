"""Is a generated world passable for the robot? A grid search over the map inflated by the radius.

Independent of the generator: the obstacles are rasterised at ``cell_m``, every free cell gets its
exact clearance (``world.geometry.clearances``), and the start is joined to the goal over the cells
whose clearance is at least the robot radius (8-connected). The bottleneck is the largest clearance
c for which such a path exists (the radius of the largest disc that can get through), and the
shortest path length at the robot radius is the reference for path efficiency.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from schemas.config import Scenario
from world.geometry import ObstacleSet, clearances

CELL_M = 0.05


MAX_WORK = 3e7
"""``work`` above which a scenario file's run skips the check (a large imported map: seconds per run)."""


def _bounds(scn: Scenario) -> tuple[float, float, float, float]:
    """The course's bounding box (robots, goal, walls and boxes) with a 1 m margin: x0, x1, y0, y1."""
    xs = [r.x_m for r in scn.robots] + [scn.goal.x_m]
    ys = [r.y_m for r in scn.robots] + [scn.goal.y_m]
    for s in scn.obstacles.segments:
        xs += [s.x1_m, s.x2_m]
        ys += [s.y1_m, s.y2_m]
    for b in scn.obstacles.boxes:  # an imported grid's walls (the generated worlds have none)
        xs += [b.x_min_m, b.x_max_m]
        ys += [b.y_min_m, b.y_max_m]
    return min(xs) - 1.0, max(xs) + 1.0, min(ys) - 1.0, max(ys) + 1.0


def work(scn: Scenario, cell_m: float = CELL_M) -> float:
    """Cells of the grid times obstacles: what ``check`` costs (about 0.15 s per million)."""
    x0, x1, y0, y1 = _bounds(scn)
    o = scn.obstacles
    return ((x1 - x0) / cell_m + 1) * ((y1 - y0) / cell_m + 1) * (len(o.circles) + len(o.boxes) + len(o.segments) + 1)


BOTTLENECK_MAX_M = 2.0
"""The widest bottleneck :func:`bottleneck` reports [m] (its search's upper end)."""
BLOCK = 16
"""clearance_grid works in blocks of this many cells a side, each against the obstacles near it only."""


def _near(lo: np.ndarray, hi: np.ndarray, x0: float, x1: float, y0: float, y1: float, cap: float) -> np.ndarray:
    """Which boxes [lo, hi] (rows of (x, y)) come within ``cap`` of the box [x0, x1] x [y0, y1]."""
    gx = np.maximum(np.maximum(lo[:, 0] - x1, x0 - hi[:, 0]), 0.0)
    gy = np.maximum(np.maximum(lo[:, 1] - y1, y0 - hi[:, 1]), 0.0)
    return gx * gx + gy * gy <= cap * cap


def clearance_grid(scn: Scenario, cell_m: float = CELL_M) -> tuple[np.ndarray, float, float]:
    """Clearance [m] of every cell centre of the course's bounding box; (grid[iy, ix], x0, y0).

    Exact up to BOTTLENECK_MAX_M: a cell farther than that from every obstacle may read any value above it
    (inf), which is all :func:`check` needs (every clearance it compares is below it). Each block of
    BLOCK x BLOCK cells is measured against the obstacles whose bounding box comes within that distance
    of the block only, so a field of posts costs its neighbourhoods, not cells times obstacles.
    """
    o = scn.obstacles
    x0, x1, y0, y1 = _bounds(scn)
    nx, ny = int((x1 - x0) / cell_m) + 1, int((y1 - y0) / cell_m) + 1
    xs, ys = x0 + cell_m * np.arange(nx), y0 + cell_m * np.arange(ny)
    circles = list(o.circles)
    c_lo = np.array([(c.x_m - c.r_m, c.y_m - c.r_m) for c in circles]).reshape(-1, 2)
    c_hi = np.array([(c.x_m + c.r_m, c.y_m + c.r_m) for c in circles]).reshape(-1, 2)
    boxes = list(o.boxes)
    b_lo = np.array([(b.x_min_m, b.y_min_m) for b in boxes]).reshape(-1, 2)
    b_hi = np.array([(b.x_max_m, b.y_max_m) for b in boxes]).reshape(-1, 2)
    segs = list(o.segments)
    s_lo = np.array([(min(w.x1_m, w.x2_m), min(w.y1_m, w.y2_m)) for w in segs]).reshape(-1, 2)
    s_hi = np.array([(max(w.x1_m, w.x2_m), max(w.y1_m, w.y2_m)) for w in segs]).reshape(-1, 2)
    cap = BOTTLENECK_MAX_M + cell_m
    grid = np.full((ny, nx), np.inf)
    for iy in range(0, ny, BLOCK):
        by = ys[iy:iy + BLOCK]
        for ix in range(0, nx, BLOCK):
            bx = xs[ix:ix + BLOCK]
            box = (float(bx[0]), float(bx[-1]), float(by[0]), float(by[-1]), cap)
            near_c, near_b, near_s = _near(c_lo, c_hi, *box), _near(b_lo, b_hi, *box), _near(s_lo, s_hi, *box)
            if not (near_c.any() or near_b.any() or near_s.any()):
                continue
            obs = ObstacleSet.from_map([c for c, k in zip(circles, near_c, strict=True) if k],
                                       [b for b, k in zip(boxes, near_b, strict=True) if k],
                                       [w for w, k in zip(segs, near_s, strict=True) if k])
            gx, gy = np.meshgrid(bx, by)
            pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
            grid[iy:iy + BLOCK, ix:ix + BLOCK] = clearances(pts, obs).reshape(len(by), len(bx))
    return grid, x0, y0


def _cell(x: float, y: float, x0: float, y0: float, cell_m: float) -> tuple[int, int]:
    return round((y - y0) / cell_m), round((x - x0) / cell_m)


def connected(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether cells a and b are in one 8-connected component of ``free``."""
    from scipy import ndimage  # here: its import costs every fleet command's start-up (the parser reaches this module)

    if not (free[a] and free[b]):
        return False
    lab, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    return bool(lab[a] == lab[b])


def bottleneck(grid: np.ndarray, a: tuple[int, int], b: tuple[int, int], lo: float = 0.0,
               hi: float = BOTTLENECK_MAX_M) -> float:
    """The largest clearance c [m] such that a and b are joined over cells of clearance >= c."""
    if not connected(grid >= lo, a, b):
        return lo
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if connected(grid >= mid, a, b) else (lo, mid)
    return lo


def shortest_path_m(free: np.ndarray, a: tuple[int, int], b: tuple[int, int], cell_m: float) -> float:
    """Length [m] of the shortest 8-connected path over ``free`` cells (A*), inf if none."""
    ny, nx = free.shape
    steps = [(dy, dx, math.hypot(dy, dx) * cell_m) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    best = {a: 0.0}
    heap = [(0.0, 0.0, a)]
    while heap:
        _, g, c = heapq.heappop(heap)
        if c == b:
            return g
        if g > best.get(c, math.inf):
            continue
        for dy, dx, w in steps:
            n = (c[0] + dy, c[1] + dx)
            if 0 <= n[0] < ny and 0 <= n[1] < nx and free[n] and g + w < best.get(n, math.inf):
                best[n] = g + w
                h = math.hypot(n[0] - b[0], n[1] - b[1]) * cell_m
                heapq.heappush(heap, (g + w + h, g + w, n))
    return math.inf


def check(scn: Scenario, cell_m: float = CELL_M) -> dict[str, float | bool]:
    """Passability of ``scn`` for its robots: passable, bottleneck radius [m], shortest path [m].

    The start is the leader's; every robot's start must be joined to the goal too.
    """
    grid, x0, y0 = clearance_grid(scn, cell_m)
    r = scn.robot_radius_m
    goal = _cell(scn.goal.x_m, scn.goal.y_m, x0, y0, cell_m)
    starts = [_cell(rb.x_m, rb.y_m, x0, y0, cell_m) for rb in scn.robots]
    free = grid >= r
    ok = all(connected(free, s, goal) for s in starts)
    neck = bottleneck(grid, starts[0], goal)
    length = shortest_path_m(free, starts[0], goal, cell_m) if ok else math.inf
    return {"passable": ok, "bottleneck_m": round(neck, 3), "shortest_m": round(length, 3)}
