"""Uniform-grid bucket indexes: which obstacles and robots can matter near a point.

The world's queries (sonar casting, sub-step contacts, hull clearance) are a min or an any over
candidates. These indexes only prune candidates that cannot take part: every query returns a
superset of the items the exact test can accept, and the caller then runs the very same float
test on each candidate as the brute-force scan would, so results are bit-identical (a min over
float64 values is exact in any order). Cells are squares of side ``cell`` [m]; an item goes into
every cell its bounding box overlaps (``floor`` is monotone, so an overlap of the boxes is an
overlap of the cell ranges), or, when it spans more than :data:`MAX_ITEM_CELLS` cells (a long
diagonal wall), into a list every query returns. Close pairs of points (robots) come from a
sort and sweep along one axis (:func:`close_pairs`). Built deterministically from the inputs
only (stable sorts); pure (no I/O), integer bookkeeping plus ``+ - * /``, ``floor`` and
comparisons (docs/NUMERICS.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import accumulate

import numpy as np

__all__ = [
    "MAX_ITEM_CELLS", "BoxGrid", "CellRuns", "block_pairs", "box_grid", "cell_runs", "close_pairs", "point_grid",
    "point_neighbours", "point_runs",
]

MAX_ITEM_CELLS = 1024
"""An item whose bounding box covers more cells than this is a candidate of every query."""
MAX_QUERY_CELLS = 256
"""A query box covering more cells than this is answered by "scan everything" (None)."""
MAX_SWEEP = 256
""":func:`close_pairs` gives up (None: test every pair) when more points than this are close along its axis."""


def _cell(v: float, v0: float, cell: float) -> int:
    """The cell index of coordinate ``v`` (monotone non-decreasing in ``v``)."""
    return math.floor((v - v0) / cell)


@dataclass(frozen=True, eq=False)
class BoxGrid:
    """Bounding boxes of items bucketed in square cells; build it with :func:`box_grid`.

    Attributes:
        x0, y0: the corner of cell (0, 0) [m] (the smallest bounding-box corner).
        cell: cell side [m].
        n: number of items (ids 0..n-1).
        buckets: (i, j) -> ascending ids of the items whose box overlaps cell (i, j).
        big: ascending ids of items covering more than :data:`MAX_ITEM_CELLS` cells (or non-finite).
        blocks: memo of :meth:`block` (3 x 3 cell neighbourhoods as int64 arrays).
    """

    x0: float
    y0: float
    cell: float
    n: int
    buckets: dict[tuple[int, int], tuple[int, ...]]
    big: tuple[int, ...]
    blocks: dict[tuple[int, int], np.ndarray] = field(default_factory=dict, repr=False)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """The cell (i, j) holding point (x, y) [m] (finite)."""
        return _cell(x, self.x0, self.cell), _cell(y, self.y0, self.cell)

    def query(self, x_lo: float, y_lo: float, x_hi: float, y_hi: float) -> list[int] | None:
        """Ascending ids of every item whose bounding box overlaps the box [x_lo, x_hi] x [y_lo, y_hi].

        May include items that do not overlap it. None when the box is not finite or spans more
        than :data:`MAX_QUERY_CELLS` cells: the caller then scans all items.
        """
        if not (math.isfinite(x_lo) and math.isfinite(y_lo) and math.isfinite(x_hi) and math.isfinite(y_hi)):
            return None
        i0, j0 = self.cell_of(x_lo, y_lo)
        i1, j1 = self.cell_of(x_hi, y_hi)
        if (i1 - i0 + 1) * (j1 - j0 + 1) > MAX_QUERY_CELLS:
            return None
        get = self.buckets.get
        if i0 == i1 and j0 == j1 and not self.big:
            return list(get((i0, j0), ()))
        found = set(self.big)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                b = get((i, j))
                if b:
                    found.update(b)
        return sorted(found)

    def blocks_of(self, xs: np.ndarray, ys: np.ndarray) -> list[np.ndarray]:
        """:meth:`block` of the cell of each point (xs[k], ys[k]) [m] (finite)."""
        ci = np.floor((xs - self.x0) / self.cell).astype(np.int64).tolist()
        cj = np.floor((ys - self.y0) / self.cell).astype(np.int64).tolist()
        memo, block = self.blocks, self.block
        out = []
        for key in zip(ci, cj, strict=True):
            got = memo.get(key)
            out.append(block(*key) if got is None else got)
        return out

    def block(self, i: int, j: int) -> np.ndarray:
        """Ascending ids (int64) of the items in the 3 x 3 cells around cell (i, j), plus the big ones.

        With ``cell`` at least the query half-width, this covers every box within that half-width
        (per axis) of any point of cell (i, j). Memoised.
        """
        got = self.blocks.get((i, j))
        if got is None:
            if len(self.blocks) > 100_000:
                self.blocks.clear()
            found = set(self.big)
            for a in (i - 1, i, i + 1):
                for b in (j - 1, j, j + 1):
                    found.update(self.buckets.get((a, b), ()))
            got = np.array(sorted(found), dtype=np.int64)
            got.setflags(write=False)
            self.blocks[(i, j)] = got
        return got


def box_grid(bboxes: Sequence[tuple[float, float, float, float]], cell: float) -> BoxGrid:
    """Bucket items by their bounding boxes (x_min, y_min, x_max, y_max) [m] in cells of side ``cell`` [m].

    Args:
        bboxes: one box per item, in id order.
        cell: cell side [m] (> 0, finite).

    Returns:
        The grid.
    """
    finite = [b for b in bboxes if all(math.isfinite(v) for v in b)]
    x0 = min((b[0] for b in finite), default=0.0)
    y0 = min((b[1] for b in finite), default=0.0)
    buckets: dict[tuple[int, int], list[int]] = {}
    big: list[int] = []
    for k, b in enumerate(bboxes):
        if not all(math.isfinite(v) for v in b):
            big.append(k)
            continue
        i0, j0 = _cell(b[0], x0, cell), _cell(b[1], y0, cell)
        i1, j1 = _cell(b[2], x0, cell), _cell(b[3], y0, cell)
        if (i1 - i0 + 1) * (j1 - j0 + 1) > MAX_ITEM_CELLS:
            big.append(k)
            continue
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                buckets.setdefault((i, j), []).append(k)
    frozen = {key: tuple(v) for key, v in buckets.items()}
    return BoxGrid(x0=x0, y0=y0, cell=cell, n=len(bboxes), buckets=frozen, big=tuple(big))


def _buckets(keys: list[tuple[int, int]]) -> dict[tuple[int, int], list[int]]:
    """Cell -> ascending ids of the points in it."""
    buckets: dict[tuple[int, int], list[int]] = {}
    for k, key in enumerate(keys):
        b = buckets.get(key)
        if b is None:
            buckets[key] = [k]
        else:
            b.append(k)
    return buckets


def point_grid(xs: np.ndarray, ys: np.ndarray, cell: float) -> BoxGrid:
    """Bucket points (xs[k], ys[k]) [m] (finite) in cells of side ``cell`` [m]: a :class:`BoxGrid`
    of zero-size boxes, so :meth:`BoxGrid.block` of a cell holds every point within ``cell`` per
    axis of any point of that cell."""
    if len(xs) == 0:
        return BoxGrid(x0=0.0, y0=0.0, cell=cell, n=0, buckets={}, big=())
    x0, y0 = float(xs.min()), float(ys.min())
    ci = np.floor((xs - x0) / cell).astype(np.int64).tolist()
    cj = np.floor((ys - y0) / cell).astype(np.int64).tolist()
    frozen = {key: tuple(v) for key, v in _buckets(list(zip(ci, cj, strict=True))).items()}
    return BoxGrid(x0=x0, y0=y0, cell=cell, n=len(xs), buckets=frozen, big=())


def close_pairs(xs: np.ndarray, ys: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Every pair (i, j), i < j, whose coordinates differ by at most ``d`` [m] on both axes, by
    sort and sweep along the axis of larger spread (others may be included too: the test is on
    the rounded differences, and the caller's exact test decides).

    Returns:
        Arrays (i, j) of equal length, in no particular order; None when more than
        :data:`MAX_SWEEP` points fall within ``d`` along the sweep axis (the caller tests every pair).
    """
    n = len(xs)
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a, b = (xs, ys) if float(xs.max() - xs.min()) >= float(ys.max() - ys.min()) else (ys, xs)
    order = np.argsort(a, kind="stable")
    sa, sb = a[order], b[order]
    pi: list[np.ndarray] = []
    pj: list[np.ndarray] = []
    for shift in range(1, n):
        near = sa[shift:] - sa[:-shift] <= d
        if not near.any():
            break
        if shift > MAX_SWEEP:
            return None
        k = np.flatnonzero(near & (np.abs(sb[shift:] - sb[:-shift]) <= d))
        pi.append(order[k])
        pj.append(order[k + shift])
    if not pi:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    i, j = np.concatenate(pi), np.concatenate(pj)
    return np.minimum(i, j), np.maximum(i, j)


