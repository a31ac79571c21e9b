"""Seeded procedural worlds for evaluation suites: dense post fields, open fields,
doorways and corridors, U and V traps, walls near the goal, walled arenas.

Every world is a :class:`schemas.config.Scenario`. The draw of world ``index`` of a suite with
seed ``seed`` comes from ``numpy.random.default_rng([seed, index])`` (``random``/``integers``
only), so the same (suite, seed, index) is the same world on every machine.

Layout shared by all kinds: the leader starts at (0, 0) facing +x; the followers behind it in
their formation's slots; the goal at (GOAL_X_M, goal_y). A back wall (x = -3.5) and two side
walls (y = +-half width) close three sides of the course; the goal side is open (the walled arena,
``walled``, closes it too, and has a start box and a fence of posts across its field). Passability is
built in (posts are kept off a carved passage of a drawn radius) and checked independently by
``evaluate.passability``.
"""

from __future__ import annotations

import itertools
import math

import msgspec
import numpy as np

from fleetmath.formations import slot_offsets
from schemas.config import FollowerParams, FormationSwitch, Goal, LeaderParams, Obstacles, RobotSpec, Scenario
from schemas.messages import Circle, Segment

__all__ = ["FORMATION_FOR", "KINDS", "World", "generate", "suite_worlds", "walled_layout"]

GOAL_X_M = 14.0
FIELD_X0_M = 2.0
FIELD_X1_M = 12.0
BACK_X_M = -3.5
POST_R_M = 0.075
FORMATION_FOR = {1: "line", 2: "line", 3: "triangle", 4: "diamond", 5: "trapezoid"}
"""The formation a suite of n robots starts (and ends) in."""


class World(msgspec.Struct, frozen=True, kw_only=True):
    """A generated world and what the generator knows about it (for the report)."""

    scenario: Scenario
    kind: str
    index: int
    passage_m: float
    """Radius of the passage carved through the obstacles [m] (a disc this big fits along it)."""
    density_ppm2: float
    """Obstacles per square metre of the field."""


def _walls(half_w: float, x_end: float) -> list[Segment]:
    return [
        Segment(x1_m=BACK_X_M, y1_m=-half_w, x2_m=BACK_X_M, y2_m=half_w),
        Segment(x1_m=BACK_X_M, y1_m=half_w, x2_m=x_end, y2_m=half_w),
        Segment(x1_m=BACK_X_M, y1_m=-half_w, x2_m=x_end, y2_m=-half_w),
    ]


def _passage(rng: np.random.Generator, half_w: float, p: float, goal_y: float) -> list[tuple[float, float]]:
    """A smooth random polyline from the start area through the field to the goal."""
    lim = max(0.0, half_w - p - 0.3)
    pts = [(0.5, 0.0)]
    y = 0.0
    x = FIELD_X0_M - 0.5
    while x < FIELD_X1_M + 0.5:
        y = min(lim, max(-lim, y + (2.0 * float(rng.random()) - 1.0) * 1.2))
        pts.append((x, y))
        x += 1.5
    pts.append((FIELD_X1_M + 1.0, goal_y))
    pts.append((GOAL_X_M, goal_y))
    return pts


def _seg_dist(x: float, y: float, a: tuple[float, float], b: tuple[float, float]) -> float:
    ex, ey = b[0] - a[0], b[1] - a[1]
    L2 = ex * ex + ey * ey
    t = 0.0 if L2 == 0.0 else min(1.0, max(0.0, ((x - a[0]) * ex + (y - a[1]) * ey) / L2))
    return math.hypot(x - a[0] - t * ex, y - a[1] - t * ey)


def _poly_dist(x: float, y: float, poly: list[tuple[float, float]]) -> float:
    return min(_seg_dist(x, y, poly[i], poly[i + 1]) for i in range(len(poly) - 1))


def _scatter(
    rng: np.random.Generator, n: int, half_w: float, keep_off: list[tuple[float, float]], p: float,
    r_lo: float, r_hi: float, placed: list[Circle] | None = None,
) -> list[Circle]:
    """Up to n posts in the field, none overlapping another (or one of ``placed``) and none within p of
    ``keep_off``."""
    posts: list[Circle] = []
    for _ in range(n * 20):
        if len(posts) >= n:
            break
        x = FIELD_X0_M + (FIELD_X1_M - FIELD_X0_M) * float(rng.random())
        y = -half_w + 0.1 + (2.0 * half_w - 0.2) * float(rng.random())
        r = r_lo + (r_hi - r_lo) * float(rng.random())
        if _poly_dist(x, y, keep_off) < p + r:
            continue
        if any(math.hypot(x - c.x_m, y - c.y_m) < r + c.r_m + 0.02 for c in (*posts, *(placed or ()))):
            continue
        posts.append(Circle(x_m=round(x, 4), y_m=round(y, 4), r_m=round(r, 4)))
    return posts


