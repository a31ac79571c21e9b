"""The leader's memory of its sonar: a log-odds occupancy grid with the sonar cone model.

Pure. The grid is fixed in the world frame, sized from what the leader knows before it moves (its
start, the goal and the waypoints, plus a margin): never from the map. Every scan updates it with
all 16 transducers:

* free evidence (``L_FREE``) along the beam axis up to the echo (or ``MAP_RANGE_M`` without one), a
  narrow cone of +-``FREE_HALF_RAD`` (the simulated sonar and ARIA place a reading on its axis);
* occupied evidence at the echo's range across the transducer's beam, +-``CONE_HALF_RAD`` (the
  P3-DX's 30 deg cone, docs/PIONEER.md 3): ``L_OCC_CORE`` within +-``CORE_HALF_RAD`` of the axis,
  ``L_OCC_WING`` in the rest of the cone, so a wing cell counts only after repeated echoes that no
  later ray sees through.

Echoes on other robots' bodies (``others``) add no occupied evidence. Log-odds are clamped to
[L_MIN, L_MAX]; a cell is occupied above ``OCCUPIED``. Units: m, rad.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from fleetmath import trig
from schemas.messages import Pose, SonarScan
from schemas.pioneer import P3DX_SONAR

CELL_M = 0.1
MARGIN_M = 5.0
MAP_RANGE_M = 3.0
CONE_HALF_RAD = math.radians(15.0)
CORE_HALF_RAD = math.radians(5.0)
FREE_HALF_RAD = math.radians(3.0)
L_FREE = -0.4
L_OCC_CORE = 0.9
L_OCC_WING = 0.3
L_MIN, L_MAX = -2.0, 3.0
OCCUPIED = 0.5
STEP_M = 0.5 * CELL_M
MASK_M = 0.4
"""An echo within this of another robot's broadcast centre is that robot (R + 0.15)."""


TILE = 64
"""Cells per side of the grid's square tiles: a scan copies only the tiles it touches (a few of 32 KB), so
a grid sized for a far goal (1 km: a million cells) costs no more a scan than a small one."""

_ZERO_TILE = np.zeros((TILE, TILE))
_ZERO_TILE.setflags(write=False)


class Grid(msgspec.Struct, frozen=True, kw_only=True, eq=False):
    """A log-odds grid: cell (iy, ix) covers [x0 + ix c, x0 + (ix + 1) c) x [y0 + iy c, ...).

    Held as read-only TILE x TILE tiles, row-major (``nty`` rows of ``ntx``), the last row and column
    padded; an update replaces the tiles it touched and shares the rest with the grid it came from.
    ``logodds`` assembles the whole (ny, nx) array; :func:`window` a part of it."""

    x0_m: float
    y0_m: float
    nx: int
    ny: int
    ntx: int
    nty: int
    tiles: tuple[np.ndarray, ...]  # nty * ntx of (TILE, TILE), read-only

    @property
    def logodds(self) -> np.ndarray:
        """The whole (ny, nx) grid, read-only (assembled from the tiles)."""
        return window(self, 0, self.ny, 0, self.nx)