def point_neighbours(xs: Sequence[float], ys: Sequence[float], d: float, after: bool = False) -> list[list[int]] | None:
    """For each point, the ascending ids of the other points that may lie within ``d`` [m] per axis.

    Every j != i with |x_i - x_j| <= d and |y_i - y_j| <= d is included (others may be too).

    Args:
        xs: point x [m].
        ys: point y [m].
        d: reach [m] (> 0).
        after: only the ids j > i (each pair once).

    Returns:
        One list per point; None when ``d`` or a coordinate is not finite, or too many points are
        close along both axes (:func:`close_pairs`): the caller then tests every pair.
    """
    n = len(xs)
    ax, ay = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    if not (d > 0.0 and math.isfinite(d) and np.isfinite(ax).all() and np.isfinite(ay).all()):
        return None
    got = close_pairs(ax, ay, d * (1.0 + 1e-6))  # + slack for the rounding of the differences
    if got is None:
        return None
    i, j = got
    if not after:
        i, j = np.concatenate((i, j)), np.concatenate((j, i))
    out: list[list[int]] = [[] for _ in range(n)]
    key = i * n + j
    for p in np.argsort(key, kind="stable").tolist():
        out[int(i[p])].append(int(j[p]))
    return out


MAX_RUN_CELLS = 4_000_000
"""A :class:`CellRuns` spanning more cells than this is not built (the caller keeps the :class:`BoxGrid`)."""


