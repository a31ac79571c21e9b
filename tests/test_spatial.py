"""The spatial index prunes only what cannot matter: indexed and brute-force results are bit-identical.

Seeded random worlds of posts, boxes, segments and robots (robots inside obstacles, touching each
other, on grid cell borders, headings along the axes so rays run along box edges and walls, rays
tangent to posts, obstacles straddling cells, long diagonal walls in the "big" list) are cast
both ways and stepped both ways; every float must be equal, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import world.geometry as geometry
import world.sim as sim
from schemas.config import Goal, Obstacles, RobotSpec, Scenario, SonarParams
from schemas.messages import Box, Circle, Segment
from world.geometry import ObstacleSet, near_shapes, near_shapes_many
from world.sonar import N_SONAR, P3DX_SONAR, cast_sonar, finish_ranges
from world.spatial import box_grid, close_pairs, point_neighbours


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def _world(rng: np.random.Generator, side: float) -> tuple[list[Circle], list[Box], list[Segment]]:
    """Random obstacles in [0, side]^2: posts of many sizes, boxes, walls (axis-aligned, diagonal, long)."""
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    circles = [Circle(x_m=u(0, side), y_m=u(0, side), r_m=float(rng.choice([0.05, u(0.01, 1.5)])))
               for _ in range(int(rng.integers(0, 60)))]
    boxes = []
    for _ in range(int(rng.integers(0, 12))):
        x, y = u(0, side), u(0, side)
        boxes.append(Box(x_min_m=x, y_min_m=y, x_max_m=x + u(0.01, 8.0), y_max_m=y + u(0.01, 8.0)))
    segs = []
    for _ in range(int(rng.integers(0, 12))):
        x, y = u(0, side), u(0, side)
        kind = int(rng.integers(0, 4))
        if kind == 0:
            segs.append(Segment(x1_m=x, y1_m=y, x2_m=x + u(-10, 10), y2_m=y))
        elif kind == 1:
            segs.append(Segment(x1_m=x, y1_m=y, x2_m=x, y2_m=y + u(-10, 10)))
        elif kind == 2:
            segs.append(Segment(x1_m=x, y1_m=y, x2_m=u(0, side), y2_m=u(0, side)))
        else:
            segs.append(Segment(x1_m=x, y1_m=y, x2_m=x, y2_m=y))  # zero length
    if rng.random() < 0.5:  # a long diagonal wall: more cells than MAX_ITEM_CELLS, in every query
        segs.append(Segment(x1_m=0.0, y1_m=0.0, x2_m=side, y2_m=side * 0.97))
    return circles, boxes, segs


def _poses(rng: np.random.Generator, side: float, n: int, obs: ObstacleSet, half: float) -> np.ndarray:
    """Random poses, a share of them on cell borders, at axis headings, inside obstacles, or with
    a ray tangent to a post."""
    p = np.column_stack([rng.uniform(-2, side + 2, n), rng.uniform(-2, side + 2, n), rng.uniform(-4, 4, n)])
    for i in range(n):
        trick = int(rng.integers(0, 8))
        if trick == 0:
            p[i, 2] = float(rng.integers(-4, 5)) * (math.pi / 2.0)
        elif trick == 1 and len(obs.boxes):  # on a box edge line, heading along an axis
            b = obs.boxes[int(rng.integers(0, len(obs.boxes)))]
            p[i, 0] = b[0] - P3DX_SONAR[0][0]
            p[i, 2] = 0.0
        elif trick == 2:  # centre exactly on a sonar-grid and shape-grid cell border
            p[i, 0] = float(np.floor(p[i, 0] / half)) * half
            p[i, 1] = float(np.floor(p[i, 1]))
        elif trick == 3 and len(obs.circles):  # transducer 3's ray tangent to a post
            cx, cy, r = obs.circles[int(rng.integers(0, len(obs.circles)))]
            th = float(p[i, 2])
            sx, sy, sa = P3DX_SONAR[3]
            d = (math.cos(th + sa), math.sin(th + sa))
            dist = float(rng.uniform(0.5, 6.0))
            ox, oy = cx - dist * d[0] + r * d[1], cy - dist * d[1] - r * d[0]
            p[i, 0] = ox - (math.cos(th) * sx - math.sin(th) * sy)
            p[i, 1] = oy - (math.sin(th) * sx + math.cos(th) * sy)
        elif trick == 4 and i > 0:  # touching the previous robot
            a = float(rng.uniform(-math.pi, math.pi))
            p[i, 0], p[i, 1] = p[i - 1, 0] + 0.5 * math.cos(a), p[i - 1, 1] + 0.5 * math.sin(a)
    return p


@pytest.mark.parametrize("seed", range(60))
def test_indexed_cast_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng([7, seed])
    side = float(rng.choice([5.0, 20.0, 60.0]))
    circles, boxes, segs = _world(rng, side)
    obs = ObstacleSet.from_map(circles, boxes, segs)
    max_range = float(rng.choice([5.0, 1.0, 12.0]))
    half = (0.3 + max_range) * 1.01 + 0.05
    n = int(rng.integers(1, 120))
    poses = _poses(rng, side, n, obs, half)
    bodies = poses[:, :2] if rng.random() < 0.8 else poses[: n // 2, :2]
    own = np.arange(n) if len(bodies) == n else np.full(n, -1)
    brute = cast_sonar(poses, obs, bodies, 0.25, own, max_range, indexed=False)
    fast = cast_sonar(poses, obs, bodies, 0.25, own, max_range, indexed=True)
    assert fast.shape == brute.shape == (n, N_SONAR)
    assert np.array_equal(fast, brute)
    params = SonarParams(max_range_m=max_range)
    assert _bits(finish_ranges(fast, params, None)) == _bits(finish_ranges(brute, params, None))
    assert np.isfinite(brute).any() or n * (len(circles) + len(boxes) + len(segs)) < 50  # something is seen


def test_indexed_cast_sees_what_matters() -> None:
    """The comparison is not vacuous: posts beyond the grid block and rays from inside boxes."""
    sx, sy, sa = P3DX_SONAR[3]
    ax, ay = math.cos(sa), math.sin(sa)
    obs = ObstacleSet.from_map(
        [Circle(x_m=sx + 4.6 * ax, y_m=sy + 4.6 * ay, r_m=0.05),
         Circle(x_m=39 + sx + 0.9 * ax, y_m=sy + 0.9 * ay, r_m=0.05)],
        [Box(x_min_m=-20.0, y_min_m=-20.0, x_max_m=-10.0, y_max_m=-10.0)],
        [Segment(x1_m=0.0, y1_m=3.0, x2_m=60.0, y2_m=3.0)],
    )
    poses = np.array([[0.0, 0.0, 0.0], [39.0, 0.0, 0.0], [-15.0, -15.0, 1.0], [20.0, 0.0, math.pi / 2]])
    for indexed in (False, True):
        d = cast_sonar(poses, obs, poses[:, :2], 0.25, np.arange(4), 5.0, indexed=indexed)
        assert d[0, 3] == pytest.approx(4.55, abs=1e-9)
        assert d[1, 3] == pytest.approx(0.85, abs=1e-9)
        assert (d[2] == 0.0).all()
        assert 2.5 < d[3].min() < 3.0  # the long wall at y = 3


def _scenario(rng: np.random.Generator, n: int) -> Scenario:
    side = math.sqrt(10.0 * n) * float(rng.uniform(0.3, 1.0))
    circles, boxes, segs = _world(rng, side)
    robots = tuple(
        RobotSpec(id=f"r{i}", role="leader" if i == 0 else "follower", x_m=float(rng.uniform(0, side)),
                  y_m=float(rng.uniform(0, side)), theta_deg=float(rng.uniform(-180, 180)))
        for i in range(n)
    )
    return Scenario(name="spatial", robots=robots, goal=Goal(x_m=0.0, y_m=0.0), substeps=int(rng.integers(1, 6)),
                    obstacles=Obstacles(circles=tuple(circles), boxes=tuple(boxes), segments=tuple(segs)))


@pytest.mark.parametrize("seed", range(12))
def test_indexed_world_step_equals_brute_force(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng([11, seed])
    scn = _scenario(rng, int(rng.integers(34, 160)))
    runs = []
    used: list[object] = []

    def spy(*args: object, **kw: object) -> object:
        used.append(close_pairs(*args, **kw))  # type: ignore[arg-type]
        return used[-1]

    monkeypatch.setattr(sim, "close_pairs", spy)
    for scan in (True, False):
        monkeypatch.setattr(sim, "PAIR_SCAN_MAX", 10**9 if scan else 0)
        monkeypatch.setattr(geometry, "SCAN_MAX_SHAPES", 10**9 if scan else 0)
        obs = sim.obstacles_of(scn)
        state = sim.initial_state(scn)
        crng = np.random.default_rng([seed])
        trace = []
        for _ in range(25):
            v = crng.uniform(-0.2, 0.75, len(scn.robots)).tolist()
            w = crng.uniform(-1.5, 1.5, len(scn.robots)).tolist()
            state = sim.world_step(state, {r.id: (a, b) for r, a, b in zip(scn.robots, v, w, strict=True)}, scn, obs)
            trace.append(state)
        runs.append(trace)
    for a, b in zip(*runs, strict=True):
        assert a == b  # msgspec structs: every float compared, ==  (and reprs below, for -0.0 and bits)
        assert repr(a) == repr(b)
    assert runs[0][-1].min_clearance_m < math.inf
    assert used and all(u is not None for u in used)  # the grid did answer (not a silent full scan)


@pytest.mark.parametrize("seed", range(20))
def test_near_shapes_grid_equals_scan(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng([13, seed])
    obs = ObstacleSet.from_map(*_world(rng, 30.0))
    pts = rng.uniform(-3, 33, (300, 2)).tolist()
    pts += [[float(np.floor(x)), float(y)] for x, y in rng.uniform(0, 30, (50, 2))]  # on cell borders
    qs = [0.0, 0.25, 0.3, 1.0, 3.7, 40.0, math.inf]
    monkeypatch.setattr(geometry, "SCAN_MAX_SHAPES", 10**9)
    want = [near_shapes(x, y, q, obs) for x, y in pts for q in qs]
    monkeypatch.setattr(geometry, "SCAN_MAX_SHAPES", 0)
    got = [near_shapes(x, y, q, obs) for x, y in pts for q in qs]
    assert got == want
    xs, ys = [p[0] for p in pts for _ in qs], [p[1] for p in pts for _ in qs]
    assert near_shapes_many(xs, ys, qs * len(pts), obs) == want
    assert any(w for w in want)


@pytest.mark.parametrize("layout", ["spread", "column", "grid"])
def test_point_neighbours_include_every_close_pair(layout: str) -> None:
    rng = np.random.default_rng(3)
    xs = rng.uniform(0, 50, 400).tolist()
    ys = rng.uniform(0, 50, 400).tolist()
    if layout == "column":  # all on one x: the sweep runs along y
        xs = [7.0] * 400
    elif layout == "grid":  # exactly d apart: pairs at the limit of the test
        xs = [float(k % 20) for k in range(400)]
        ys = [float(k // 20) for k in range(400)]
    for d in (0.3, 1.0, 2.5):
        near = point_neighbours(xs, ys, d)
        assert near is not None
        for i in range(len(xs)):
            want = [j for j in range(len(xs)) if j != i and abs(xs[i] - xs[j]) <= d and abs(ys[i] - ys[j]) <= d]
            assert set(want) <= set(near[i])
            assert near[i] == sorted(near[i]) and i not in near[i]
        after = point_neighbours(xs, ys, d, after=True)
        assert after == [[j for j in near[i] if j > i] for i in range(len(xs))]
    assert point_neighbours(xs, ys, math.inf) is None
    assert point_neighbours([], [], 1.0) == []
    assert point_neighbours([0.0] * 300, [0.0] * 300, 1.0) is None  # all close: the caller tests every pair


def test_box_grid_query_covers_overlaps_and_falls_back() -> None:
    rng = np.random.default_rng(5)
    boxes = []
    for x, y, w, h in rng.uniform(0, 1, (300, 4)).tolist():
        boxes.append((x * 40, y * 40, x * 40 + w * 6, y * 40 + h * 6))
    boxes.append((0.0, 0.0, 500.0, 500.0))  # too many cells: in every answer
    g = box_grid(boxes, 2.0)
    assert len(boxes) - 1 in g.big
    for x0, y0, s in rng.uniform(0, 1, (200, 3)).tolist():
        q = (x0 * 44 - 2, y0 * 44 - 2, x0 * 44 - 2 + s * 4, y0 * 44 - 2 + s * 4)
        got = g.query(*q)
        assert got is not None
        want = [k for k, b in enumerate(boxes) if b[0] <= q[2] and b[2] >= q[0] and b[1] <= q[3] and b[3] >= q[1]]
        assert set(want) <= set(got) and got == sorted(got)
    assert g.query(-math.inf, 0.0, 1.0, 1.0) is None
    assert g.query(0.0, 0.0, 1000.0, 1000.0) is None


_PROBE = """
import hashlib, struct, sys
import numpy as np
import world.geometry as geometry, world.sim as sim, world.sonar as sonar
from schemas.config import Goal, Obstacles, RobotSpec, Scenario, SonarParams
from schemas.messages import Box, Circle, Segment
rng = np.random.default_rng(21)
side = 30.0
scn = Scenario(
    name="probe", goal=Goal(x_m=0.0, y_m=0.0), seed=3, sonar=SonarParams(noise_std_m=0.01),
    robots=tuple(RobotSpec(id=f"r{i}", role="leader" if i == 0 else "follower", x_m=float(x), y_m=float(y),
                           theta_deg=float(t)) for i, (x, y, t) in enumerate(zip(
        rng.uniform(1, side - 1, 100), rng.uniform(1, side - 1, 100), rng.uniform(-180, 180, 100)))),
    obstacles=Obstacles(
        circles=tuple(Circle(x_m=float(x), y_m=float(y), r_m=0.05) for x, y in rng.uniform(0, side, (200, 2))),
        boxes=(Box(x_min_m=10.0, y_min_m=10.0, x_max_m=12.5, y_max_m=11.0),),
        segments=(Segment(x1_m=0.0, y1_m=0.0, x2_m=side, y2_m=0.0), Segment(x1_m=0.0, y1_m=0.0, x2_m=0.0, y2_m=side))),
)
out = []
for brute in (False, True):
    if brute:
        sim.PAIR_SCAN_MAX = geometry.SCAN_MAX_SHAPES = sonar.INDEX_MIN_WORK = 10 ** 9
    obs = sim.obstacles_of(scn)
    st = sim.initial_state(scn)
    h = hashlib.sha256()
    crng = np.random.default_rng(5)
    for _ in range(12):
        for row in sim.sense(st, scn, obs, scn.seed):
            h.update(struct.pack("16d", *row))
        cmds = {r.id: (float(v), float(w)) for r, v, w in zip(st.robots, crng.uniform(0, 0.75, 100),
                                                            crng.uniform(-1, 1, 100))}
        st = sim.world_step(st, cmds, scn, obs)
        h.update(repr(st).encode())
    out.append(h.hexdigest())