def _robots(n: int, formation: str, spacing: float, offset_m: float) -> tuple[RobotSpec, ...]:
    out = [RobotSpec(id="r0", role="leader", x_m=0.0, y_m=0.0)]
    if n > 1:
        for i, (fw, left) in enumerate(slot_offsets(formation, n, spacing), start=1):
            out.append(RobotSpec(id=f"r{i}", role="follower", x_m=round(fw - offset_m, 4), y_m=round(left, 4)))
    return tuple(out)


def _dense(rng: np.random.Generator) -> tuple[Obstacles, float, float, float]:
    half_w = 5.0
    n = int(rng.integers(200, 351))
    p = 0.37 + 0.23 * float(rng.random())
    goal_y = 0.0
    poly = _passage(rng, half_w, p, goal_y)
    posts = _scatter(rng, n, half_w, poly, p, POST_R_M, POST_R_M)
    area = (FIELD_X1_M - FIELD_X0_M) * 2.0 * half_w
    return Obstacles(circles=tuple(posts), segments=tuple(_walls(half_w, FIELD_X1_M + 1.0))), p, len(posts) / area, 0.0


def _open(rng: np.random.Generator, density: float) -> tuple[Obstacles, float, float, float]:
    half_w = 5.0
    area = (FIELD_X1_M - FIELD_X0_M) * 2.0 * half_w
    p = 0.6 + 0.4 * float(rng.random())
    poly = _passage(rng, half_w, p, 0.0)
    posts = _scatter(rng, round(density * area), half_w, poly, p, 0.1, 0.3)
    return Obstacles(circles=tuple(posts), segments=tuple(_walls(half_w, FIELD_X1_M + 1.0))), p, len(posts) / area, 0.0


def _doorway(rng: np.random.Generator) -> tuple[Obstacles, float, float, float]:
    """A wall across the course with one doorway, or a corridor (two parallel walls) through it."""
    half_w = 4.0
    width = 0.9 + 0.7 * float(rng.random())
    yc = (2.0 * float(rng.random()) - 1.0) * (half_w - width - 0.5)
    x0 = 5.0 + 3.0 * float(rng.random())
    length = 0.1 if rng.random() < 0.5 else 1.5 + 2.5 * float(rng.random())
    lo, hi = yc - width / 2.0, yc + width / 2.0
    segs = _walls(half_w, FIELD_X1_M + 1.0)
    segs += [Segment(x1_m=x0, y1_m=-half_w, x2_m=x0, y2_m=lo), Segment(x1_m=x0, y1_m=hi, x2_m=x0, y2_m=half_w)]
    segs += [Segment(x1_m=x0, y1_m=lo, x2_m=x0 + length, y2_m=lo), Segment(x1_m=x0, y1_m=hi, x2_m=x0 + length, y2_m=hi)]
    segs += [Segment(x1_m=x0 + length, y1_m=-half_w, x2_m=x0 + length, y2_m=lo),
             Segment(x1_m=x0 + length, y1_m=hi, x2_m=x0 + length, y2_m=half_w)]
    return Obstacles(segments=tuple(_r(s) for s in segs)), width / 2.0, 0.0, 0.0


def _trap(rng: np.random.Generator) -> tuple[Obstacles, float, float, float]:
    """A U (or V) open toward the start, on the straight line to the goal."""
    half_w = 5.0
    depth = 1.5 + 1.5 * float(rng.random())
    width = 2.0 + 2.0 * float(rng.random())
    xb = 6.0 + 3.0 * float(rng.random())
    yc = (2.0 * float(rng.random()) - 1.0) * 0.5
    segs = _walls(half_w, FIELD_X1_M + 1.0)
    if rng.random() < 0.5:  # U
        segs += [Segment(x1_m=xb, y1_m=yc - width / 2, x2_m=xb, y2_m=yc + width / 2),
                 Segment(x1_m=xb - depth, y1_m=yc + width / 2, x2_m=xb, y2_m=yc + width / 2),
                 Segment(x1_m=xb - depth, y1_m=yc - width / 2, x2_m=xb, y2_m=yc - width / 2)]
    else:  # V: apex toward the goal
        segs += [Segment(x1_m=xb - depth, y1_m=yc + width / 2, x2_m=xb, y2_m=yc),
                 Segment(x1_m=xb - depth, y1_m=yc - width / 2, x2_m=xb, y2_m=yc)]
    return Obstacles(segments=tuple(_r(s) for s in segs)), (half_w - width / 2 - abs(yc)) / 2, 0.0, 0.0