@dataclass(frozen=True, eq=False)
class CellRuns:
    """Items bucketed in square cells, as one array sorted by cell: build it with :func:`cell_runs`
    or :func:`point_runs`. The cells (i, j) are numbered ``(i - i0) * h + (j - j0)`` row by row, so
    the cells j - 1 .. j + 1 of one row are one contiguous run of :attr:`ids`.

    Attributes:
        x0, y0: the corner of cell (0, 0) [m]; cell: cell side [m] (the :class:`BoxGrid` numbering).
        i0, j0, w, h: the first cell and the number of cells along x and y of the table.
        ids: item id of each entry, by cell, ascending within a cell.
        start: (w * h + 1,) index in :attr:`ids` of each cell's first entry (the last: ``len(ids)``).
        big: ids of the items in every answer (too many cells, or not finite).
    """

    x0: float
    y0: float
    cell: float
    i0: int
    j0: int
    w: int
    h: int
    ids: np.ndarray
    start: np.ndarray
    big: np.ndarray


def _runs(x0: float, y0: float, cell: float, ci: np.ndarray, cj: np.ndarray, item: np.ndarray,
          big: np.ndarray) -> CellRuns | None:
    """The :class:`CellRuns` of entries (cell (ci, cj), item); None when the table would be too large."""
    if not len(ci):
        return CellRuns(x0, y0, cell, 0, 0, 1, 1, np.zeros(0, dtype=np.int64), np.zeros(2, dtype=np.int64), big)
    i0, j0 = int(ci.min()), int(cj.min())
    w, h = int(ci.max()) - i0 + 1, int(cj.max()) - j0 + 1
    if w * h > MAX_RUN_CELLS:
        return None
    key = (ci - i0) * h + (cj - j0)
    order = np.argsort(key, kind="stable")  # entries come in item order: ascending ids per cell
    ks = key[order]
    start = np.full(w * h + 1, len(ks), dtype=np.int64)
    cells, first = np.unique(ks, return_index=True)
    start[cells] = first
    start = np.minimum.accumulate(start[::-1])[::-1].copy()  # an empty cell starts where the next one does
    return CellRuns(x0, y0, cell, i0, j0, w, h, item[order], start, big)


