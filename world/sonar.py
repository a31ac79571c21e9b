"""Pioneer 3-DX sonar ring: 16 single-ray transducers, as MobileSim models them.

Layout from docs/PIONEER.md section 5 (x forward, y left, heading CCW). Each reading is one ray from
the transducer position along its axis, measured from the transducer, clipped to
[min_range_m, max_range_m]; no echo reads exactly max_range_m (docs/PIONEER.md section 3 "Sonar").
Optional Gaussian noise comes from a generator keyed by (seed, robot, tick).

Many robots and obstacles are cast through a spatial index (``world.spatial``): per robot only
the obstacles and bodies whose bounding box is within transducer offset + max range (+1 % + 5 cm),
and per ray only those its axis can meet (prefilters with a 0.1 mm margin). Each remaining
(ray, candidate) distance is computed with the same element-wise operations on the same operands
as the brute-force cast (``world.geometry.ray_cast_xy``) and folded in by a min, which is exact in
any order, so both casts give the same floats (tests/test_spatial.py holds it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fleetmath import trig, vector
from schemas.config import SonarParams
from schemas.pioneer import P3DX_SONAR
from world.geometry import ObstacleSet, ray_cast_xy
from world.spatial import BoxGrid, CellRuns, block_pairs, box_grid, cell_runs, point_grid, point_runs

__all__ = ["N_SONAR", "P3DX_SONAR", "cast_sonar", "finish_ranges", "gaussian_noise", "noise_rng", "sonar_ranges"]



def _ro(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only and return it."""
    a.setflags(write=False)
    return a


N_SONAR = len(P3DX_SONAR)
_SX = _ro(np.array([s[0] for s in P3DX_SONAR]))
_SY = _ro(np.array([s[1] for s in P3DX_SONAR]))
_SA = _ro(np.array([s[2] for s in P3DX_SONAR]))
_CA = _ro(np.array([trig.cos(s[2]) for s in P3DX_SONAR]))
_SNA = _ro(np.array([trig.sin(s[2]) for s in P3DX_SONAR]))
"""Transducer axis directions in the robot frame (scalar ``math``: the numeric contract)."""
_OFFSET_M = max(math.sqrt(sx * sx + sy * sy) for sx, sy, _ in P3DX_SONAR)
"""The farthest transducer from the robot centre [m]."""
INDEX_MIN_WORK = 2000
"""Robots x (obstacles + bodies) above which :func:`cast_sonar` casts through the spatial index."""
_ACROSS0 = _ro(_SY * _CA - _SX * _SNA)
_ALONG0 = _ro(_SX * _CA + _SY * _SNA)
"""Each transducer's position across and along its own axis, for the prefilters: a point at
(lx, ly) in the robot frame is ``ly * ca - lx * sa - across0`` to the left of axis k."""
_SLACK_M = 1e-4
"""Prefilter margin of the indexed cast [m]: far above the rounding of any of its tests (~1e-13 m)."""
_INDEX_MAX_COORD_M = 1e6
"""Poses farther out than this are cast by brute force (the grid's rounding analysis assumes less)."""


_BLOCK_K = 2
"""The indexed cast's cell-sorted grids (``world.spatial.CellRuns``) have cells of reach / 2 and
answer the 5 x 5 cells around a robot: 25/4 reach^2 of candidates instead of the 3 x 3 cells of
side reach (9 reach^2); smaller cells measured slower (more runs, more posts in two cells). The
reach (:func:`_cast_indexed`'s ``half``) exceeds what can echo by 1 % + 5 cm, far more than the
rounding of a cell index, so no item that can echo is left out."""
_NEAR_FACTOR = 2.5
"""A circle whose centre is nearer the robot centre than this many times (transducer offset +
radius + slack) is tested against all 16 rays; a farther one only against the rays of its sector."""
_SECTOR_SPAN = math.pi / 4.0
"""Sector width [rad]: the octant of the bearing, told apart by signs and ``|x| >= |y|`` only."""
_SECTOR_MARGIN = trig.atan2(1.0, math.sqrt(_NEAR_FACTOR * _NEAR_FACTOR - 1.0)) + 0.02
"""How far [rad] a ray axis may point outside a far circle's sector and still reach it:
asin(1 / _NEAR_FACTOR) (a point within rho of a ray from within the offset, at a distance
d >= _NEAR_FACTOR rho from the centre, has a bearing within asin(rho / d) of the axis) plus 0.02 rad
for rounding. With 2.5: 25 degrees, and each octant keeps 4 of the 16 rays."""