def _goalwall(rng: np.random.Generator) -> tuple[Obstacles, float, float, float]:
    """The goal 0.5-1.0 m in front of a wall across the course end, a few posts on the way."""
    half_w = 4.0
    gap = 0.5 + 0.5 * float(rng.random())
    segs = _walls(half_w, GOAL_X_M + gap)
    segs.append(Segment(x1_m=GOAL_X_M + gap, y1_m=-half_w, x2_m=GOAL_X_M + gap, y2_m=half_w))
    poly = _passage(rng, half_w, 0.8, 0.0)
    posts = _scatter(rng, 12, half_w, poly, 0.8, 0.1, 0.3)
    return Obstacles(circles=tuple(posts), segments=tuple(_r(s) for s in segs)), gap, len(posts) / 80.0, 0.0


ARENA_HALF_W_M = 4.5
"""Half width of the walled arena: its side walls lie inside the leader's map (which spans the start and
goal plus 5 m), so a plan can leave the arena through a wall if the planner lets it."""
ARENA_END_X_M = GOAL_X_M + 1.5
START_BOX_X_M = 1.0
START_BOX_HALF_W_M = 2.0
START_DOOR_HALF_W_M = 1.2
FENCE_GAP_M = 0.3
"""Surface gap between neighbouring fence posts (and the last post and the wall): under the robot's
diameter, so the fence is passed at its one gap, of the world's drawn narrowest passage."""
FENCE_FLAT_M = 0.8
"""The passage runs straight (along x) this far either side of the fence, so its posts keep the
carved radius off it."""


def walled_layout(seed: int, index: int) -> dict[str, float]:
    """What the walled arena of (seed, index) was drawn with: the passage radius ``p`` [m] (the
    fence's gap is 2 p wide), the fence's x and the gap's centre y [m]."""
    rng = np.random.default_rng([seed, index])
    p = 0.37 + 0.23 * float(rng.random())
    xf = 4.0 + 6.0 * float(rng.random())
    poly = _walled_passage(rng, p, xf)
    return {"p": p, "fence_x": xf, "gap_y": _y_at(poly, xf)}


def _y_at(poly: list[tuple[float, float]], x: float) -> float:
    for (ax, ay), (bx, by) in itertools.pairwise(poly):
        if ax <= x <= bx and bx > ax:
            return ay + (by - ay) * (x - ax) / (bx - ax)
    return poly[-1][1]


def _walled_passage(rng: np.random.Generator, p: float, xf: float) -> list[tuple[float, float]]:
    """The carved passage of a walled arena: straight through the start box's door, a random polyline
    through the field, flat for FENCE_FLAT_M either side of the fence at x = ``xf``."""
    raw = _passage(rng, ARENA_HALF_W_M, p, 0.0)
    lim = START_DOOR_HALF_W_M - p
    raw = [raw[0], (START_BOX_X_M, 0.0),
           *((x, min(lim, max(-lim, y))) if x < FIELD_X0_M else (x, y) for x, y in raw[1:])]
    yc = _y_at(raw, xf)
    keep = [q for q in raw if abs(q[0] - xf) >= FENCE_FLAT_M]
    i = next(k for k, q in enumerate(keep) if q[0] > xf)
    return [*keep[:i], (xf - FENCE_FLAT_M, yc), (xf + FENCE_FLAT_M, yc), *keep[i:]]


def _fence(xf: float, yc: float, p: float) -> list[Circle]:
    """Posts across the arena at x = ``xf``, FENCE_GAP_M apart, but for a gap of 2 ``p`` centred on ``yc``."""
    pitch = 2.0 * POST_R_M + FENCE_GAP_M
    posts = []
    for side in (1.0, -1.0):
        y = yc + side * (p + POST_R_M)
        while abs(y) + POST_R_M < ARENA_HALF_W_M:
            posts.append(Circle(x_m=round(xf, 4), y_m=round(y, 4), r_m=POST_R_M))
            y += side * pitch
    return posts