def point_runs(xs: np.ndarray, ys: np.ndarray, cell: float) -> CellRuns | None:
    """:func:`point_grid` as :class:`CellRuns` (the same cells)."""
    if len(xs) == 0:
        return _runs(0.0, 0.0, cell, xs.astype(np.int64), ys.astype(np.int64), np.zeros(0, dtype=np.int64),
                     np.zeros(0, dtype=np.int64))
    x0, y0 = float(xs.min()), float(ys.min())
    ci = np.floor((xs - x0) / cell).astype(np.int64)
    cj = np.floor((ys - y0) / cell).astype(np.int64)
    return _runs(x0, y0, cell, ci, cj, np.arange(len(xs), dtype=np.int64), np.zeros(0, dtype=np.int64))


def cell_runs(bboxes: Sequence[tuple[float, float, float, float]], cell: float) -> CellRuns | None:
    """:func:`box_grid` as :class:`CellRuns`: the same cells, the same big items."""
    g = box_grid(bboxes, cell)
    ci: list[int] = []
    cj: list[int] = []
    item: list[int] = []
    for (i, j), ids in g.buckets.items():
        ci += [i] * len(ids)
        cj += [j] * len(ids)
        item += ids
    as_int = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
    order = np.argsort(as_int(item), kind="stable")  # item order, then _runs keeps it within each cell
    return _runs(g.x0, g.y0, cell, as_int(ci)[order], as_int(cj)[order], as_int(item)[order], as_int(g.big))


def block_pairs(runs: CellRuns, xs: np.ndarray, ys: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(point, item) pairs: the items of the (2k + 1) x (2k + 1) cells around each point's cell plus
    the big ones (k = 1: what :meth:`BoxGrid.block` holds; an item in two of those cells comes twice).

    With cells of side ``reach / k`` this covers every item whose bounding box comes within ``reach``
    per axis of the point, less the rounding of the cell indices (a few ulp of the cell side).
    """
    n = len(xs)
    ci = np.floor((xs - runs.x0) / runs.cell).astype(np.int64) - runs.i0
    cj = np.floor((ys - runs.y0) / runs.cell).astype(np.int64) - runs.j0
    jlo, jhi = np.clip(cj - k, 0, runs.h - 1), np.clip(cj + k, 0, runs.h - 1)
    cols_ok = (cj + k >= 0) & (cj - k < runs.h)
    a_list, b_list = [], []
    for di in range(-k, k + 1):
        i = ci + di
        ok = cols_ok & (i >= 0) & (i < runs.w)
        row = np.where(ok, i, 0) * runs.h
        a = runs.start[row + jlo]
        a_list.append(a)
        b_list.append(np.where(ok, runs.start[row + jhi + 1], a))
    a = np.stack(a_list, axis=1).reshape(-1)
    lens = (np.stack(b_list, axis=1).reshape(-1) - a).tolist()
    ends = list(accumulate(lens))  # prefix sums of exact integers
    total = ends[-1] if ends else 0
    reps = np.array(lens, dtype=np.int64)
    first = np.array(ends, dtype=np.int64) - reps
    pos = np.repeat(a - first, reps) + np.arange(total, dtype=np.int64)
    point = np.repeat(np.arange((2 * k + 1) * n, dtype=np.int64) // (2 * k + 1), reps)
    item = runs.ids[pos]
    if len(runs.big):
        point = np.concatenate((point, np.repeat(np.arange(n, dtype=np.int64), len(runs.big))))
        item = np.concatenate((item, np.tile(runs.big, n)))
    return point, item
