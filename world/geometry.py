"""Planar geometry of the world: angle wrapping, vectorised ray casting and clearance.

Obstacles are precomputed once into an :class:`ObstacleSet`: read-only numpy arrays for the
vectorised ray cast and clearance, plus plain tuples with bounding boxes for fast scalar
queries near one point. Ray casting treats a box as its four edges plus an inside test;
clearance uses the exact signed distance of each shape. Lengths in metres, angles in radians,
world frame x right, y up, CCW positive.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fleetmath.angles import wrap
from fleetmath.shapes import box_clearance, circle_clearance, segment_clearance
from schemas.messages import Box, Circle, Segment
from world.spatial import BoxGrid, box_grid

__all__ = [
    "ObstacleSet",
    "clearance",
    "clearance_near",
    "clearances",
    "near_shapes",
    "near_shapes_many",
    "ray_cast",
    "ray_cast_xy",
    "shape_clearance",
    "wrap_angle",
]

SHAPE_CELL_M = 1.0
"""Cell side of the obstacle grid of the scalar queries (:func:`near_shapes`) [m]."""
SCAN_MAX_SHAPES = 32
"""With at most this many obstacles :func:`near_shapes` scans them all (cheaper than the grid)."""
_CIRCLE, _BOX, _SEGMENT = 0, 1, 2

Shape = tuple[int, float, float, float, float, float, float, float, float]
"""(kind, bb_x_min, bb_y_min, bb_x_max, bb_y_max, p0, p1, p2, p3): one obstacle for scalar queries.
Circle p = (x, y, r, 0); box p = (x_min, y_min, x_max, y_max); segment p = (x1, y1, ex, ey)."""


wrap_angle = wrap
"""Wrap an angle [rad] to (-pi, pi] (``fleetmath.angles.wrap``: one implementation for world and agents)."""


def _frozen(rows: list[tuple[float, ...]], width: int) -> np.ndarray:
    """A read-only float64 array of shape (len(rows), width)."""
    arr = np.array(rows, dtype=np.float64).reshape(len(rows), width)
    arr.setflags(write=False)
    return arr


def _shapes(cs: list[tuple[float, ...]], bs: list[tuple[float, ...]], ss: list[tuple[float, ...]]) -> tuple[Shape, ...]:
    """The scalar-query tuples of all obstacles (circles, then boxes, then segments)."""
    out: list[Shape] = [(_CIRCLE, x - r, y - r, x + r, y + r, x, y, r, 0.0) for x, y, r in cs]
    out += [(_BOX, x0, y0, x1, y1, x0, y0, x1, y1) for x0, y0, x1, y1 in bs]
    out += [
        (_SEGMENT, min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1), x0, y0, x1 - x0, y1 - y0)
        for x0, y0, x1, y1 in ss
    ]
    return tuple(out)


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """Obstacles precomputed once per map; build it with :meth:`from_map`.

    Attributes:
        circles: (C, 3) rows of (x, y, r) [m].
        boxes: (B, 4) rows of (x_min, y_min, x_max, y_max) [m].
        segments: (S, 4) rows of (x1, y1, x2, y2) [m]: the thin walls only.
        ray_segments: (S + 4B, 4) the walls plus the four edges of every box, as (x1, y1, ex, ey)
            with (ex, ey) = (x2 - x1, y2 - y1) [m], for ray casting.
        shapes: every obstacle as a :data:`Shape` tuple, for scalar queries.
        grids: spatial indexes built on first use (:meth:`shape_grid`, ``world.sonar``), by key.
    """

    circles: np.ndarray
    boxes: np.ndarray
    segments: np.ndarray
    ray_segments: np.ndarray
    shapes: tuple[Shape, ...]
    grids: dict[object, Any] = field(default_factory=dict, repr=False)

    def shape_grid(self) -> BoxGrid:
        """The grid of :attr:`shapes` by bounding box (cells of :data:`SHAPE_CELL_M`), built once."""
        g: BoxGrid | None = self.grids.get("shapes")
        if g is None:
            g = self.grids["shapes"] = box_grid([s[1:5] for s in self.shapes], SHAPE_CELL_M)
        return g

    @classmethod
    def from_map(
        cls,
        circles: Iterable[Circle] = (),
        boxes: Iterable[Box] = (),
        segments: Iterable[Segment] = (),
    ) -> ObstacleSet:
        """Build the set from the wire/config obstacle tuples.

        Args:
            circles: posts.
            boxes: axis-aligned boxes.
            segments: thin walls.

        Returns:
            The precomputed obstacle set.
        """
        cs = [(float(c.x_m), float(c.y_m), float(c.r_m)) for c in circles]
        bs = [(float(b.x_min_m), float(b.y_min_m), float(b.x_max_m), float(b.y_max_m)) for b in boxes]
        ss = [(float(s.x1_m), float(s.y1_m), float(s.x2_m), float(s.y2_m)) for s in segments]
        edges = list(ss)
        for x0, y0, x1, y1 in bs:
            edges += [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]
        rays = [(a, b, c - a, d - b) for a, b, c, d in edges]
        return cls(_frozen(cs, 3), _frozen(bs, 4), _frozen(ss, 4), _frozen(rays, 4), _shapes(cs, bs, ss))


def _ray_circles(
    out: np.ndarray,
    ox: np.ndarray,
    oy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    circles: np.ndarray,
    mask: np.ndarray | None,
) -> None:
    """Write the distance to each circle into ``out`` (N, M): inf on a miss, 0 if inside.

    Where ``mask`` (N, M) is False the circle is ignored.
    """
    fx = ox - circles[:, 0]
    fy = oy - circles[:, 1]
    b = fx * dx + fy * dy
    c = fx * fx + fy * fy - circles[:, 2] * circles[:, 2]
    t = -b - np.sqrt(b * b - c)  # nan when the line misses the circle
    hit, inside = t >= 0.0, c < 0.0
    if mask is not None:
        hit &= mask
        inside &= mask
    np.copyto(out, t, where=hit)
    np.copyto(out, 0.0, where=inside)


def _ray_segments(
    out: np.ndarray, ox: np.ndarray, oy: np.ndarray, dx: np.ndarray, dy: np.ndarray, segs: np.ndarray
) -> None:
    """Write the distance to each segment into ``out`` (N, S): inf on a miss or when parallel."""
    ex, ey = segs[:, 2], segs[:, 3]
    wx = segs[:, 0] - ox
    wy = segs[:, 1] - oy
    inv = 1.0 / (dx * ey - dy * ex)  # inf when parallel: t and u become inf or nan
    t = (wx * ey - wy * ex) * inv
    u = (wx * dy - wy * dx) * inv
    np.copyto(out, t, where=(t >= 0.0) & (u >= 0.0) & (u <= 1.0))


def ray_cast_xy(
    ox: np.ndarray,
    oy: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    max_range: float,
    obstacles: ObstacleSet,
    extra_circles: np.ndarray | None = None,
    extra_mask: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`ray_cast` on (N, 1) column arrays of origin and direction components (no copies).

    Returns:
        (N,) distances [m]; 0 when the origin is inside an obstacle, inf when nothing is hit
        within ``max_range``.
    """
    n, circles, segs, bx = len(ox), obstacles.circles, obstacles.ray_segments, obstacles.boxes
    nstat, mask = len(circles), None
    if extra_circles is not None and len(extra_circles):
        circles = np.concatenate((circles, extra_circles))
        if extra_mask is not None:
            mask = np.ones((n, len(circles)), dtype=bool)
            mask[:, nstat:] = extra_mask
    nc, ns = len(circles), len(segs)
    out = np.full((n, nc + ns), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if nc:
            _ray_circles(out[:, :nc], ox, oy, dx, dy, circles, mask)
        if ns:
            _ray_segments(out[:, nc:], ox, oy, dx, dy, segs)
    best = out.min(axis=1) if nc + ns else np.full(n, np.inf)
    if len(bx):
        inside = (ox > bx[:, 0]) & (ox < bx[:, 2]) & (oy > bx[:, 1]) & (oy < bx[:, 3])
        np.copyto(best, 0.0, where=inside.any(axis=1))
    np.copyto(best, np.inf, where=best > max_range)
    return best


def ray_cast(
    origins: np.ndarray,
    dirs: np.ndarray,
    max_range: float,
    obstacles: ObstacleSet,
    extra_circles: np.ndarray | None = None,
    extra_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Distance from each ray origin to its first hit, vectorised over rays x obstacles.

    Args:
        origins: (N, 2) ray origins [m].
        dirs: (N, 2) unit directions.
        max_range: hits farther than this are ignored [m].
        obstacles: the static obstacles.
        extra_circles: optional (M, 3) extra circles (x, y, r) [m], e.g. other robots' bodies.
        extra_mask: optional (N, M) bool, False where ray n must ignore extra circle m.

    Returns:
        (N,) distances [m]; 0 when the origin is inside an obstacle, inf when nothing is hit
        within ``max_range``.
    """
    return ray_cast_xy(
        origins[:, 0:1], origins[:, 1:2], dirs[:, 0:1], dirs[:, 1:2], max_range, obstacles, extra_circles, extra_mask
    )


def _norm(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Element-wise sqrt(dx^2 + dy^2) with IEEE-exact operations (np.hypot is not in the contract)."""
    return np.sqrt(dx * dx + dy * dy)


def clearances(points: np.ndarray, obstacles: ObstacleSet) -> np.ndarray:
    """Distance from each point to the nearest obstacle surface, vectorised.

    Args:
        points: (P, 2) points [m].
        obstacles: the static obstacles.

    Returns:
        (P,) signed distances [m]: negative inside a circle or box, 0 on a wall; inf when the
        set is empty.
    """
    px, py = points[:, 0:1], points[:, 1:2]
    best = np.full(len(points), np.inf)
    c = obstacles.circles
    if len(c):
        best = np.minimum(best, (_norm(px - c[:, 0], py - c[:, 1]) - c[:, 2]).min(axis=1))
    b = obstacles.boxes
    if len(b):
        qx = np.maximum(b[:, 0] - px, px - b[:, 2])
        qy = np.maximum(b[:, 1] - py, py - b[:, 3])
        d = _norm(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
        best = np.minimum(best, d.min(axis=1))
    s = obstacles.segments
    if len(s):
        ex, ey = s[:, 2] - s[:, 0], s[:, 3] - s[:, 1]
        len2 = ex * ex + ey * ey
        wx, wy = px - s[:, 0], py - s[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.clip(np.where(len2 > 0.0, (wx * ex + wy * ey) / len2, 0.0), 0.0, 1.0)
        best = np.minimum(best, _norm(wx - u * ex, wy - u * ey).min(axis=1))
    return best


def shape_clearance(s: Shape, x: float, y: float) -> float:
    """Signed distance from (x, y) [m] to one obstacle surface [m] (negative inside; ``fleetmath.shapes``)."""
    kind = s[0]
    if kind == _CIRCLE:
        return circle_clearance(x, y, s[5], s[6], s[7])
    if kind == _BOX:
        return box_clearance(x, y, s[5], s[6], s[7], s[8])
    return segment_clearance(x, y, s[5], s[6], s[7], s[8])


def near_shapes(x: float, y: float, q: float, obstacles: ObstacleSet) -> list[Shape]:
    """The obstacles whose bounding box comes within ``q`` [m] of (x, y) [m] (per axis).

    Every obstacle whose surface is closer than ``q`` is included (conservative test). The result
    is the same list, in obstacle order, whether it comes from the grid or from a scan of all.
    """
    shapes = obstacles.shapes
    if len(shapes) > SCAN_MAX_SHAPES:
        pad = 1e-9 * (1.0 + abs(x) + abs(y) + q)  # x - q <= s3 vs s1 - q <= x: rounding slack only
        ids = obstacles.shape_grid().query(x - q - pad, y - q - pad, x + q + pad, y + q + pad)
        if ids is not None:
            shapes = tuple(shapes[k] for k in ids)
    return [s for s in shapes if s[1] - q <= x <= s[3] + q and s[2] - q <= y <= s[4] + q]


def _cell_span(g: BoxGrid, ax: np.ndarray, ay: np.ndarray, aq: np.ndarray) -> tuple[np.ndarray, ...]:
    """For points (ax, ay) with reach aq: whether each one's reach lies within 2 x 2 cells of ``g`` (and is
    finite), and those cells' first and last column and row (i0, j0, i1, j1; 0 where it does not)."""
    pad = aq + 1e-9 * (1.0 + np.abs(ax) + np.abs(ay) + aq)
    with np.errstate(invalid="ignore"):
        lo = np.floor((ax - pad - g.x0) / g.cell), np.floor((ay - pad - g.y0) / g.cell)
        hi = np.floor((ax + pad - g.x0) / g.cell), np.floor((ay + pad - g.y0) / g.cell)
        few = ((hi[0] - lo[0] <= 1.0) & (hi[1] - lo[1] <= 1.0) & np.isfinite(pad) & (np.abs(lo[0]) < 1e15)
               & (np.abs(lo[1]) < 1e15))
    i0, j0, i1, j1 = (np.where(few, v, 0.0).astype(np.int64) for v in (*lo, *hi))
    return few, i0, j0, i1, j1


def near_shapes_many(
    xs: list[float], ys: list[float], qs: list[float], obstacles: ObstacleSet
) -> list[list[Shape]]:
    """:func:`near_shapes` of many points at once (the same lists), the grid cells found in one pass."""
    shapes = obstacles.shapes
    if len(shapes) <= SCAN_MAX_SHAPES or len(xs) < 8:
        return [near_shapes(x, y, q, obstacles) for x, y, q in zip(xs, ys, qs, strict=True)]
    g = obstacles.shape_grid()
    span = _cell_span(g, *(np.array(v, dtype=np.float64) for v in (xs, ys, qs)))
    few, i0, j0, i1, j1 = (v.tolist() for v in span)
    get, big = g.buckets.get, g.big
    out: list[list[Shape]] = []
    for k, (x, y, q) in enumerate(zip(xs, ys, qs, strict=True)):
        if not few[k]:
            out.append(near_shapes(x, y, q, obstacles))
            continue
        if i0[k] == i1[k] and j0[k] == j1[k] and not big:
            ids: Iterable[int] = get((i0[k], j0[k]), ())
        else:
            found = set(big)
            for key in {(i0[k], j0[k]), (i1[k], j0[k]), (i0[k], j1[k]), (i1[k], j1[k])}:
                found.update(get(key, ()))
            ids = sorted(found)
        out.append([s for s in (shapes[m] for m in ids)
                    if s[1] - q <= x <= s[3] + q and s[2] - q <= y <= s[4] + q])
    return out


def clearance_near(x: float, y: float, q: float, obstacles: ObstacleSet) -> float:
    """Clearance of (x, y) [m], exact when it is below ``q`` [m]; otherwise some value >= q or inf."""
    return min((shape_clearance(s, x, y) for s in near_shapes(x, y, q, obstacles)), default=math.inf)


def clearance(point: tuple[float, float], obstacles: ObstacleSet) -> float:
    """Distance from one point to the nearest obstacle surface.

    Args:
        point: (x, y) [m].
        obstacles: the static obstacles.

    Returns:
        Signed distance [m]: negative inside a circle or box, 0 on a wall; inf with no obstacle.
    """
    return clearance_near(point[0], point[1], math.inf, obstacles)


MAX_CELL_ITEMS = 32
"""A shape grid with more obstacles than this in one cell is not tabled (:func:`near_pairs` answers None)."""
MAX_TABLE_CELLS = 4_000_000
"""A shape grid spanning more cells than this is not tabled (:func:`near_pairs` answers None)."""


@dataclass(frozen=True, eq=False)
class _ShapeTable:
    """The shape grid as padded arrays: ``ids[(i - i0) * h + (j - j0)]`` the ids of cell (i, j), -1
    padded; the last row is an empty cell. ``bb`` (K, 4) bounding boxes; ``kind``, ``p`` (K, 4) the
    :data:`Shape` parameters; ``big`` the ids in every answer."""

    i0: int
    j0: int
    w: int
    h: int
    ids: np.ndarray
    bb: np.ndarray
    kind: np.ndarray
    p: np.ndarray
    big: np.ndarray


def _shape_table(obstacles: ObstacleSet) -> _ShapeTable | None:
    """The padded table of :meth:`ObstacleSet.shape_grid`, built once; None when too large or crowded."""
    if "shape_table" in obstacles.grids:
        got: _ShapeTable | None = obstacles.grids["shape_table"]
        return got
    g, table = obstacles.shape_grid(), None
    keys = list(g.buckets)
    kmax = max((len(v) for v in g.buckets.values()), default=0)
    ii = [k[0] for k in keys] or [0]
    jj = [k[1] for k in keys] or [0]
    i0, j0 = min(ii), min(jj)
    w, h = max(ii) - i0 + 1, max(jj) - j0 + 1
    if kmax <= MAX_CELL_ITEMS and w * h <= MAX_TABLE_CELLS:
        ids = np.full((w * h + 1, max(kmax, 1)), -1, dtype=np.int64)
        for (i, j), v in g.buckets.items():
            ids[(i - i0) * h + (j - j0), : len(v)] = v
        shapes = obstacles.shapes
        arr = np.array(shapes, dtype=np.float64).reshape(len(shapes), 9)
        table = _ShapeTable(i0, j0, w, h, ids, arr[:, 1:5].copy(), arr[:, 0].copy(), arr[:, 5:9].copy(),
                            np.array(g.big, dtype=np.int64))
    obstacles.grids["shape_table"] = table
    return table


def _cell_rows(t: _ShapeTable, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The table row of each cell (i, j) (int64 arrays), the empty row outside the table."""
    di, dj = i - t.i0, j - t.j0
    inside = (di >= 0) & (di < t.w) & (dj >= 0) & (dj < t.h)
    return np.where(inside, di * t.h + dj, t.w * t.h)


def near_pairs(
    xs: np.ndarray, ys: np.ndarray, qs: np.ndarray, obstacles: ObstacleSet
) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`near_shapes` of many points as (point, shape id) pairs, point-major, ids ascending.

    Every pair :func:`near_shapes_many` lists, and no other (the same cell ranges and the same
    bounding-box test, element-wise). None when the obstacles are not tabled (:data:`MAX_CELL_ITEMS`)
    or few (:data:`SCAN_MAX_SHAPES`): the caller then uses :func:`near_shapes_many`.
    """
    shapes = obstacles.shapes
    if len(shapes) <= SCAN_MAX_SHAPES:
        return None
    t = _shape_table(obstacles)
    if t is None:
        return None
    g = obstacles.shape_grid()
    ax, ay, aq = (np.asarray(v, dtype=np.float64) for v in (xs, ys, qs))
    few, i0, j0, i1, j1 = _cell_span(g, ax, ay, aq)
    rows = np.stack([_cell_rows(t, i0, j0), _cell_rows(t, i1, j0), _cell_rows(t, i0, j1), _cell_rows(t, i1, j1)], 1)
    cand = t.ids[rows[few]].reshape(-1, 4 * t.ids.shape[1])
    pt = np.repeat(np.flatnonzero(few), cand.shape[1]).reshape(cand.shape)
    keep = cand >= 0
    pt, sid = pt[keep], cand[keep]
    if len(t.big):
        fp = np.flatnonzero(few)
        pt = np.concatenate((pt, np.repeat(fp, len(t.big))))
        sid = np.concatenate((sid, np.tile(t.big, len(fp))))
    bb, x, y, q = t.bb[sid], ax[pt], ay[pt], aq[pt]
    ok = (bb[:, 0] - q <= x) & (x <= bb[:, 2] + q) & (bb[:, 1] - q <= y) & (y <= bb[:, 3] + q)
    key = np.unique(pt[ok] * len(shapes) + sid[ok])
    pt, sid = key // len(shapes), key % len(shapes)
    slow = np.flatnonzero(~few).tolist()
    if slow:  # wide or non-finite reach: the bounding-box test on every shape (what near_shapes keeps)
        bb, extra = t.bb, [key]
        for k in slow:
            x, y, q = ax[k], ay[k], aq[k]
            ok = (bb[:, 0] - q <= x) & (x <= bb[:, 2] + q) & (bb[:, 1] - q <= y) & (y <= bb[:, 3] + q)
            extra.append(k * len(shapes) + np.flatnonzero(ok))
        key = np.unique(np.concatenate(extra))
        pt, sid = key // len(shapes), key % len(shapes)
    return pt, sid


def approx_clearances(
    x: np.ndarray, y: np.ndarray, sid: np.ndarray, obstacles: ObstacleSet
) -> np.ndarray:
    """:func:`shape_clearance` of each (x[k], y[k]) to shape ``sid[k]``, with sqrt for ``math.hypot``.

    Within a few ulp of the exact value (the operations are the same but for the last square
    root), for pruning: only candidates near a minimum need :func:`shape_clearance` itself.
    """
    t = _shape_table(obstacles)
    assert t is not None
    kind, p = t.kind[sid], t.p[sid]
    with np.errstate(divide="ignore", invalid="ignore"):
        circ = _norm(x - p[:, 0], y - p[:, 1]) - p[:, 2]
        qx = np.maximum(p[:, 0] - x, x - p[:, 2])
        qy = np.maximum(p[:, 1] - y, y - p[:, 3])
        box = _norm(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
        wx, wy = x - p[:, 0], y - p[:, 1]
        len2 = p[:, 2] * p[:, 2] + p[:, 3] * p[:, 3]
        u = np.clip(np.where(len2 > 0.0, (wx * p[:, 2] + wy * p[:, 3]) / len2, 0.0), 0.0, 1.0)
        seg = _norm(wx - u * p[:, 2], wy - u * p[:, 3])
    return np.where(kind == _CIRCLE, circ, np.where(kind == _BOX, box, seg))