def _sector_rays() -> tuple[np.ndarray, ...]:
    """Per octant (code ``4 * (y < 0) + 2 * (x < 0) + (|x| < |y|)``), the rays whose axis comes
    within :data:`_SECTOR_MARGIN` of its bearings."""
    out = []
    for code in range(8):
        neg_y, neg_x, steep = code >> 2 & 1, code >> 1 & 1, code & 1
        # the octant in the first quadrant, then mirrored: [0, 45] or [45, 90] degrees
        lo, hi = (_SECTOR_SPAN, 2.0 * _SECTOR_SPAN) if steep else (0.0, _SECTOR_SPAN)
        if neg_x:
            lo, hi = math.pi - hi, math.pi - lo
        if neg_y:
            lo, hi = -hi, -lo
        keep = []
        for k, a in enumerate(_SA.tolist()):
            gap = min(max(lo - (a + m), (a + m) - hi, 0.0) for m in (-2.0 * math.pi, 0.0, 2.0 * math.pi))
            if gap <= _SECTOR_MARGIN:
                keep.append(k)
        out.append(_ro(np.array(keep, dtype=np.int64)))
    return tuple(out)


_SECTOR_RAYS = _sector_rays()


def noise_rng(seed: int, robot_index: int, tick: int) -> np.random.Generator:
    """The sonar noise generator of one robot on one tick, independent of call order.

    Args:
        seed: scenario seed (>= 0).
        robot_index: index of the robot in scenario order (>= 0).
        tick: lockstep tick (>= 0).

    Returns:
        ``np.random.default_rng([seed, robot_index, tick])``.
    """
    return np.random.default_rng([seed, robot_index, tick])


