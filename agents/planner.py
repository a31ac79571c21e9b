"""The leader's planner: a grid search (A*) to the goal over its remembered occupancy map.

Pure and deterministic (``heapq`` with a tie-breaking counter; scalar float arithmetic only).
Costs: a step costs its length times (1 + ``SOFT_GAIN`` (1 - d / SOFT_M)) near obstacles, where d
is the (approximate, ring-wise) distance from the cell to the nearest occupied cell; a cell closer
than ``hard_m`` (the body radius plus a small margin) costs ``LETHAL_COST`` per metre instead,
so the search always finds a path but takes any real detour first; a cell between ``hard_m`` and
``lethal_m`` (a wider comfort margin) costs ``NARROW_COST`` per metre: a tight doorway or gap is
taken when the way round it is long, never closed outright by the comfort margin. Unknown cells
are free but cost ``UNKNOWN_GAIN`` times more.
"""

from __future__ import annotations

import heapq
import itertools
import math
from array import array
from collections.abc import Iterator, Sequence

import msgspec
import numpy as np

from agents.mapping import CELL_M, OCCUPIED, Grid, cell_of, centre_of, window

SOFT_M = 0.7
SOFT_GAIN = 4.0
LETHAL_COST = 200.0
NARROW_COST = 5.0
TIGHT_COST = 25.0
"""Per metre, a cell inside the hard margin with no echo within the body less 0.1 m (``cost_map``'s
``tight_m``): dear enough that a real way round is taken, cheap enough that a gap the map's margins shut
(a cone's wing evidence on its jambs) is tried before a long way through unseen cells."""
UNKNOWN_GAIN = 1.0
"""A cell no scan has seen costs this times its distance cost. 1.5 kept ways through the map's
holes (walls the sonar saw edge on) from being preferred to a known passage, but bent paths in the
open toward mapped cells: the leader's extra turns put the formation's turn rate at its limit
under 0.3 s of delay (tests/test_delay.py). Off (1.0) until it can apply to holes only."""
MAX_EXPANSIONS = 60000
TABU_M = 0.3
"""A tabu point (where the leader got stuck) blocks the cells within this of it."""

_RING = math.ceil(SOFT_M / CELL_M)
_OFFSETS = sorted(
    ((math.hypot(dy, dx) * CELL_M, dy, dx) for dy in range(-_RING, _RING + 1) for dx in range(-_RING, _RING + 1)
     if math.hypot(dy, dx) * CELL_M <= SOFT_M + 1e-9),
)
_STEPS = tuple((dy, dx, math.hypot(dy, dx)) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx)


_OFF_D = np.array([d for d, _, _ in _OFFSETS])
_OFF_DY = np.array([dy for _, dy, _ in _OFFSETS])
_OFF_DX = np.array([dx for _, _, dx in _OFFSETS])
SPARSE_CELLS = 8
"""distance_map stamps each occupied cell's ring (a few thousand writes for a typical map) while fewer than
one cell in this many is occupied, and shifts the whole map once per ring offset otherwise; both give the
same distances."""


def distance_map(occ: np.ndarray) -> np.ndarray:
    """Distance [m] from each cell centre to the nearest occupied cell centre, capped at SOFT_M + CELL_M."""
    ny, nx = occ.shape
    far = SOFT_M + CELL_M
    dist = np.full((ny, nx), far)
    ys, xs = np.nonzero(occ)
    if not ys.size:
        return dist
    if ys.size * SPARSE_CELLS < occ.size:  # a few echoes (the common map): the ring round each, nearest kept
        oy, ox = ys[:, None] + _OFF_DY, xs[:, None] + _OFF_DX
        keep = (oy >= 0) & (oy < ny) & (ox >= 0) & (ox < nx)
        np.minimum.at(dist.reshape(-1), (oy * nx + ox)[keep], np.broadcast_to(_OFF_D, oy.shape)[keep])
        return dist
    for d, dy, dx in reversed(_OFFSETS):  # farthest first: nearer rings overwrite
        src = occ[max(0, -dy):ny - max(0, dy), max(0, -dx):nx - max(0, dx)]
        dst = dist[max(0, dy):ny - max(0, -dy), max(0, dx):nx - max(0, -dx)]
        dst[src] = d
    return dist