def _walled(rng: np.random.Generator) -> tuple[Obstacles, float, float, float]:
    """A walled arena: a start box (door 2.4 m wide toward the field), a field of 0.15 m posts crossed by
    a fence whose one gap is the world's narrowest passage (radius drawn from 0.37-0.60 m), the goal
    beyond, walls all round."""
    half_w = ARENA_HALF_W_M
    p = 0.37 + 0.23 * float(rng.random())
    xf = 4.0 + 6.0 * float(rng.random())
    poly = _walled_passage(rng, p, xf)
    fence = _fence(xf, _y_at(poly, xf), p)
    n = int(rng.integers(150, 301))
    posts = _scatter(rng, n, half_w, poly, p, POST_R_M, POST_R_M, fence)
    b, e, h, sh, dh = BACK_X_M, ARENA_END_X_M, half_w, START_BOX_HALF_W_M, START_DOOR_HALF_W_M
    segs = [Segment(x1_m=b, y1_m=-h, x2_m=b, y2_m=h), Segment(x1_m=b, y1_m=h, x2_m=e, y2_m=h),
            Segment(x1_m=b, y1_m=-h, x2_m=e, y2_m=-h), Segment(x1_m=e, y1_m=-h, x2_m=e, y2_m=h)]
    for s in (1.0, -1.0):  # the start box: side walls from the back wall, the door's jambs
        segs += [Segment(x1_m=b, y1_m=s * sh, x2_m=START_BOX_X_M, y2_m=s * sh),
                 Segment(x1_m=START_BOX_X_M, y1_m=s * sh, x2_m=START_BOX_X_M, y2_m=s * dh)]
    area = (FIELD_X1_M - FIELD_X0_M) * 2.0 * half_w
    return Obstacles(circles=tuple(fence + posts), segments=tuple(segs)), p, (len(fence) + len(posts)) / area, 0.0


def _r(s: Segment) -> Segment:
    return Segment(x1_m=round(s.x1_m, 4), y1_m=round(s.y1_m, 4), x2_m=round(s.x2_m, 4), y2_m=round(s.y2_m, 4))


KINDS = {
    "dense": _dense,
    "open-sparse": lambda rng: _open(rng, 0.1),
    "open-medium": lambda rng: _open(rng, 0.25),
    "open-dense": lambda rng: _open(rng, 0.5),
    "doorway": _doorway,
    "trap": _trap,
    "goalwall": _goalwall,
    "walled": _walled,
}
"""World kinds: name -> draw(rng) -> (obstacles, passage radius [m], density [1/m^2], goal y [m])."""


def generate(
    kind: str, seed: int, index: int, robots: int = 1, duration_s: float = 100.0,
    leader: LeaderParams | None = None, follower: FollowerParams | None = None,
) -> World:
    """World ``index`` of kind ``kind`` for ``seed``, with ``robots`` robots (1-5).

    Formations of 2-5 robots start in FORMATION_FOR[robots]; in every kind with a field they are
    scheduled to switch to a line 1.5 m before it and back after it.
    """
    rng = np.random.default_rng([seed, index])
    obstacles, passage, density, goal_y = KINDS[kind](rng)
    formation = FORMATION_FOR[robots]
    fp = follower or FollowerParams()
    schedule: tuple[FormationSwitch, ...] = ()
    if robots > 2:
        schedule = (FormationSwitch(formation="line", x_m=FIELD_X0_M - 1.5, y_m=0.0, near_m=1.0),
                    FormationSwitch(formation=formation, x_m=GOAL_X_M, y_m=goal_y, near_m=1.5))
    scn = Scenario(
        name=f"{kind}-s{seed}-w{index}-n{robots}",
        description=f"generated: kind {kind}, seed {seed}, world {index}, {robots} robots",
        robots=_robots(robots, formation, 1.0, fp.offset_m),
        goal=Goal(x_m=GOAL_X_M, y_m=goal_y),
        duration_s=duration_s,
        seed=seed,
        formation=formation,
        obstacles=obstacles,
        schedule=schedule,
        leader=leader or LeaderParams(),
        follower=fp,
    )
    return World(scenario=scn, kind=kind, index=index, passage_m=round(passage, 4), density_ppm2=round(density, 4))


def suite_worlds(kind: str, seed: int, n: int, robots: int = 1, duration_s: float = 100.0) -> list[World]:
    """The first ``n`` worlds of a suite."""
    return [generate(kind, seed, i, robots, duration_s) for i in range(n)]