def new_grid(points: list[tuple[float, float]], margin_m: float = MARGIN_M) -> Grid:
    """An empty (unknown) grid covering ``points`` (start, waypoints, goal) plus ``margin_m``."""
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    x0, y0 = math.floor((min(xs) - margin_m) / CELL_M) * CELL_M, math.floor((min(ys) - margin_m) / CELL_M) * CELL_M
    nx = math.ceil((max(xs) + margin_m - x0) / CELL_M)
    ny = math.ceil((max(ys) + margin_m - y0) / CELL_M)
    ntx, nty = -(-nx // TILE), -(-ny // TILE)
    return Grid(x0_m=x0, y0_m=y0, nx=nx, ny=ny, ntx=ntx, nty=nty, tiles=(_ZERO_TILE,) * (ntx * nty))


def with_logodds(g: Grid, lo: np.ndarray) -> Grid:
    """The grid ``g`` holding the (ny, nx) log-odds ``lo`` instead (a map drawn by hand, e.g. in a test)."""
    if lo.shape != (g.ny, g.nx):
        raise ValueError(f"log-odds of shape {lo.shape}, the grid is {(g.ny, g.nx)}")
    padded = np.zeros((g.nty * TILE, g.ntx * TILE))
    padded[:g.ny, :g.nx] = lo
    tiles = []
    for ty in range(g.nty):
        for tx in range(g.ntx):
            t = padded[ty * TILE:(ty + 1) * TILE, tx * TILE:(tx + 1) * TILE].copy()
            t.setflags(write=False)
            tiles.append(t)
    return msgspec.structs.replace(g, tiles=tuple(tiles))


def window(g: Grid, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    """The cells [y0, y1) x [x0, x1) of the grid (bounds clipped into it, as a numpy slice clips), read-only."""
    y0, y1, x0, x1 = max(0, y0), min(g.ny, y1), max(0, x0), min(g.nx, x1)
    if y1 <= y0 or x1 <= x0:
        return np.zeros((max(0, y1 - y0), max(0, x1 - x0)))
    ty0, ty1, tx0, tx1 = y0 // TILE, (y1 - 1) // TILE, x0 // TILE, (x1 - 1) // TILE
    if ty0 == ty1 and tx0 == tx1:  # within one tile: a view of it
        return g.tiles[ty0 * g.ntx + tx0][y0 - ty0 * TILE:y1 - ty0 * TILE, x0 - tx0 * TILE:x1 - tx0 * TILE]
    out = np.empty((y1 - y0, x1 - x0))
    for ty in range(ty0, ty1 + 1):
        a, b = max(y0, ty * TILE), min(y1, (ty + 1) * TILE)
        for tx in range(tx0, tx1 + 1):
            c, d = max(x0, tx * TILE), min(x1, (tx + 1) * TILE)
            out[a - y0:b - y0, c - x0:d - x0] = g.tiles[ty * g.ntx + tx][a - ty * TILE:b - ty * TILE,
                                                                          c - tx * TILE:d - tx * TILE]
    out.setflags(write=False)
    return out


def cell_of(g: Grid, x: float, y: float) -> tuple[int, int]:
    """(iy, ix) of the cell holding (x, y), clamped into the grid."""
    ix = min(g.nx - 1, max(0, math.floor((x - g.x0_m) / CELL_M)))
    iy = min(g.ny - 1, max(0, math.floor((y - g.y0_m) / CELL_M)))
    return iy, ix


def centre_of(g: Grid, iy: int, ix: int) -> tuple[float, float]:
    return g.x0_m + (ix + 0.5) * CELL_M, g.y0_m + (iy + 0.5) * CELL_M


_TABLE = tuple((x, y, a) for x, y, a in P3DX_SONAR)
_N_ARC = 15
_ARC = tuple(CONE_HALF_RAD * k / _N_ARC for k in range(-_N_ARC, _N_ARC + 1))
_ARC_INC = np.array([L_OCC_CORE if abs(a) <= CORE_HALF_RAD + 1e-12 else L_OCC_WING for a in _ARC])
_N_FREE = int(MAP_RANGE_M / STEP_M)
_FREE_K = np.arange(1, _N_FREE + 1) * STEP_M


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# Robot-frame unit vectors of every transducer: the free rays (3 per transducer) and the arc.
_FREE_U = tuple(_ro(np.array([[trig.cos(a + d) for d in (-FREE_HALF_RAD, 0.0, FREE_HALF_RAD)],
                              [trig.sin(a + d) for d in (-FREE_HALF_RAD, 0.0, FREE_HALF_RAD)]])) for _, _, a in _TABLE)
_ARC_U = tuple(_ro(np.array([[trig.cos(a + d) for d in _ARC], [trig.sin(a + d) for d in _ARC]])) for _, _, a in _TABLE)
_AXIS_U = tuple((trig.cos(a), trig.sin(a)) for _, _, a in _TABLE)
# Robot-frame points of every free sample a transducer can give (its 3 rays, _N_FREE steps each), computed
# once as _samples computed them per scan: a scan takes each transducer's first n steps of each ray.
_FREE_X = tuple(_ro(np.array([sx + _FREE_K * u[0, j] for j in range(3)])) for (sx, _, _), u in zip(_TABLE, _FREE_U,
                                                                                                  strict=True))
_FREE_Y = tuple(_ro(np.array([sy + _FREE_K * u[1, j] for j in range(3)])) for (_, sy, _), u in zip(_TABLE, _FREE_U,
                                                                                                  strict=True))


def _masked(x: float, y: float, others: tuple[Pose, ...]) -> bool:
    return any((x - k.x_m) * (x - k.x_m) + (y - k.y_m) * (y - k.y_m) <= MASK_M * MASK_M for k in others)


def _samples(
    own: Pose, scan: SonarScan, min_r: float, max_r: float, others: tuple[Pose, ...]
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Robot-frame points of the free samples, and of the occupied samples with their increments."""
    c, s = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    fx, fy, ox, oy, oi = [], [], [], [], []
    r_max = min(max_r, scan.max_range_m)
    for i, (sx, sy, _a) in enumerate(_TABLE):
        if i >= len(scan.ranges_m):
            break
        r = scan.ranges_m[i]
        if r < min_r:
            continue
        reach = min(r - CELL_M, MAP_RANGE_M) if r < r_max else MAP_RANGE_M
        n = int(reach / STEP_M)
        if n > 0:  # the 3 rays' first n samples, ray after ray
            fx.append(_FREE_X[i][:, :n].reshape(-1))
            fy.append(_FREE_Y[i][:, :n].reshape(-1))
        if r < r_max and r <= MAP_RANGE_M:
            ex, ey = sx + r * _AXIS_U[i][0], sy + r * _AXIS_U[i][1]
            if others and _masked(own.x_m + c * ex - s * ey, own.y_m + s * ex + c * ey, others):
                continue
            stride = max(1, int(STEP_M / max(r * CONE_HALF_RAD / _N_ARC, 1e-9)))
            sel = slice(_N_ARC % stride, None, stride)
            ox.append(sx + r * _ARC_U[i][0, sel])
            oy.append(sy + r * _ARC_U[i][1, sel])
            oi.append(_ARC_INC[sel])
    return fx, fy, ox, oy, oi


def _flat(g: Grid, own: Pose, bx: list[np.ndarray], by: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Flat cell indices of the robot-frame points inside the grid, and the mask of those points."""
    c, s = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    rx, ry = np.concatenate(bx), np.concatenate(by)
    x, y = own.x_m + c * rx - s * ry, own.y_m + s * rx + c * ry
    ix = np.floor((x - g.x0_m) / CELL_M)
    iy = np.floor((y - g.y0_m) / CELL_M)
    inside = (ix >= 0) & (ix < g.nx) & (iy >= 0) & (iy < g.ny)
    return (iy[inside] * g.nx + ix[inside]).astype(np.int64), inside


def _distinct(a: np.ndarray) -> np.ndarray:
    """The distinct values of ``a``, ascending: ``np.unique(a)``, which numpy 2 computes with a hash table
    (about 150 us for a scan's 2,000 cells); a sort is several times faster at this size."""
    a = np.sort(a, kind="stable")
    return a[np.concatenate(([True], a[1:] != a[:-1]))] if a.size else a


def update(g: Grid, own: Pose, scan: SonarScan, min_r: float, max_r: float, others: tuple[Pose, ...] = ()) -> Grid:
    """The grid after one scan from pose ``own`` (each cell updated at most once per scan)."""
    fx, fy, ox, oy, oi = _samples(own, scan, min_r, max_r, others)
    # Only the cells the scan touched change (an untouched cell's clip(lo + 0) is lo), and only their tiles are
    # copied: the rest are shared with ``g``, which stays as it was.
    cells = _distinct(_flat(g, own, fx, fy)[0]) if fx else np.zeros(0, dtype=np.int64)
    delta = np.full(cells.size, L_FREE)
    if ox:
        idx, inside = _flat(g, own, ox, oy)
        n_free = cells.size
        cells, at = np.unique(np.concatenate((cells, idx)), return_inverse=True)
        delta = np.zeros(cells.size)
        delta[at[:n_free]] = L_FREE
        occ = np.zeros(cells.size)
        np.maximum.at(occ, at[n_free:], np.concatenate(oi)[inside])  # order-free: the core increment beats a wing one
        delta = np.where(occ > 0.0, occ, delta)
    return msgspec.structs.replace(g, tiles=_applied(g, cells, delta))


def _applied(g: Grid, cells: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, ...]:
    """The tiles after adding ``delta`` to the flat ``cells`` (unique), clipped to [L_MIN, L_MAX]."""
    if not cells.size:
        return g.tiles
    iy, ix = cells // g.nx, cells % g.nx
    tile = (iy // TILE) * g.ntx + ix // TILE
    within = (iy % TILE) * TILE + ix % TILE
    order = np.argsort(tile, kind="stable")
    tile, within, delta = tile[order], within[order], delta[order]
    starts = np.concatenate(([0], np.flatnonzero(tile[1:] != tile[:-1]) + 1))
    ends = np.concatenate((starts[1:], [tile.size]))
    tiles = list(g.tiles)
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        t = int(tile[a])
        lo = tiles[t].copy().reshape(-1)
        w = within[a:b]
        lo[w] = np.clip(lo[w] + delta[a:b], L_MIN, L_MAX)
        lo = lo.reshape(TILE, TILE)
        lo.setflags(write=False)
        tiles[t] = lo
    return tuple(tiles)


def occupied(g: Grid) -> np.ndarray:
    """Boolean (ny, nx): the cells believed occupied."""
    return g.logodds > OCCUPIED