def cost_map(
    g: Grid, lethal_m: float, tabu: tuple[tuple[float, float], ...] = (), hard_m: float | None = None,
    region: tuple[int, int, int, int] | None = None, tight_m: float | None = None,
) -> np.ndarray:
    """Per-metre cost of entering each cell; the cells within TABU_M of a ``tabu`` point (where the
    leader got stuck) count as occupied. ``hard_m`` (default ``lethal_m``): closer than this is
    lethal, between it and ``lethal_m`` narrow. ``region`` (y0, y1, x0, x1), e.g. a far goal's
    :func:`search_region`: only its cells are computed (exactly as over the whole grid: a cell's
    cost depends on the occupancy within SOFT_M of it), the others are LETHAL_COST."""
    if region is None:
        y0, y1, x0, x1 = 0, g.ny, 0, g.nx
    else:  # the region, and the ring of cells its distances see
        y0, y1, x0, x1 = max(0, region[0] - _RING), min(g.ny, region[1] + _RING), max(0, region[2] - _RING), \
            min(g.nx, region[3] + _RING)
    lo = window(g, y0, y1, x0, x1)
    occ = lo > OCCUPIED  # mapping.occupied() over the cells computed
    if tabu:
        k = int(TABU_M / CELL_M)
        for x, y in tabu:
            iy, ix = cell_of(g, x, y)
            for dy in range(-k, k + 1):
                for dx in range(-k, k + 1):
                    if dy * dy + dx * dx <= k * k and y0 <= iy + dy < y1 and x0 <= ix + dx < x1:
                        occ[iy + dy - y0, ix + dx - x0] = True
    dist = distance_map(occ)
    soft = 1.0 + SOFT_GAIN * np.maximum(0.0, 1.0 - dist / SOFT_M)
    hard = lethal_m if hard_m is None else min(hard_m, lethal_m)
    soft = np.where(lo == 0.0, UNKNOWN_GAIN * soft, soft)
    cost = np.where(dist < hard, LETHAL_COST, np.where(dist < lethal_m, NARROW_COST, soft))
    if tight_m is not None:
        cost = np.where((dist < hard) & (dist >= tight_m), TIGHT_COST, cost)
    if region is None:
        return cost
    out = np.full((g.ny, g.nx), LETHAL_COST)
    ry0, ry1, rx0, rx1 = region
    out[ry0:ry1, rx0:rx1] = cost[ry0 - y0:ry1 - y0, rx0 - x0:rx1 - x0]
    return out


HEURISTIC_WEIGHT = 1.3
"""Weighted A*: the heuristic (straight-line distance) times this; paths within 30 % of the cheapest."""


PLAN_WINDOW_M = 30.0
"""A goal farther than this from the leader along either axis is planned for within the square of
this half-side around the leader: the search stops at the first cell it takes off the square's edge
and the path goes on straight to the goal (what lies beyond is unseen, so free at unit cost). The
search then costs the square, not the way to the goal (a goal 500 m ahead: 94 ms a re-plan before),
and so does the cost map the leader builds for it (:func:`search_region`, ``cost_map(region=...)``).
Every shipped scenario and evaluation world has its goals within it, so they plan as before."""


def _window(g: Grid, s: tuple[int, int], t: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1): the cells around start cell ``s`` to search when goal cell ``t`` is far; None if near."""
    k = math.ceil(PLAN_WINDOW_M / CELL_M - 1e-9)
    if abs(t[0] - s[0]) <= k and abs(t[1] - s[1]) <= k:
        return None
    return max(0, s[0] - k), min(g.ny, s[0] + k + 1), max(0, s[1] - k), min(g.nx, s[1] + k + 1)


def far_goal(g: Grid, start: tuple[float, float], goal: tuple[float, float]) -> bool:
    """Whether :func:`plan` plans for ``goal`` only within the window around ``start`` (PLAN_WINDOW_M)."""
    return _window(g, cell_of(g, *start), cell_of(g, *goal)) is not None


REGION_PAD = 3
"""Cells beyond the window that :func:`search_region` adds: :func:`path_cost` with a limit of
PLAN_WINDOW_M samples up to one step (CELL_M) past it."""


def search_region(g: Grid, start: tuple[float, float], goal: tuple[float, float]) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1): the cells whose cost :func:`plan` from ``start`` and :func:`path_cost` of
    paths from ``start`` with ``limit_m = PLAN_WINDOW_M`` read, for a far goal; None when the goal is
    near (then the whole grid is read)."""
    win = _window(g, cell_of(g, *start), cell_of(g, *goal))
    if win is None:
        return None
    y0, y1, x0, x1 = win
    p = REGION_PAD
    return max(0, y0 - p), min(g.ny, y1 + p), max(0, x0 - p), min(g.nx, x1 + p)