print(" ".join(out))
"""


def test_indexed_paths_same_bits_under_every_cpu_setting() -> None:
    """The indexed cast and step (100 robots, 200 posts, noise) equal the brute-force ones, in
    subprocesses under numpy without AVX-512, at its baseline, and glibc without FMA."""
    import subprocess
    import sys

    from tests.conftest import ROOT
    from tests.test_cpu_dispatch import SETTINGS, _env

    digests = {}
    for name, extra in SETTINGS.items():
        proc = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=_env(extra), capture_output=True,
                              text=True, timeout=600, check=False)
        assert proc.returncode == 0, f"{name}: {proc.stderr}"
        indexed, brute = proc.stdout.split()
        assert indexed == brute, name
        digests[name] = indexed
    assert len(set(digests.values())) == 1, digests


@pytest.mark.parametrize("seed", range(6))
def test_sector_prefilter_keeps_every_hit(seed: int) -> None:
    """Posts and bodies on rings around the near threshold of the sector prefilter, at bearings
    on and beside the octant borders and along the ray axes: indexed and brute-force casts agree."""
    from world import sonar

    rng = np.random.default_rng([23, seed])
    heading = float(rng.uniform(-math.pi, math.pi))
    circles = []
    for r in (0.01, 0.05, 0.25, 0.6):
        near = sonar._NEAR_FACTOR * (sonar._OFFSET_M + r + sonar._SLACK_M)
        for d in (near * 0.999, near, near * 1.001, near * 1.3, 4.9):
            bearings = [k * math.pi / 4 + e for k in range(8) for e in (-1e-3, 0.0, 1e-3)]
            bearings += [a + e for a in sonar._SA.tolist() for e in (-0.3, -0.25, 0.25, 0.3)]
            for b in bearings:
                circles.append(Circle(x_m=d * math.cos(heading + b), y_m=d * math.sin(heading + b), r_m=r))
    obs = ObstacleSet.from_map(circles)
    poses = np.array([[0.0, 0.0, heading]])
    for k in range(0, len(obs.circles), 7):  # a few at a time, so that each one is the nearest echo somewhere
        sub = ObstacleSet.from_map(circles[k:k + 7])
        brute = cast_sonar(poses, sub, poses[:, :2], 0.25, np.arange(1), 5.0, indexed=False)
        fast = cast_sonar(poses, sub, poses[:, :2], 0.25, np.arange(1), 5.0, indexed=True)
        assert np.array_equal(brute, fast)
    bodies = obs.circles[obs.circles[:, 2] == 0.25][:, :2]
    many = np.column_stack([np.zeros(1), np.zeros(1), np.full(1, heading)])
    brute = cast_sonar(many, ObstacleSet.from_map(), bodies, 0.25, np.full(1, -1), 5.0, indexed=False)
    fast = cast_sonar(many, ObstacleSet.from_map(), bodies, 0.25, np.full(1, -1), 5.0, indexed=True)
    assert np.array_equal(brute, fast) and np.isfinite(brute).any()


@pytest.mark.parametrize("seed", range(8))
def test_cell_runs_hold_what_the_grid_blocks_hold(seed: int) -> None:
    """block_pairs gives each point the items of BoxGrid.block (as a set), for boxes and for points."""
    from world.spatial import block_pairs, cell_runs, point_grid, point_runs

    rng = np.random.default_rng([29, seed])
    boxes = [(x, y, x + w, y + h) for x, y, w, h in zip(rng.uniform(-5, 40, 200), rng.uniform(-5, 40, 200),
                                                         rng.choice([0.0, 0.1, 3.0, 9.0], 200), rng.uniform(0, 2, 200),
                                                         strict=True)]
    boxes.append((0.0, 0.0, 1e5, 1e5))  # too many cells: big
    boxes.append((0.0, 0.0, math.inf, 1.0))  # not finite: big
    pts = np.column_stack([rng.uniform(-20, 60, 300), rng.uniform(-20, 60, 300)])
    pts[:40] = np.floor(pts[:40] / 5.3) * 5.3  # on cell borders

    def items_by_point(runs) -> list[set[int]]:
        """block_pairs' (point, item) pairs as each point's set of items."""
        p, item = block_pairs(runs, pts[:, 0], pts[:, 1])
        got: list[set[int]] = [set() for _ in pts]
        for a, b in zip(p.tolist(), item.tolist(), strict=True):
            got[a].add(b)
        return got

    for cell in (5.3, 2.0):
        g, runs = box_grid(boxes, cell), cell_runs(boxes, cell)
        assert runs is not None
        assert items_by_point(runs) == [set(g.block(*g.cell_of(x, y)).tolist()) for x, y in pts.tolist()]
        bodies = pts[::3]
        pg, pr = point_grid(bodies[:, 0], bodies[:, 1], cell), point_runs(bodies[:, 0], bodies[:, 1], cell)
        assert pr is not None
        assert items_by_point(pr) == [set(pg.block(*pg.cell_of(x, y)).tolist()) for x, y in pts.tolist()]


@pytest.mark.parametrize("k", [2, 3])
def test_finer_cell_runs_cover_the_reach(k: int) -> None:
    """With cells of reach / k, block_pairs(k) holds every box within reach (less a hair) per axis."""
    from world.spatial import block_pairs, cell_runs

    rng = np.random.default_rng([31, k])
    reach = 5.3
    boxes = [(x, y, x + w, y + w) for x, y, w in zip(rng.uniform(-5, 40, 400), rng.uniform(-5, 40, 400),
                                                     rng.choice([0.0, 0.1, 2.0], 400), strict=True)]
    runs = cell_runs(boxes, reach / k)
    assert runs is not None
    pts = rng.uniform(-10, 50, (300, 2))
    p, item = block_pairs(runs, pts[:, 0], pts[:, 1], k)
    got = [set() for _ in pts]
    for a, b in zip(p.tolist(), item.tolist(), strict=True):
        got[a].add(b)
    r = reach * (1.0 - 1e-9)
    for (x, y), have in zip(pts.tolist(), got, strict=True):
        want = {m for m, b in enumerate(boxes) if b[0] - r <= x <= b[2] + r and b[1] - r <= y <= b[3] + r}
        assert want <= have


@pytest.mark.parametrize("seed", range(8))
def test_indexed_cast_in_chunks_equals_brute_force(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The indexed cast taken a few robots at a time (CHUNK_ROBOTS) gives the brute-force floats."""
    from world import sonar

    monkeypatch.setattr(sonar, "CHUNK_ROBOTS", 7)
    rng = np.random.default_rng([37, seed])
    side = 20.0
    obs = ObstacleSet.from_map(*_world(rng, side))
    n = int(rng.integers(20, 90))
    poses = _poses(rng, side, n, obs, (0.3 + 5.0) * 1.01 + 0.05)
    own = np.arange(n)
    brute = cast_sonar(poses, obs, poses[:, :2], 0.25, own, 5.0, indexed=False)
    fast = cast_sonar(poses, obs, poses[:, :2], 0.25, own, 5.0, indexed=True)
    assert np.array_equal(fast, brute) and np.isfinite(brute).any()