def gaussian_noise(rng: np.random.Generator, std_m: float, n: int = N_SONAR) -> np.ndarray:
    """``n`` normal deviates of standard deviation ``std_m`` [m], the same bits on every machine.

    Box-Muller on ``rng.random`` uniforms (exact: 53 random bits each), with ``fleetmath.trig``'s
    log, sin and cos. ``Generator.normal`` is not used: its ziggurat calls the platform libm's
    exp and log1p on the rare slow path (docs/NUMERICS.md).

    Args:
        rng: the generator of one robot and tick (:func:`noise_rng`).
        std_m: standard deviation [m] (>= 0).
        n: how many deviates.

    Returns:
        (n,) deviates [m].
    """
    u = rng.random(2 * ((n + 1) // 2)).tolist()
    out: list[float] = []
    for u1, u2 in zip(u[0::2], u[1::2], strict=True):
        r = std_m * math.sqrt(-2.0 * trig.log(1.0 - u1))  # 1 - u1 in (0, 1]: log is finite
        s, c = trig.sincos(2.0 * math.pi * u2)
        out += (r * c, r * s)
    return np.array(out[:n])


def cast_sonar(
    poses: np.ndarray,
    obstacles: ObstacleSet,
    bodies: np.ndarray,
    robot_radius_m: float,
    own: np.ndarray,
    max_range_m: float,
    indexed: bool | None = None,
) -> np.ndarray:
    """Raw single-ray distances of the 16 transducers of N robots, in one vectorised cast.

    With the spatial index each robot's rays are cast only against the obstacles and bodies whose
    bounding box comes within reach of it (transducer offset + max range + a margin): the others
    cannot give a hit within ``max_range_m``, and each candidate's distance is computed by the
    same element-wise operations as the brute-force cast, so both give the same floats.

    Args:
        poses: (N, 3) robot poses (x [m], y [m], theta [rad]).
        obstacles: static obstacles.
        bodies: (M, 2) centres of robot bodies that reflect [m].
        robot_radius_m: body radius of every robot [m].
        own: (N,) index into ``bodies`` of each robot's own body (ignored), -1 for none.
        max_range_m: farthest echo [m].
        indexed: cast through the spatial index (True), against everything (False), or choose
            by the amount of work (None: :data:`INDEX_MIN_WORK`).

    Returns:
        (N, 16) distances from each transducer [m]; inf when there is no echo.
    """
    x, y = poses[:, 0:1], poses[:, 1:2]
    # Rotate the layout element by element (no BLAS product: docs/NUMERICS.md); cos and sin of
    # each heading are fleetmath.trig's (scalar calls for a few robots, its array twin for many).
    if len(poses) > 8:
        s, c = (a.reshape(-1, 1) for a in vector.sincos(poses[:, 2]))
    else:
        c = np.array([[trig.cos(t)] for t in poses[:, 2].tolist()]).reshape(-1, 1)
        s = np.array([[trig.sin(t)] for t in poses[:, 2].tolist()]).reshape(-1, 1)
    ox = (x + (c * _SX - s * _SY)).reshape(-1, 1)
    oy = (y + (s * _SX + c * _SY)).reshape(-1, 1)
    dx = (c * _CA - s * _SNA).reshape(-1, 1)
    dy = (s * _CA + c * _SNA).reshape(-1, 1)
    n = len(poses)
    if indexed is None:
        items = len(obstacles.circles) + len(obstacles.ray_segments) + len(obstacles.boxes) + len(bodies)
        indexed = n * items > INDEX_MIN_WORK
    if indexed and _indexable(poses, bodies, max_range_m):
        rays = _Rays(ox.reshape(-1), oy.reshape(-1), dx.reshape(-1), dy.reshape(-1), poses[:, 0], poses[:, 1],
                     c.reshape(-1), s.reshape(-1), max_range_m)
        return _cast_indexed(rays, obstacles, bodies, robot_radius_m, own)
    circles = mask = None
    if len(bodies):
        circles = np.empty((len(bodies), 3))
        circles[:, 0:2] = bodies
        circles[:, 2] = robot_radius_m
        mask = np.repeat(own, N_SONAR)[:, None] != np.arange(len(bodies))
    dist = ray_cast_xy(ox, oy, dx, dy, max_range_m, obstacles, circles, mask)
    return dist.reshape(len(poses), N_SONAR)


def _indexable(poses: np.ndarray, bodies: np.ndarray, max_range_m: float) -> bool:
    """True when every pose and body is within :data:`_INDEX_MAX_COORD_M` and the range is finite."""
    lim = _INDEX_MAX_COORD_M
    return bool(math.isfinite(max_range_m) and np.all(np.abs(poses[:, :2]) <= lim)
                and np.all(np.abs(bodies) <= lim))


class _Rays(NamedTuple):
    """The rays of N robots for the indexed cast: flat (N * 16,) origins and directions, as
    computed for the brute-force cast, and each robot's centre and heading cosine and sine (N,)."""

    ox: np.ndarray
    oy: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    x: np.ndarray
    y: np.ndarray
    c: np.ndarray
    s: np.ndarray
    max_range: float


_Columns = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""Bounding boxes as four contiguous (K,) columns x_min, y_min, x_max, y_max [m]: gathering
columns is much faster than gathering (K, 4) rows."""


def _sonar_grid(obstacles: ObstacleSet, half: float) -> tuple[BoxGrid | CellRuns, _Columns]:
    """The grid of circles, ray segments and boxes (ids in that order) in cells of ``half``, and
    their bounding boxes; built once per obstacle set and reach."""
    key = ("sonar", half)
    got = obstacles.grids.get(key)
    if got is None:
        bbs = [(x - r, y - r, x + r, y + r) for x, y, r in obstacles.circles.tolist()]
        bbs += [(min(x, x + ex), min(y, y + ey), max(x, x + ex), max(y, y + ey))
                for x, y, ex, ey in obstacles.ray_segments.tolist()]
        bbs += [(x0, y0, x1, y1) for x0, y0, x1, y1 in obstacles.boxes.tolist()]
        arr = np.array(bbs, dtype=np.float64).reshape(len(bbs), 4)
        cols = tuple(_ro(arr[:, k].copy()) for k in range(4))
        grid: BoxGrid | CellRuns | None = cell_runs(bbs, half / _BLOCK_K)
        got = obstacles.grids[key] = (box_grid(bbs, half) if grid is None else grid, cols)
    return got


def _pairs(grid: BoxGrid | CellRuns, bbs: _Columns, rays: _Rays, half: float) -> tuple[np.ndarray, np.ndarray]:
    """(robot, item) pairs of the items whose bounding box is within ``half`` [m] of the robot
    centre (Euclidean distance to the box; a superset test); an item may come twice."""
    if isinstance(grid, CellRuns):
        robot, items = block_pairs(grid, rays.x, rays.y, _BLOCK_K)
    else:
        blocks = grid.blocks_of(rays.x, rays.y)
        items = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
        robot = np.repeat(np.arange(len(blocks)), [len(b) for b in blocks])
    px, py = rays.x[robot], rays.y[robot]
    b0, b1, b2, b3 = (c[items] for c in bbs)
    gx = np.maximum(np.maximum(b0 - px, px - b2), 0.0)
    gy = np.maximum(np.maximum(b1 - py, py - b3), 0.0)
    keep = gx * gx + gy * gy <= half * half
    return robot[keep], items[keep]


def _local(rays: _Rays, robot: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (x, y) [m] in the frame of each pair's robot, (P, 1) each (for the prefilters only,
    never for a recorded value)."""
    gx, gy = x - rays.x[robot], y - rays.y[robot]
    c, s = rays.c[robot], rays.s[robot]
    return (c * gx + s * gy)[:, None], (c * gy - s * gx)[:, None]


def _across(lx: np.ndarray, ly: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pair, ray) of the rays whose axis passes within ``reach`` [m] of each pair's circle centre
    (lx, ly) (P, 1) in the robot frame; the rays outside a far circle's sector are not tested (they
    cannot come that close, :data:`_SECTOR_MARGIN`)."""
    x, y = lx[:, 0], ly[:, 0]
    rho = _NEAR_FACTOR * (_OFFSET_M + reach)
    near = x * x + y * y < rho * rho
    code = np.where(y < 0.0, 4, 0) + np.where(x < 0.0, 2, 0) + np.where(np.abs(x) < np.abs(y), 1, 0)
    code = np.where(near, 8, code)
    pairs, rays = [], []
    for c, ks in enumerate((*_SECTOR_RAYS, np.arange(N_SONAR))):
        sel = np.flatnonzero(code == c)
        if not len(sel) or not len(ks):
            continue
        p, r = np.nonzero(np.abs(ly[sel] * _CA[ks] - lx[sel] * _SNA[ks] - _ACROSS0[ks]) <= reach[sel, None])
        pairs.append(sel[p])
        rays.append(ks[r])
    if not pairs:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(pairs), np.concatenate(rays)


def _circle_hits(
    best: np.ndarray, rays: _Rays, robot: np.ndarray, cx: np.ndarray, cy: np.ndarray, cr: np.ndarray
) -> None:
    """Fold the hits of the pairs' rays on their circles (x, y, r) [m] into ``best`` (N * 16,).

    A ray is cast at a circle only when its axis passes within r + :data:`_SLACK_M` of the centre,
    ahead of it and within range: the others give no finite t >= 0 in range nor start inside it,
    and those are cast with geometry._ray_circles' operations, element for element.
    """
    lx, ly = _local(rays, robot, cx, cy)
    reach = cr + _SLACK_M
    pair, ray = _across(lx, ly, reach)
    along = lx[pair, 0] * _CA[ray] + ly[pair, 0] * _SNA[ray] - _ALONG0[ray]
    keep = (along >= -reach[pair]) & (along <= rays.max_range + reach[pair])
    pair, ray = pair[keep], ray[keep]
    idx = robot[pair] * N_SONAR + ray
    fx = rays.ox[idx] - cx[pair]
    fy = rays.oy[idx] - cy[pair]
    b = fx * rays.dx[idx] + fy * rays.dy[idx]
    c = fx * fx + fy * fy - cr[pair] * cr[pair]
    t = -b - np.sqrt(b * b - c)  # nan when the line misses the circle
    np.minimum.at(best, idx, np.where(c < 0.0, 0.0, np.where(t >= 0.0, t, np.inf)))


def _segment_hits(best: np.ndarray, rays: _Rays, robot: np.ndarray, segs: np.ndarray) -> None:
    """Fold the hits of the pairs' rays on their segments (x1, y1, ex, ey) into ``best`` (N * 16,).

    A ray is cast at a segment only when the segment's ends are not both more than
    :data:`_SLACK_M` to the same side of its axis; the others give u outside [0, 1]. Those are cast
    with geometry._ray_segments' operations, element for element.
    """
    lx, ly = _local(rays, robot, segs[:, 0], segs[:, 1])
    across1 = ly * _CA - lx * _SNA - _ACROSS0
    lx, ly = _local(rays, robot, segs[:, 0] + segs[:, 2], segs[:, 1] + segs[:, 3])
    across2 = ly * _CA - lx * _SNA - _ACROSS0
    pair, ray = np.nonzero((np.minimum(across1, across2) <= _SLACK_M) & (np.maximum(across1, across2) >= -_SLACK_M))
    idx = robot[pair] * N_SONAR + ray
    ox, oy, dx, dy = rays.ox[idx], rays.oy[idx], rays.dx[idx], rays.dy[idx]
    ex, ey = segs[pair, 2], segs[pair, 3]
    wx = segs[pair, 0] - ox
    wy = segs[pair, 1] - oy
    inv = 1.0 / (dx * ey - dy * ex)  # inf when parallel: t and u become inf or nan
    t = (wx * ey - wy * ex) * inv
    u = (wx * dy - wy * dx) * inv
    np.minimum.at(best, idx, np.where((t >= 0.0) & (u >= 0.0) & (u <= 1.0), t, np.inf))


def _inside_boxes(best: np.ndarray, rays: _Rays, robot: np.ndarray, bx: np.ndarray) -> None:
    """Set ``best`` (N * 16,) to 0 where a pair's ray starts inside its box (as geometry.ray_cast_xy)."""
    idx = (robot[:, None] * N_SONAR + np.arange(N_SONAR)).reshape(-1)
    b = np.repeat(bx, N_SONAR, axis=0)
    ox, oy = rays.ox[idx], rays.oy[idx]
    inside = (ox > b[:, 0]) & (ox < b[:, 2]) & (oy > b[:, 1]) & (oy < b[:, 3])
    best[idx[inside]] = 0.0


def _static_hits(
    best: np.ndarray, rays: _Rays, obstacles: ObstacleSet, half: float
) -> tuple[np.ndarray, np.ndarray]:
    """Fold the hits on the static obstacles within reach into ``best``; return the (robot, box) pairs."""
    circ, segs, bx = obstacles.circles, obstacles.ray_segments, obstacles.boxes
    nc, ns = len(circ), len(segs)
    grid, bbs = _sonar_grid(obstacles, half)
    robot, item = _pairs(grid, bbs, rays, half)
    m = item < nc
    k = item[m]
    _circle_hits(best, rays, robot[m], circ[k, 0], circ[k, 1], circ[k, 2])
    m = (item >= nc) & (item < nc + ns)
    _segment_hits(best, rays, robot[m], segs[item[m] - nc])
    m = item >= nc + ns
    return robot[m], bx[item[m] - nc - ns]


CHUNK_ROBOTS = 512
"""The indexed cast takes the robots this many at a time: the candidate arrays of a chunk stay in
the CPU caches (10,000 robots at once make arrays of ~700,000 pairs: sense measured ~116 ms a tick
against ~85 ms in chunks of 512; ordering the chunks by tiles gained nothing). Each robot's rays
are cast on their own, so the chunking changes no result."""


def _cast_indexed(
    rays: _Rays, obstacles: ObstacleSet, bodies: np.ndarray, radius: float, own: np.ndarray
) -> np.ndarray:
    """:func:`cast_sonar` through the spatial index: (N, 16) distances."""
    n = len(rays.x)
    half = (_OFFSET_M + rays.max_range) * 1.01 + 0.05  # generous: prunes only what is out of reach
    best = np.full(n * N_SONAR, np.inf)
    grid: BoxGrid | CellRuns | None = None
    if len(bodies):
        bx, by = bodies[:, 0].copy(), bodies[:, 1].copy()
        bbb = (bx - radius, by - radius, bx + radius, by + radius)
        cell = (half + radius) * (1.0 + 1e-6)
        grid = point_runs(bx, by, cell / _BLOCK_K) or point_grid(bx, by, cell)
    static = len(obstacles.circles) + len(obstacles.ray_segments) + len(obstacles.boxes) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(0, n, CHUNK_ROBOTS):
            b = min(n, a + CHUNK_ROBOTS)
            k0, k1 = a * N_SONAR, b * N_SONAR
            sub = _Rays(rays.ox[k0:k1], rays.oy[k0:k1], rays.dx[k0:k1], rays.dy[k0:k1], rays.x[a:b], rays.y[a:b],
                        rays.c[a:b], rays.s[a:b], rays.max_range)
            part = best[k0:k1]  # a view: the hits below fold into best
            if grid is not None:
                robot, item = _pairs(grid, bbb, sub, half)
                m = item != own[a:b][robot]
                robot, item = robot[m], item[m]
                _circle_hits(part, sub, robot, bodies[item, 0], bodies[item, 1], np.full(len(item), radius))
            if static:
                inside = _static_hits(part, sub, obstacles, half)
                if len(inside[0]):
                    _inside_boxes(part, sub, *inside)
    np.copyto(best, np.inf, where=best > rays.max_range)
    return best.reshape(n, N_SONAR)


def finish_ranges(raw: np.ndarray, params: SonarParams, noise: np.ndarray | None) -> np.ndarray:
    """Turn raw distances into readings: noise on echoes, clipping, max range on no echo.

    Args:
        raw: (..., 16) distances from :func:`cast_sonar` [m], inf for no echo.
        params: sonar model.
        noise: noise of the same shape to add to the echoes [m], or None.

    Returns:
        Ranges [m] in [min_range_m, max_range_m], same shape as ``raw``.
    """
    echo = np.isfinite(raw)
    r = np.where(echo, raw if noise is None else raw + noise, params.max_range_m)
    return np.clip(r, params.min_range_m, params.max_range_m)


def sonar_ranges(
    x: float,
    y: float,
    theta: float,
    obstacles: ObstacleSet,
    others: np.ndarray,
    robot_radius_m: float,
    params: SonarParams,
    rng: np.random.Generator | None = None,
) -> tuple[float, ...]:
    """The 16 sonar readings of one robot.

    Args:
        x: robot x [m].
        y: robot y [m].
        theta: robot heading [rad].
        obstacles: static obstacles.
        others: (M, 2) centres of the other robots [m] (bodies of radius ``robot_radius_m``).
        robot_radius_m: body radius [m].
        params: sonar model (ranges, noise).
        rng: noise generator (see :func:`noise_rng`), or None; when used it draws 16 normals,
            one per transducer, so a transducer's noise does not depend on the others' echoes.

    Returns:
        16 ranges [m], indexed by transducer id.
    """
    bodies = np.asarray(others, dtype=np.float64).reshape(-1, 2)
    poses = np.array([[x, y, theta]], dtype=np.float64)
    raw = cast_sonar(poses, obstacles, bodies, robot_radius_m, np.array([-1]), params.max_range_m)
    noise = None
    if params.noise_std_m > 0.0 and rng is not None:
        noise = gaussian_noise(rng, params.noise_std_m)
    return tuple(finish_ranges(raw[0], params, noise).tolist())