def plan(
    g: Grid, cost: np.ndarray, start: tuple[float, float], goal: tuple[float, float], forbid_m: float = 0.15,
) -> list[tuple[float, float]]:
    """Cell-centre waypoints from ``start`` to ``goal`` [m] (weighted A*, 8-connected); [] if none
    within the expansion budget. The first point is ``start`` itself, the last the goal's cell centre;
    for a far goal (:func:`far_goal`) the one before it is where the path leaves the search window.

    Never through an obstacle: the cells closer than ``forbid_m`` (centre to centre) to an occupied
    cell of ``g`` are forbidden, but for those within ESCAPE_M of the start (the way out for a robot
    pressed against an obstacle). A path the search finds over ``cost`` alone is kept when it enters no
    forbidden cell (then the search is as it always was); otherwise it searches again with them
    forbidden, and if there is no way, the path ends at the reached cell nearest the goal
    (:func:`partial`)."""
    s, t = cell_of(g, *start), cell_of(g, *goal)
    win = _window(g, s, t)
    y0, y1, x0, x1 = win if win is not None else (0, g.ny, 0, g.nx)
    w = x1 - x0 + 2  # a padded flat grid: the border cells are never entered
    padded = np.full((y1 - y0 + 2, w), -1.0)
    padded[1:-1, 1:-1] = cost[y0:y1, x0:x1] * CELL_M
    # An array of doubles, not a list: the search reads a few thousand of its cells, and a list of every
    # cell of the window (up to 600 x 600) cost more to build and free than the search itself.
    cl = array("d", padded.tobytes())
    src = (s[0] - y0 + 1) * w + s[1] - x0 + 1
    ty, tx = t[0] - y0 + 1, t[1] - x0 + 1  # the goal in padded cells (outside them when far)
    # a far goal: the window's edges that are not the grid's own (padded rows and columns)
    edge_rows = {r for r, inner in ((1, y0 > 0), (y1 - y0, y1 < g.ny)) if inner} if win is not None else set()
    edge_cols = {q for q, inner in ((1, x0 > 0), (x1 - x0, x1 < g.nx)) if inner} if win is not None else set()
    box = _Box(w=w, src=src, ty=ty, tx=tx, dst=ty * w + tx if win is None else -1, rows=edge_rows, cols=edge_cols)
    found = _search(cl, box)
    if found is None or found[0] < 0:
        return []
    end, came, _ = found
    pulled = _shortcut(_cells(came, end), w, cl)
    esc = _escape(src, w)
    if not _crosses(pulled, w, cl, LETHAL_COST * CELL_M - 1e-9, esc):  # no lethal cell at all: the common case
        return _polyline(g, pulled, w, start, (y0, x0), win is not None, t)
    deep = np.zeros(padded.shape, dtype=bool)
    deep[1:-1, 1:-1] = distance_map(window(g, y0, y1, x0, x1) > OCCUPIED) < forbid_m
    forbidden = deep.reshape(-1)
    forbidden[[i for i in esc if 0 <= i < forbidden.size]] = False
    safe = array("d", np.where(forbidden, -1.0, padded.reshape(-1)).tobytes())
    if not _crosses(pulled, w, safe, math.inf, esc):  # through a gap the margins shut, not an echo: as always
        return _polyline(g, pulled, w, start, (y0, x0), win is not None, t)
    found = _search(safe, box)
    if found is None:  # the budget ran out
        return []
    end, came, best = found
    reached = end >= 0
    if not reached:  # no way to the goal: to the reached cell nearest it
        end = min((i for i, b in enumerate(best) if b < math.inf),
                  key=lambda i: (math.hypot(ty - i // w, tx - i % w), best[i], i))
    return _polyline(g, _shortcut(_cells(came, end), w, safe), w, start, (y0, x0), win is not None and reached, t)


ESCAPE_M = 0.4
"""Forbidden cells this close to the start (cell to cell) may be crossed: the way out for a robot with an
echo in or next to its own cell. Too short to cross an obstacle to its far side."""


def partial(path: list[tuple[float, float]], g: Grid, goal: tuple[float, float]) -> bool:
    """Whether ``path`` (from :func:`plan`) stops short of ``goal``: no way to it that does not cross
    an echo (its end is the reachable cell nearest the goal)."""
    return bool(path) and cell_of(g, *path[-1]) != cell_of(g, *goal)


class _Box(msgspec.Struct, frozen=True):
    """A search's flat padded grid: row width, start, goal row and column, goal cell (-1: far), window edges."""

    w: int
    src: int
    ty: int
    tx: int
    dst: int
    rows: set[int]
    cols: set[int]


def _search(cl: Sequence[float], box: _Box) -> tuple[int, Sequence[int], Sequence[float]] | None:
    """Weighted A* over the flat costs ``cl`` (negative: never entered): (the cell reached, the parents,
    the costs so far). The cell is the goal's, or a window edge's (a far goal), or -1 when the open set ran
    out first; None when the expansion budget did."""
    w, ty, tx = box.w, box.ty, box.tx
    steps = tuple((dy * w + dx, d) for dy, dx, d in _STEPS)
    best = array("d", [math.inf]) * len(cl)
    came = array("q", [-1]) * len(cl)
    best[box.src] = 0.0
    heap = [(0.0, 0, box.src)]
    pushed = expanded = 0
    hw = HEURISTIC_WEIGHT * CELL_M
    far = box.dst < 0
    while heap and expanded < MAX_EXPANSIONS:
        _, _, c = heapq.heappop(heap)
        if c == box.dst or (far and (c // w in box.rows or c % w in box.cols)):
            return c, came, best
        gc = best[c]
        expanded += 1
        for off, d in steps:
            n = c + off
            k = cl[n]
            if k < 0.0:
                continue
            ng = gc + d * k
            if ng < best[n]:
                best[n] = ng
                came[n] = c
                ny, nx = divmod(n, w)
                pushed += 1
                heapq.heappush(heap, (ng + hw * math.hypot(ty - ny, tx - nx), pushed, n))
    return (-1, came, best) if not heap else None


def _cells(came: Sequence[int], c: int) -> list[int]:
    cells = [c]
    while came[cells[-1]] >= 0:
        cells.append(came[cells[-1]])
    cells.reverse()
    return cells


def _escape(src: int, w: int) -> set[int]:
    """The flat cells within ESCAPE_M of ``src``."""
    k = math.floor(ESCAPE_M / CELL_M + 1e-9)
    return {src + dy * w + dx for dy in range(-k, k + 1) for dx in range(-k, k + 1) if dy * dy + dx * dx <= k * k}


def _crosses(cells: list[int], w: int, cl: Sequence[float], lethal: float, allowed: set[int]) -> bool:
    """Whether the polyline through the flat ``cells`` enters a cell costing ``lethal`` or more (or a
    forbidden one) outside ``allowed``."""
    for a, b in itertools.pairwise(cells):
        ay, ax = divmod(a, w)
        by, bx = divmod(b, w)
        n = max(1, 2 * max(abs(by - ay), abs(bx - ax)))
        for k in range(n + 1):
            c = math.floor(ay + (by - ay) * k / n + 0.5) * w + math.floor(ax + (bx - ax) * k / n + 0.5)
            if (cl[c] >= lethal or cl[c] < 0.0) and c not in allowed:
                return True
    return False


def _polyline(
    g: Grid, cells: list[int], w: int, start: tuple[float, float], origin: tuple[int, int], edge: bool,
    t: tuple[int, int],
) -> list[tuple[float, float]]:
    """World points of the pulled flat ``cells`` from ``start`` on; the goal cell's centre appended when the
    last cell is a far goal's window edge (``edge``: the search stopped there)."""
    y0, x0 = origin
    pts = [start] + [centre_of(g, f // w - 1 + y0, f % w - 1 + x0) for f in cells[1:]]
    return [*pts, centre_of(g, *t)] if edge else pts


SHORTCUT_CELLS = 40
"""String pulling looks this many cells ahead along the grid path."""


def _line_ok(a: int, b: int, w: int, cl: Sequence[float], limit: float) -> bool:
    """Every cell the straight line between flat cells a and b crosses costs at most ``limit``."""
    ay, ax = divmod(a, w)
    by, bx = divmod(b, w)
    n = 2 * max(abs(by - ay), abs(bx - ax))
    for k in range(1, n):
        y = ay + (by - ay) * k / n
        x = ax + (bx - ax) * k / n
        k = cl[math.floor(y + 0.5) * w + math.floor(x + 0.5)]
        if k > limit or k < 0.0:  # dearer, or never entered (a forbidden cell: only in the second search)
            return False
    return True


def _shortcut(cells: list[int], w: int, cl: Sequence[float]) -> list[int]:
    """The grid path with its zigzags pulled straight where the straight line costs no more per
    cell than the path it replaces (so it never cuts closer to an obstacle)."""
    out, i = [cells[0]], 0
    while i < len(cells) - 1:
        j = min(len(cells) - 1, i + SHORTCUT_CELLS)
        while j > i + 1:
            limit = max(cl[c] for c in cells[i:j + 1])
            if _line_ok(cells[i], cells[j], w, cl, limit):
                break
            j -= 1
        out.append(cells[j])
        i = j
    return out


def carrot(path: list[tuple[float, float]], x: float, y: float, lookahead_m: float) -> tuple[float, float, int]:
    """The point ``lookahead_m`` from (x, y) along ``path``, from its point nearest (x, y) on; also
    that point's index."""
    i0 = min(range(len(path)), key=lambda i: (path[i][0] - x) * (path[i][0] - x) + (path[i][1] - y) * (path[i][1] - y))
    left = lookahead_m
    px, py = x, y  # measured from the robot: a robot off the path is drawn back onto it
    for j in range(i0, len(path)):
        qx, qy = path[j]
        d = math.hypot(qx - px, qy - py)
        if d >= left:
            f = left / d
            return px + f * (qx - px), py + f * (qy - py), i0
        left -= d
        px, py = qx, qy
    return path[-1][0], path[-1][1], i0


def _along(path: list[tuple[float, float]], start: int) -> Iterator[tuple[float, float, float]]:
    """Points every CELL_M along the path's segments from index ``start`` on: (x, y, step [m]).

    Lazy, so a look ``horizon_m`` ahead (:func:`blocked`) costs the horizon, not the whole path."""
    for j in range(start + 1, len(path)):
        (ax, ay), (bx, by) = path[j - 1], path[j]
        d = math.hypot(bx - ax, by - ay)
        n = max(1, math.ceil(d / CELL_M))
        for k in range(1, n + 1):
            yield ax + (bx - ax) * k / n, ay + (by - ay) * k / n, d / n


def rest_of(path: list[tuple[float, float]], x: float, y: float) -> list[tuple[float, float]]:
    """The path from (x, y) on: (x, y), then the vertices after the segment nearest (x, y)."""
    best, k = math.inf, 0
    for j in range(len(path) - 1):
        (ax, ay), (bx, by) = path[j], path[j + 1]
        ex, ey = bx - ax, by - ay
        L2 = ex * ex + ey * ey
        t = 0.0 if L2 == 0.0 else min(1.0, max(0.0, ((x - ax) * ex + (y - ay) * ey) / L2))
        dx, dy = ax + t * ex - x, ay + t * ey - y
        d = dx * dx + dy * dy
        if d < best:
            best, k = d, j
    return [(x, y), *path[k + 1:]]


def path_cost(g: Grid, cost: np.ndarray, path: list[tuple[float, float]], limit_m: float = math.inf) -> float:
    """The cost of driving along ``path`` over the per-metre ``cost`` map (sampled every CELL_M);
    past ``limit_m`` of it, the straight distance from there to the path's end (unit cost)."""
    total = run = 0.0
    for x, y, step in _along(path, 0):
        if run >= limit_m:
            return total + math.hypot(path[-1][0] - x, path[-1][1] - y)
        iy, ix = cell_of(g, x, y)
        total += step * float(cost[iy, ix])
        run += step
    return total


def blocked(g: Grid, path: list[tuple[float, float]], start: int, horizon_m: float, lethal_m: float) -> bool:
    """Whether the path from index ``start`` on, within ``horizon_m`` of it, passes closer than
    ``lethal_m`` to an occupied cell (centre to centre)."""
    k = math.ceil(lethal_m / CELL_M)
    cells = []
    run = 0.0
    for x, y, step in _along(path, max(0, start)):
        run += step
        if run > horizon_m:
            break
        cells.append(cell_of(g, x, y))
    if not cells:
        return False
    # one look at the cells round the whole stretch first: in open space nothing is occupied there
    y0, y1 = min(c[0] for c in cells) - k, max(c[0] for c in cells) + k + 1
    x0, x1 = min(c[1] for c in cells) - k, max(c[1] for c in cells) + k + 1
    if not bool((window(g, y0, y1, x0, x1) > OCCUPIED).any()):
        return False
    for iy, ix in cells:
        win = window(g, iy - k, iy + k + 1, ix - k, ix + k + 1) > OCCUPIED  # occupied(), locally
        if win.any():
            ys, xs = win.nonzero()
            dy, dx = ys + max(0, iy - k) - iy, xs + max(0, ix - k) - ix
            if bool(((dy * dy + dx * dx) * (CELL_M * CELL_M) < lethal_m * lethal_m).any()):
                return True
    return False
