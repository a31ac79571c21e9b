"""The pure world step: response model, exact motion, Stage-like stall, contacts and sensing.

Per tick every robot's command joins its FIFO of commands in flight (``fleetmath.drive.delay_ticks``
long: the actuation delay); the one that falls due is saturated, quantised and rate-limited
(``fleetmath.drive.execute``), then integrated in
``scn.substeps`` exact sub-steps. The body is a circle of radius ``scn.robot_radius_m``. As in
Stage/MobileSim (docs/PIONEER.md section 3 "Stall"), a sub-step whose pose would overlap an obstacle
or another body while v != 0 is refused: the robot keeps its position, still rotates, has v = 0
for the rest of the tick and is stalled for this tick. Robots are resolved sub-step by
sub-step in scenario order, each against the poses the others hold at that moment, so two
bodies can never interpenetrate. Units: m, rad, s.

With more than :data:`PAIR_SCAN_MAX` robots the candidate robot pairs (sub-step partners, hull
clearance) come from a sort-and-sweep (``world.spatial.close_pairs``) and the nearby
obstacles from a grid (``world.geometry.near_pairs``); each candidate then meets the very
test the all-pairs scan applies, so the results are the same bits (tests/test_spatial.py). That
path (:func:`_world_step_many`) also does the per-robot arithmetic on arrays: the response model,
the arcs and the heading wrap through ``fleetmath.vector`` (the scalar kernels' operations,
element-wise: the same bits, tests/test_sim.py), and distances by sqrt only to find the few
candidates near a threshold or a minimum, which ``math.hypot`` then decides as the scalar scan does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import msgspec
import numpy as np

from fleetmath import vector
from fleetmath.drive import STOP, VelocityCommand, delay_ticks, execute
from schemas.config import DriveLimits, Scenario
from world.geometry import (
    ObstacleSet,
    Shape,
    approx_clearances,
    clearance_near,
    near_pairs,
    near_shapes,
    near_shapes_many,
    shape_clearance,
    wrap_angle,
)
from world.kinematics import unicycle_step
from world.sonar import cast_sonar, finish_ranges, gaussian_noise, noise_rng
from world.spatial import close_pairs, point_neighbours

__all__ = ["ObstacleSet", "RobotState", "WorldState", "initial_state", "obstacles_of", "sense", "world_step"]


class RobotState(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """Ground truth of one robot after a tick; v and w were executed over that tick.

    ``queue`` holds the commands received but not yet due, oldest first (the actuation delay):
    the next tick executes ``queue[0]`` and appends its own command. Not tracked by the cyclic
    garbage collector (``gc=False``): it holds strings, floats and tuples of them, never a cycle,
    and 10,000 robots a tick would otherwise set off full collections.
    """

    id: str
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float = 0.0
    w_radps: float = 0.0
    stalled: bool = False
    queue: tuple[VelocityCommand, ...] = ()


class WorldState(msgspec.Struct, frozen=True, kw_only=True, gc=False):
    """The whole world after ``tick`` ticks.

    ``contacts`` counts contact episodes (a robot going from not blocked to blocked);
    ``min_clearance_m`` is the smallest hull clearance seen at tick ends (obstacle clearance
    minus R, and centre distance minus 2R between robots; inf when there is nothing to hit);
    ``in_contact`` holds each robot's blocked flag of the last tick, for the rising edge.
    """

    tick: int
    robots: tuple[RobotState, ...]
    contacts: int = 0
    min_clearance_m: float = math.inf
    in_contact: tuple[bool, ...] = ()


def obstacles_of(scn: Scenario) -> ObstacleSet:
    """The precomputed obstacle set of a scenario."""
    o = scn.obstacles
    return ObstacleSet.from_map(o.circles, o.boxes, o.segments)


PAIR_SCAN_MAX = 32
"""Up to this many robots, robot pairs are tested all against all; above it through a grid
(``world.spatial.point_neighbours``), which yields the same pairs that pass each test."""


def _neighbours(xs: list[float], ys: list[float], d: float) -> list[list[int]] | None:
    """Per robot i, a superset of the robots j > i within ``d`` [m] per axis, ascending; None: test every pair."""
    return point_neighbours(xs, ys, d + 1e-9 * (1.0 + d), after=True)  # + slack for the exact test's rounding


def _obstacle_clearance(xs: list[float], ys: list[float], radius: float, q: float, obstacles: ObstacleSet) -> float:
    """Min over bodies of (clearance_near(x, y, q) - radius) [m]; the grid in one pass for many bodies."""
    if len(xs) <= PAIR_SCAN_MAX:
        return min((clearance_near(x, y, q, obstacles) - radius for x, y in zip(xs, ys, strict=True)),
                   default=math.inf)
    near = near_shapes_many(xs, ys, [q] * len(xs), obstacles)
    return min(
        (min((shape_clearance(s, x, y) for s in ns), default=math.inf) - radius  # = geometry.clearance_near
         for x, y, ns in zip(xs, ys, near, strict=True)),
        default=math.inf,
    )


def _hull_clearance(xs: list[float], ys: list[float], radius: float, bound: float, obstacles: ObstacleSet) -> float:
    """Min hull clearance of bodies at (xs, ys) [m], exact when below ``bound`` [m].

    Obstacles: centre clearance minus R; robot pairs: centre distance minus 2R. Otherwise the
    result is some value >= ``bound`` (many robots: pairs farther apart than ``bound + 2R`` are skipped).
    """
    best = _obstacle_clearance(xs, ys, radius, radius + max(bound, 0.0), obstacles)
    n = len(xs)
    near = None
    if n > PAIR_SCAN_MAX and math.isfinite(bound):
        near = _neighbours(xs, ys, max(bound, 0.0) + 2.0 * radius)
    if near is None:
        for i in range(n):
            for j in range(i + 1, n):
                best = min(best, math.hypot(xs[i] - xs[j], ys[i] - ys[j]) - 2.0 * radius)
        return best
    for i in range(n):
        for j in near[i]:
            best = min(best, math.hypot(xs[i] - xs[j], ys[i] - ys[j]) - 2.0 * radius)
    return best


def _start_clearance(xs: list[float], ys: list[float], radius: float, obstacles: ObstacleSet) -> float:
    """``_hull_clearance(xs, ys, radius, inf, obstacles)``, searched with growing finite bounds first.

    A result below the bound is exact (every term below it is among those computed, and each
    computed term is a term of the full minimum), so it is the full minimum to the bit.
    """
    if len(xs) > PAIR_SCAN_MAX:
        bound = 1.0
        for _ in range(8):
            got = _hull_clearance(xs, ys, radius, bound, obstacles)
            if got < bound:
                return got
            bound *= 4.0
    return _hull_clearance(xs, ys, radius, math.inf, obstacles)


def initial_state(scn: Scenario, obstacles: ObstacleSet | None = None) -> WorldState:
    """The world at tick 0: robots at their start poses, at rest.

    Args:
        scn: the scenario (start poses use theta_deg in degrees).
        obstacles: the scenario's obstacles when the caller has built them (:func:`obstacles_of`).

    Returns:
        The initial world state; ``min_clearance_m`` is that of the start poses.
    """
    queue = (STOP,) * delay_ticks(scn.limits, scn.dt_s)
    robots = tuple(
        RobotState(id=r.id, x_m=float(r.x_m), y_m=float(r.y_m), theta_rad=wrap_angle(math.radians(r.theta_deg)),
                   queue=queue)
        for r in scn.robots
    )
    clear = _start_clearance(
        [r.x_m for r in robots], [r.y_m for r in robots], scn.robot_radius_m,
        obstacles if obstacles is not None else obstacles_of(scn),
    )
    return WorldState(tick=0, robots=robots, min_clearance_m=clear, in_contact=(False,) * len(robots))


def _partners(robots: tuple[RobotState, ...], reach: list[float], radius: float) -> list[list[int]]:
    """For each robot, the others it could touch this tick (bounding-circle test)."""
    n = len(robots)
    out: list[list[int]] = [[] for _ in range(n)]
    near = None
    if n > PAIR_SCAN_MAX:
        xs, ys = [r.x_m for r in robots], [r.y_m for r in robots]
        near = _neighbours(xs, ys, 2.0 * radius + 1e-9 + 2.0 * max(reach))
    for i in range(n):
        for j in range(i + 1, n) if near is None else near[i]:
            d = math.hypot(robots[i].x_m - robots[j].x_m, robots[i].y_m - robots[j].y_m)
            if d - reach[i] - reach[j] <= 2.0 * radius + 1e-9:
                out[i].append(j)
                out[j].append(i)
    return out


def _blocked_static(x: float, y: float, shapes: list[Shape], radius: float) -> bool:
    """True when a body of ``radius`` at (x, y) would overlap one of ``shapes``."""
    return any(shape_clearance(s, x, y) < radius for s in shapes)


def _resolve(
    paths: list[list[tuple[float, float]]],
    near: list[list[Shape]],
    partners: list[list[int]],
    radius: float,
) -> tuple[list[int], list[bool]]:
    """Walk the sub-steps in scenario order; return each robot's reached index and blocked flag.

    ``paths[i][k]`` is robot i's planned position after k sub-steps, or a single entry (its
    final position) for a robot that needs no check; ``near[i]`` the obstacles it could reach.
    The position of robot i after the tick is ``paths[i][idx[i]]``.
    """
    n = len(paths)
    steps = max((len(p) for p in paths), default=1) - 1
    idx, blocked = [0] * n, [False] * n
    lim2 = (2.0 * radius) * (2.0 * radius)
    for k in range(1, steps + 1):
        for i in range(n):
            if blocked[i] or len(paths[i]) == 1:
                continue
            xi, yi = paths[i][k]
            hit = _blocked_static(xi, yi, near[i], radius)
            for j in partners[i]:
                if hit:
                    break
                xj, yj = paths[j][idx[j]]
                hit = (xi - xj) * (xi - xj) + (yi - yj) * (yi - yj) < lim2
            if hit:
                blocked[i] = True
            else:
                idx[i] = k
    return idx, blocked


def _due(r: RobotState, cmd: VelocityCommand) -> tuple[VelocityCommand, tuple[VelocityCommand, ...]]:
    """The command due this tick and the FIFO after it: the oldest queued one, or ``cmd`` itself."""
    cmd = VelocityCommand(float(cmd[0]), float(cmd[1]))
    if not r.queue:
        return cmd, ()
    return r.queue[0], (*r.queue[1:], cmd)


def _limited(r: RobotState, cmd: VelocityCommand, dt_s: float, limits: DriveLimits) -> tuple[float, float]:
    """Due command -> the (v, w) executed: saturation, quantisation, rate limit from the last executed one."""
    return execute(r.v_mps, r.w_radps, cmd[0], cmd[1], dt_s, limits)


def _arc_point(r: RobotState, v: float, w: float, t: float) -> tuple[float, float]:
    """Position [m] of robot ``r`` after ``t`` seconds [s] of the exact arc (v, w)."""
    x, y, _ = unicycle_step(r.x_m, r.y_m, r.theta_rad, v, w, t)
    return x, y


def _near_moving(
    robots: tuple[RobotState, ...], vw: list[tuple[float, float]], reach: list[float], radius: float,
    obstacles: ObstacleSet,
) -> list[list[Shape]]:
    """The obstacles each moving robot could reach this tick (none for a robot with v = 0)."""
    if len(robots) <= PAIR_SCAN_MAX:
        return [near_shapes(r.x_m, r.y_m, radius + reach[i], obstacles) if vw[i][0] != 0.0 else []
                for i, r in enumerate(robots)]
    moving = [i for i, (v, _) in enumerate(vw) if v != 0.0]
    found = near_shapes_many([robots[i].x_m for i in moving], [robots[i].y_m for i in moving],
                             [radius + reach[i] for i in moving], obstacles)
    out: list[list[Shape]] = [[] for _ in robots]
    for i, shapes in zip(moving, found, strict=True):
        out[i] = shapes
    return out


def _paths(
    robots: tuple[RobotState, ...], vw: list[tuple[float, float]], scn: Scenario, obstacles: ObstacleSet
) -> tuple[list[list[tuple[float, float]]], list[list[Shape]], list[list[int]]]:
    """Planned sub-step positions (only where a check is needed), nearby obstacles, partners."""
    steps, dt, radius = scn.substeps, scn.dt_s, scn.robot_radius_m
    reach = [abs(v) * dt for v, _ in vw]
    partners = _partners(robots, reach, radius)
    paths: list[list[tuple[float, float]]] = []
    near: list[list[Shape]] = []
    near_of = _near_moving(robots, vw, reach, radius, obstacles)
    for i, r in enumerate(robots):
        v, w = vw[i]
        shapes = near_of[i]
        if v == 0.0:
            path = [(r.x_m, r.y_m)]
        elif shapes or partners[i]:
            path = [(r.x_m, r.y_m)] + [_arc_point(r, v, w, k * dt / steps) for k in range(1, steps)]
            path.append(_arc_point(r, v, w, dt))
        else:
            path = [_arc_point(r, v, w, dt)]
        paths.append(path)
        near.append(shapes)
    return paths, near, partners


def _moved(
    robots: tuple[RobotState, ...],
    vw: list[tuple[float, float]],
    pos: list[tuple[float, float]],
    blocked: list[bool],
    dt_s: float,
    queues: list[tuple[VelocityCommand, ...]],
) -> tuple[RobotState, ...]:
    """The robots after the tick: new positions, rotated headings, executed (v, w), stall flags."""
    return tuple(
        RobotState(
            id=r.id,
            x_m=pos[i][0],
            y_m=pos[i][1],
            theta_rad=wrap_angle(r.theta_rad + vw[i][1] * dt_s),
            v_mps=0.0 if blocked[i] else vw[i][0],
            w_radps=vw[i][1],
            stalled=blocked[i],
            queue=queues[i],
        )
        for i, r in enumerate(robots)
    )


_TOL = 1e-9
"""Relative margin [m/m] by which an approximate distance (sqrt for ``math.hypot``, a few ulp off)
must clear a threshold before the exact scalar test is skipped: far above any rounding there."""


def _pairs_within(xs: np.ndarray, ys: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray] | None:
    """A superset of the pairs (i < j) within ``d`` [m] per axis (:func:`_neighbours`' reach and slack); None: all."""
    d = d + 1e-9 * (1.0 + d)
    if not (d > 0.0 and math.isfinite(d) and np.isfinite(xs).all() and np.isfinite(ys).all()):
        return None
    return close_pairs(xs, ys, d * (1.0 + 1e-6))


def _hypot_min(xs: np.ndarray, ys: np.ndarray, i: np.ndarray, j: np.ndarray) -> float:
    """min over the pairs of ``math.hypot(xs[i] - xs[j], ys[i] - ys[j])``, exactly (inf for none).

    The pairs whose sqrt distance is clearly above the smallest one cannot hold the minimum; the
    others (usually one) are computed with ``math.hypot`` as the scalar scan does.
    """
    if not len(i):
        return math.inf
    dx, dy = xs[i] - xs[j], ys[i] - ys[j]
    da = np.sqrt(dx * dx + dy * dy)
    m = float(da.min())
    near = np.flatnonzero(da <= m + _TOL * (1.0 + m)).tolist()
    return min(math.hypot(float(dx[k]), float(dy[k])) for k in near)


def _obstacle_clearance_many(xs: np.ndarray, ys: np.ndarray, radius: float, q: float, obstacles: ObstacleSet) -> float:
    """:func:`_obstacle_clearance` of many bodies: the same float (the exact minimum over the same pairs)."""
    got = near_pairs(xs, ys, np.full(len(xs), q), obstacles)
    if got is None:
        return _obstacle_clearance(xs.tolist(), ys.tolist(), radius, q, obstacles)
    pt, sid = got
    if not len(pt):
        return math.inf
    ca = approx_clearances(xs[pt], ys[pt], sid, obstacles)
    m = float(ca.min())
    near = np.flatnonzero(ca <= m + _TOL * (1.0 + abs(m))).tolist()
    shapes = obstacles.shapes
    return min(shape_clearance(shapes[int(sid[k])], float(xs[pt[k]]), float(ys[pt[k]])) for k in near) - radius


def _hull_clearance_many(xs: np.ndarray, ys: np.ndarray, radius: float, bound: float, obstacles: ObstacleSet) -> float:
    """:func:`_hull_clearance` of many bodies, vectorised: exact when below ``bound``, else >= ``bound``."""
    best = _obstacle_clearance_many(xs, ys, radius, radius + max(bound, 0.0), obstacles)
    got = _pairs_within(xs, ys, max(bound, 0.0) + 2.0 * radius) if math.isfinite(bound) else None
    if got is None:
        return min(best, _hull_clearance(xs.tolist(), ys.tolist(), radius, bound, _NO_OBSTACLES))
    return min(best, _hypot_min(xs, ys, *got) - 2.0 * radius)


_NO_OBSTACLES = ObstacleSet.from_map()


class _Tick(NamedTuple):
    """One tick of many robots as arrays: pose before, executed (v, w) [m/s, rad/s], reach [m]."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray
    reach: np.ndarray


def _due_many(
    robots: tuple[RobotState, ...], commands: Mapping[str, VelocityCommand]
) -> tuple[list[float], list[float], list[tuple[VelocityCommand, ...]]]:
    """:func:`_due` of every robot: the due (v, w) as two lists and the FIFOs after the tick."""
    get = commands.get
    cs = [get(r.id, STOP) for r in robots]
    new = [_new_tuple(VelocityCommand, (float(c[0]), float(c[1]))) for c in cs]  # = VelocityCommand(v, w)
    qs = [r.queue for r in robots]
    lengths = set(map(len, qs))
    if lengths == {3}:  # the 0.3 s delay at 10 Hz: the commonest FIFO, built without a slice
        due = [q[0] for q in qs]
        queues = [(q[1], q[2], c) for q, c in zip(qs, new, strict=True)]
    elif 0 not in lengths:
        due = [q[0] for q in qs]
        queues = [(*q[1:], c) for q, c in zip(qs, new, strict=True)]
    else:
        due = [q[0] if q else c for q, c in zip(qs, new, strict=True)]
        queues = [(*q[1:], c) if q else () for q, c in zip(qs, new, strict=True)]
    return [d[0] for d in due], [d[1] for d in due], queues


_new_tuple = tuple.__new__
"""How a NamedTuple's ``__new__`` builds it, without the Python-level call."""


def _executed_many(
    robots: tuple[RobotState, ...], dv: list[float], dw: list[float], dt: float, lims: tuple[DriveLimits, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_limited` of every robot, as arrays (vectorised when all share one response model)."""
    if all(lim == lims[0] for lim in lims):
        vp = np.array([r.v_mps for r in robots], dtype=np.float64)
        wp = np.array([r.w_radps for r in robots], dtype=np.float64)
        return vector.execute(vp, wp, np.array(dv, dtype=np.float64), np.array(dw, dtype=np.float64), dt, lims[0])
    vw = [execute(r.v_mps, r.w_radps, a, b, dt, lim) for r, a, b, lim in zip(robots, dv, dw, lims, strict=True)]
    return np.array([a for a, _ in vw], dtype=np.float64), np.array([b for _, b in vw], dtype=np.float64)


def _arc_many(tk: _Tick, sel: np.ndarray, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_arc_point` of the robots ``sel`` after ``t`` [s] (a float, or a (T, 1) column of
    times for (T, len(sel)) results): ``unicycle_step``'s operations, element-wise."""
    x, y, th, v, w = tk.x[sel], tk.y[sel], tk.theta[sel], tk.v[sel], tk.w[sel]
    straight = np.abs(w) < 1e-9
    half = 0.5 * w * t
    with np.errstate(divide="ignore", invalid="ignore"):
        chord = 2.0 * v / w * vector.sincos(half)[0]
    a = np.where(straight, v * t, chord)
    s, c = vector.sincos(np.where(straight, th, th + half))
    return x + a * c, y + a * s


def _partners_many(tk: _Tick, radius: float) -> dict[int, list[int]] | None:
    """:func:`_partners` of many robots (only those with a partner); None: too crowded, use :func:`_partners`."""
    got = _pairs_within(tk.x, tk.y, 2.0 * radius + 1e-9 + 2.0 * float(tk.reach.max()))
    if got is None:
        return None
    i, j = got
    dx, dy = tk.x[i] - tk.x[j], tk.y[i] - tk.y[j]
    da = np.sqrt(dx * dx + dy * dy)
    lhs = da - tk.reach[i] - tk.reach[j]
    lim = 2.0 * radius + 1e-9
    tol = _TOL * (1.0 + da)
    sure = lhs <= lim - tol
    unsure = np.flatnonzero(~sure & (lhs <= lim + tol)).tolist()
    keep = np.flatnonzero(sure).tolist()
    xs, ys, reach = tk.x.tolist(), tk.y.tolist(), tk.reach.tolist()
    il, jl = i.tolist(), j.tolist()
    keep += [k for k in unsure
             if math.hypot(xs[il[k]] - xs[jl[k]], ys[il[k]] - ys[jl[k]]) - reach[il[k]] - reach[jl[k]] <= lim]
    out: dict[int, list[int]] = {}
    for k in keep:
        out.setdefault(il[k], []).append(jl[k])
        out.setdefault(jl[k], []).append(il[k])
    return out


def _near_many(tk: _Tick, radius: float, obstacles: ObstacleSet) -> dict[int, list[Shape]]:
    """:func:`_near_moving` of many robots: the obstacles of the moving robots that have any."""
    moving = np.flatnonzero(tk.v != 0.0)
    q = radius + tk.reach[moving]
    got = near_pairs(tk.x[moving], tk.y[moving], q, obstacles)
    shapes = obstacles.shapes
    out: dict[int, list[Shape]] = {}
    if got is None:
        found = near_shapes_many(tk.x[moving].tolist(), tk.y[moving].tolist(), q.tolist(), obstacles)
        return {i: f for i, f in zip(moving.tolist(), found, strict=True) if f}
    ml = moving.tolist()
    for k, sid in zip(got[0].tolist(), got[1].tolist(), strict=True):
        out.setdefault(ml[k], []).append(shapes[sid])
    return out


def _resolve_many(
    tk: _Tick, checked: list[int], paths: dict[int, list[tuple[float, float]]], near: dict[int, list[Shape]],
    partners: dict[int, list[int]], radius: float,
) -> tuple[dict[int, int], set[int]]:
    """:func:`_resolve` over the robots that need a check (``checked``, ascending); the others
    hold still (v = 0) or move freely. Returns the reached index of each checked robot and the blocked ones."""
    idx = dict.fromkeys(checked, 0)
    blocked: set[int] = set()
    lim2 = (2.0 * radius) * (2.0 * radius)
    xs, ys = tk.x.tolist(), tk.y.tolist()
    steps = max((len(p) for p in paths.values()), default=1) - 1
    for k in range(1, steps + 1):
        for i in checked:
            if i in blocked:
                continue
            xi, yi = paths[i][k]
            hit = _blocked_static(xi, yi, near.get(i, ()), radius)
            for j in partners.get(i, ()):
                if hit:
                    break
                xj, yj = paths[j][idx[j]] if j in paths else (xs[j], ys[j])
                hit = (xi - xj) * (xi - xj) + (yi - yj) * (yi - yj) < lim2
            if hit:
                blocked.add(i)
            else:
                idx[i] = k
    return idx, blocked


def _world_step_many(
    state: WorldState, commands: Mapping[str, VelocityCommand], scn: Scenario, obstacles: ObstacleSet,
    limits: tuple[DriveLimits, ...],
) -> WorldState:
    """:func:`world_step` for many robots: the same state, bit for bit, with the per-robot
    arithmetic on arrays (``fleetmath.vector``) and Python loops only over robots that need a check."""
    robots, radius, dt, steps = state.robots, scn.robot_radius_m, scn.dt_s, scn.substeps
    dv, dw, queues = _due_many(robots, commands)
    v, w = _executed_many(robots, dv, dw, dt, limits or (scn.limits,) * len(robots))
    x = np.array([r.x_m for r in robots], dtype=np.float64)
    y = np.array([r.y_m for r in robots], dtype=np.float64)
    theta = np.array([r.theta_rad for r in robots], dtype=np.float64)
    tk = _Tick(x, y, theta, v, w, np.abs(v) * dt)
    partners = _partners_many(tk, radius)
    if partners is None:
        lists = _partners(robots, tk.reach.tolist(), radius)
        partners = {i: p for i, p in enumerate(lists) if p}
    near = _near_many(tk, radius, obstacles)
    moving = v != 0.0
    checked = sorted(i for i in set(near) | set(partners) if moving[i])
    fx, fy = x.copy(), y.copy()
    free = np.flatnonzero(moving)
    fx[free], fy[free] = _arc_many(tk, free, dt)
    paths: dict[int, list[tuple[float, float]]] = {}
    if checked:
        sel = np.array(checked, dtype=np.int64)
        mid = np.array([[k * dt / steps] for k in range(1, steps)]).reshape(steps - 1, 1)  # Python's k * dt / steps
        ax, ay = _arc_many(tk, sel, mid)
        pts = [(x[sel], y[sel]), *zip(ax, ay, strict=True), (fx[sel], fy[sel])]
        cols = [(px.tolist(), py.tolist()) for px, py in pts]
        for n, i in enumerate(checked):
            paths[i] = [(px[n], py[n]) for px, py in cols]
    idx, blocked = _resolve_many(tk, checked, paths, near, partners, radius)
    for i in checked:
        fx[i], fy[i] = paths[i][idx[i]]
    stalled = np.zeros(len(robots), dtype=bool)
    stalled[sorted(blocked)] = True
    vnew = np.where(stalled, 0.0, v)
    th = vector.wrap(theta + w * dt)
    new = tuple(
        RobotState(id=r.id, x_m=a, y_m=b, theta_rad=c, v_mps=d, w_radps=e, stalled=f, queue=q)
        for r, a, b, c, d, e, f, q in zip(robots, fx.tolist(), fy.tolist(), th.tolist(), vnew.tolist(), w.tolist(),
                                          stalled.tolist(), queues, strict=True)
    )
    prev = state.in_contact or (False,) * len(robots)
    rising = sum(1 for i in blocked if not prev[i])
    clear = _hull_clearance_many(fx, fy, radius, state.min_clearance_m, obstacles)
    return WorldState(
        tick=state.tick + 1,
        robots=new,
        contacts=state.contacts + rising,
        min_clearance_m=min(state.min_clearance_m, clear),
        in_contact=tuple(stalled.tolist()),
    )


def world_step(
    state: WorldState,
    commands: Mapping[str, VelocityCommand],
    scn: Scenario,
    obstacles: ObstacleSet,
    limits: tuple[DriveLimits, ...] = (),
) -> WorldState:
    """Advance the world by one tick of ``scn.dt_s`` seconds.

    Args:
        state: the world before the tick.
        commands: robot id -> commanded (v [m/s], w [rad/s]); a missing robot gets (0, 0). Each
            joins the robot's FIFO; the command due (``scn.limits.delay_s`` later) is executed.
        scn: the scenario (limits, dt_s, substeps, robot_radius_m).
        obstacles: the scenario's obstacles, precomputed (see :func:`obstacles_of`).
        limits: per robot, in scenario order, response models that replace ``scn.limits`` (a
            client's SETA/SETRA on ``fleet pioneer-sim``); empty: ``scn.limits`` for every robot.
            The delay is the scenario's for all (the FIFO lengths are fixed at start).

    Returns:
        The world after the tick, with executed (v, w), stall flags, contacts and clearance.
    """
    if len(state.robots) > PAIR_SCAN_MAX:
        return _world_step_many(state, commands, scn, obstacles, limits)
    robots, radius = state.robots, scn.robot_radius_m
    due = [_due(r, commands.get(r.id, STOP)) for r in robots]
    lims = limits or (scn.limits,) * len(robots)
    vw = [_limited(r, cmd, scn.dt_s, lim) for r, (cmd, _), lim in zip(robots, due, lims, strict=True)]
    paths, near, partners = _paths(robots, vw, scn, obstacles)
    idx, blocked = _resolve(paths, near, partners, radius)
    new = _moved(robots, vw, [paths[i][k] for i, k in enumerate(idx)], blocked, scn.dt_s, [q for _, q in due])
    prev = state.in_contact or (False,) * len(robots)
    rising = sum(1 for b, p in zip(blocked, prev, strict=True) if b and not p)
    clear = _hull_clearance([r.x_m for r in new], [r.y_m for r in new], radius, state.min_clearance_m, obstacles)
    return WorldState(
        tick=state.tick + 1,
        robots=new,
        contacts=state.contacts + rising,
        min_clearance_m=min(state.min_clearance_m, clear),
        in_contact=tuple(blocked),
    )


def sense(state: WorldState, scn: Scenario, obstacles: ObstacleSet, seed: int) -> tuple[tuple[float, ...], ...]:
    """The 16 sonar ranges of every robot at ``state``, in scenario order.

    Other robots are bodies of radius ``scn.robot_radius_m``. Noise is drawn from
    ``noise_rng(seed, robot index, state.tick)`` only when ``scn.sonar.noise_std_m > 0``.

    Args:
        state: the world state to sense.
        scn: the scenario (sonar params, robot radius).
        obstacles: the scenario's obstacles, precomputed.
        seed: noise seed (>= 0).

    Returns:
        One 16-tuple of ranges [m] per robot.
    """
    n = len(state.robots)
    if n == 0:
        return ()
    robots = state.robots
    poses = np.empty((n, 3))
    poses[:, 0], poses[:, 1], poses[:, 2] = ([r.x_m for r in robots], [r.y_m for r in robots],
                                             [r.theta_rad for r in robots])
    raw = cast_sonar(poses, obstacles, poses[:, :2], scn.robot_radius_m, np.arange(n), scn.sonar.max_range_m)
    noise = None
    if scn.sonar.noise_std_m > 0.0:
        std = scn.sonar.noise_std_m
        noise = np.stack([gaussian_noise(noise_rng(seed, i, state.tick), std) for i in range(n)])
    flat = iter(finish_ranges(raw, scn.sonar, noise).reshape(-1).tolist())
    return tuple(zip(*(flat,) * raw.shape[1], strict=True))  # rows of 16, without a list per row
