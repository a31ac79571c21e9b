"""Leader controller: goal seeking with a sonar APF, escape, governor, limits (docs/CONTROL.md 4, 2.10, 8).

Pure: ``leader_step(state, ...) -> (new state, v, w, info)``; the input state is never modified
(its arrays are read-only). The leader never drives backwards (v >= 0).

Delay compensation (agents/predict.py: the robot acts on a command 0.3 s late): goal seeking, the
APF, the escape and stall recovery act on the pose predicted for the tick at which this command will
be executed: the measured pose integrated with the commands in flight. Sonar points are placed with
the measured pose (they are where the robot is now)."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from agents import mapping, planner
from agents.apf import Cluster, attraction, cluster_nearest, force_to_command, governor, obstacle_force
from agents.escape import History, choose_side, corridor_free, is_stuck, may_leave, update_history, wall_direction
from agents.geometry import TWO_PI, wrap
from agents.predict import Inflight, horizon, pending, predict_own, push
from agents.safety import brake_guard, remember_near
from agents.sonar import ALL_SONAR_IDS, EMPTY_MEMORY, beam_points, off_robots, update_memory
from agents.stall import Recovery
from agents.stall import start as stall_start
from agents.stall import step as stall_step
from agents.traffic import keep_clear
from fleetmath import trig
from fleetmath.drive import command
from fleetmath.waypoints import passed
from schemas.config import AgentConfig
from schemas.messages import Behaviour, Pose, SonarScan


class LeaderState(msgspec.Struct, frozen=True, kw_only=True, eq=False):
    """Leader memory between cycles (compare fields, not states: arrays inside).

    Attributes:
        v_prev_mps, w_prev_radps: last command sent (after governor, saturation, rate limits).
        memory: sonar memory, read-only (3, n) array of world-frame points x, y [m] and times [s].
        vortex_side: latched vortex side for head-on obstacles (0 = none, +1 / -1).
        vortex_clear_s: time without any obstacle within rho0 [s] (releases the latch).
        history: position samples (t, x, y) of the stuck window.
        mode: "apf" or "wall" (escape boundary following).
        d_hit_m: goal distance when wall mode was entered [m].
        wall_side: +1 obstacle on the right, -1 on the left.
        wall_entered_s: time wall mode was entered [s].
        stall: the stall-recover manoeuvre (ARIA ArActionStallRecover sequence state).
        waypoint: index of the next waypoint to visit (len(cfg.waypoints): the final goal).
        inflight: the commands sent and not yet executed (the actuation delay), oldest first.
        grid: the occupancy map of every scan so far (leader.planner; None before the first).
        path: the planned path to the current target over the map (world points [m]).
        plan_t_s: when that path was planned [s].
        tabu: points the leader got stuck heading for (planner): the planner treats them as obstacles.
        partial: the path stops short of the target: the map has no way there that does not cross an
            obstacle (planner.partial); it ends at the reachable cell nearest the target.
        held_s: time the APF has held the leader (nearly) still in ``avoid`` [s] (see CREEP_AFTER_S).
        creep_s: when the leader last began to creep (CREEP_S) [s].
        near: the echoes seen within NEAR_SEEN_M of the centre in the last NEAR_MEMORY_S (leader.planner),
            as ``memory``: what the brake guard keeps the body off (agents/safety.py).
    """

    v_prev_mps: float = 0.0
    w_prev_radps: float = 0.0
    memory: np.ndarray = EMPTY_MEMORY
    vortex_side: int = 0
    vortex_clear_s: float = 0.0
    history: History = ()
    mode: str = "apf"
    d_hit_m: float = 0.0
    wall_side: int = 0
    wall_entered_s: float = 0.0
    stall: Recovery = Recovery()
    waypoint: int = 0
    inflight: Inflight = ()
    grid: mapping.Grid | None = None
    path: tuple[tuple[float, float], ...] = ()
    plan_t_s: float = -1e9
    tabu: tuple[tuple[float, float], ...] = ()
    partial: bool = False
    held_s: float = 0.0
    creep_s: float = -1e9
    near: np.ndarray = EMPTY_MEMORY


Target = tuple[float, float, bool]
"""The point the leader heads for: (x [m], y [m], whether it is the final goal)."""


class LeaderInfo(msgspec.Struct, frozen=True, kw_only=True):
    """What the leader did: behaviour in {goal, avoid, escape, done, stall-recover}, nearest
    sonar point of this scan from the centre [m] (-1 if none), distance to the final goal [m]."""

    behaviour: Behaviour
    nearest_obstacle_m: float
    goal_distance_m: float


def initial_leader_state() -> LeaderState:
    """State of a leader at rest, empty memory, in APF mode."""
    return LeaderState()


def _nearest(x: float, y: float, px: np.ndarray, py: np.ndarray) -> tuple[float, float, float] | None:
    """Nearest of the points (px, py) to (x, y): (x, y, distance) [m], or None."""
    if px.size == 0:
        return None
    dx, dy = px - x, py - y
    i = int((dx * dx + dy * dy).argmin())
    return float(px[i]), float(py[i]), math.hypot(float(dx[i]), float(dy[i]))


def _nearest_distance(x: float, y: float, px: np.ndarray, py: np.ndarray) -> float:
    """Distance [m] from (x, y) to the nearest of a few points, -1 if there are none."""
    if px.size == 0:
        return -1.0
    return min(math.hypot(a - x, b - y) for a, b in zip(px.tolist(), py.tolist(), strict=True))


def next_target(state: LeaderState, own: Pose, cfg: AgentConfig) -> tuple[Target, int]:
    """The current target and the waypoint index: waypoints within waypoint_tolerance_m are passed."""
    wps = cfg.waypoints
    i = passed(wps, state.waypoint, own.x_m, own.y_m, cfg.leader.waypoint_tolerance_m)
    if i < len(wps):
        return (wps[i].x_m, wps[i].y_m, False), i
    return (cfg.goal.x_m, cfg.goal.y_m, True), i


PLAN_PERIOD_S = 1.0
"""Re-plan at least this often (and whenever the path ahead is blocked by what the map learnt)."""
LOOKAHEAD_M = 0.8
"""The leader heads for the point this far along its planned path."""
BLOCK_HORIZON_M = 2.5


def _planned(
    state: LeaderState, t_s: float, own: Pose, measured: Pose, sonar: SonarScan, others: tuple[Pose, ...],
    target: Target, cfg: AgentConfig,
) -> tuple[dict[str, object], Target]:
    """Map the scan, re-plan when due, and aim at the carrot on the path (leader.planner).

    Returns the changed state fields and the point to head for (the target itself once it is
    within the look-ahead)."""
    g = state.grid
    if g is None:
        pts = [(measured.x_m, measured.y_m), (cfg.goal.x_m, cfg.goal.y_m)] + [(w.x_m, w.y_m) for w in cfg.waypoints]
        g = mapping.new_grid(pts)
    g = mapping.update(g, measured, sonar, cfg.sonar.min_range_m, cfg.sonar.max_range_m, others)
    gx, gy, _final = target
    path, plan_t, tabu = state.path, state.plan_t_s, state.tabu
    lethal, hard = cfg.robot_radius_m + LETHAL_MARGIN_M, cfg.robot_radius_m + HARD_MARGIN_M
    fields: dict[str, object] = {}
    near, stuck = 0, False
    if path:
        cx, cy, near = planner.carrot(list(path), own.x_m, own.y_m, LOOKAHEAD_M)
        if is_stuck(state.history, cfg.leader) and math.hypot(gx - own.x_m, gy - own.y_m) > LOOKAHEAD_M and _facing(
                own, cx, cy):
            tabu, stuck = (*tabu[-TABU_KEEP + 1:], (cx, cy)), True  # that gap did not let us through: remember it
            fields["history"] = ((t_s, own.x_m, own.y_m),)
    stale = not path or (not state.partial and path[-1] != (gx, gy) and
                         math.hypot(path[-1][0] - gx, path[-1][1] - gy) > mapping.CELL_M)
    forbid = cfg.robot_radius_m - FORBID_UNDER_R_M
    must = stale or stuck or planner.blocked(g, list(path), near, BLOCK_HORIZON_M, hard)
    partial = state.partial
    if must or t_s - plan_t >= PLAN_PERIOD_S - 1e-9:
        path, tabu, partial = _replan_all(g, own, (gx, gy), path, tabu, must or partial, (lethal, hard), forbid)
        plan_t = t_s
    fields.update(grid=g, path=path, plan_t_s=plan_t, tabu=tabu, partial=partial)
    if not path or math.hypot(gx - own.x_m, gy - own.y_m) <= LOOKAHEAD_M:
        return fields, target
    cx, cy, _ = planner.carrot(list(path), own.x_m, own.y_m, LOOKAHEAD_M)
    return fields, (cx, cy, False)


ARRIVE_M = 0.3
"""A leader this close to the end of a path that stops short of its target (no way in the map that does
not cross an echo) marks that end as a tabu point: the next re-plan's reachable cell nearest the target
is elsewhere, and the scans on the way there are fresh evidence on the way the map shut."""


def _replan_all(
    g: mapping.Grid, own: Pose, goal: tuple[float, float], path: tuple[tuple[float, float], ...],
    tabu: tuple[tuple[float, float], ...], must: bool, margins: tuple[float, float], forbid_m: float,
) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...], bool]:
    """Re-plan to ``goal``: (the path, the tabu points, whether the path is partial)."""
    lethal, hard = margins
    cost = planner.cost_map(g, lethal, tabu, hard, planner.search_region(g, (own.x_m, own.y_m), goal), forbid_m)
    new = _replan(g, cost, own, goal, path, must, forbid_m)
    if not planner.partial(list(new), g, goal):
        return new, tabu, False
    if math.hypot(new[-1][0] - own.x_m, new[-1][1] - own.y_m) <= ARRIVE_M:
        tabu = (*tabu[-TABU_KEEP + 1:], new[-1])
    return new, tabu, True


FACING_RAD = math.radians(60.0)
"""Stuck means held back while facing the carrot: a leader still turning toward it (slowly, under
the governor) has not found the way shut."""


def _facing(own: Pose, cx: float, cy: float) -> bool:
    return abs(wrap(trig.atan2(cy - own.y_m, cx - own.x_m) - own.theta_rad)) < FACING_RAD


KEEP_RATIO = 0.85
"""A periodic re-plan replaces a path that is still open only by one costing less than this times
the rest of it (over the same, updated map): no flip-flopping between two ways round."""
TABU_KEEP = 4
"""The tabu points kept (the newest): an old one may have been a follower in the way."""


def _replan(
    g: mapping.Grid, cost: np.ndarray, own: Pose, goal: tuple[float, float],
    path: tuple[tuple[float, float], ...], must: bool, forbid_m: float = 0.15,
) -> tuple[tuple[float, float], ...]:
    found = planner.plan(g, cost, (own.x_m, own.y_m), goal, forbid_m)
    if planner.partial(found, g, goal):  # no way there: a new path (the old one must have been one too)
        return tuple(found)
    new = (*tuple(found[:-1]), goal) if found else ()
    if must or not new or not path:
        return new
    rest = planner.rest_of(list(path), own.x_m, own.y_m)
    limit = planner.PLAN_WINDOW_M if planner.far_goal(g, (own.x_m, own.y_m), goal) else math.inf
    if planner.path_cost(g, cost, list(new), limit) < KEEP_RATIO * planner.path_cost(g, cost, rest, limit):
        return new
    return tuple(rest)


FORBID_UNDER_R_M = 0.1
"""The planner never enters a cell closer than the body radius less this to an occupied cell's centre
(ring distances 0, 0.1, 0.14 m for R = 0.25 m: the body would hold the echo; planner.plan)."""
LETHAL_MARGIN_M = 0.08
HARD_MARGIN_M = 0.04
"""The planner's comfort margin (keep this much more than the body radius off remembered echoes
when the way allows) and its hard one (a 0.9 m doorway stays open in the map: cell centres lie
within half a cell of the surface)."""


def _wall_command(own: Pose, mx: np.ndarray, my: np.ndarray, side: int, cfg: AgentConfig) -> tuple[float, float]:
    """Boundary-following (v, w) around the nearest remembered point (4.9)."""
    lp = cfg.leader
    dx, dy = wall_direction(own.x_m, own.y_m, _nearest(own.x_m, own.y_m, mx, my), side, lp, own.theta_rad)
    return force_to_command(lp.wall_speed_mps * dx, lp.wall_speed_mps * dy, own.theta_rad, lp.wall_speed_mps, lp)


def robot_clusters(own: Pose, traffic: tuple[Pose, ...], radius_m: float) -> list[Cluster]:
    """Other squads' robots as obstacles: the nearest point of each body (radius ``radius_m``)."""
    out = []
    for p in traffic:
        dx, dy = own.x_m - p.x_m, own.y_m - p.y_m
        d = math.sqrt(dx * dx + dy * dy)
        if d > radius_m:
            out.append((p.x_m + radius_m * dx / d, p.y_m + radius_m * dy / d, d - radius_m))
    return out


def _apf(
    state: LeaderState, dt_s: float, own: Pose, clusters: list[Cluster], target: Target, cfg: AgentConfig,
    robots: list[Cluster] | None = None,
) -> tuple[float, float, int, float, bool]:
    """APF command (4.2-4.8). Returns (v, w, vortex latch, latch clear time [s], obstacle active).

    ``robots``: other squads' robots (moving bodies, known from their poses) repel with the full
    ``rho0_m`` and no vortex, also under the planner (whose map holds them only as they were)."""
    lp = cfg.leader
    if lp.planner:
        lp = msgspec.structs.replace(lp, rho0_m=lp.planner_rho0_m)
    gx, gy, final = target
    ax, ay = attraction(own.x_m, own.y_m, gx, gy, lp, final)
    rx, ry, latch, active = obstacle_force(
        own.x_m, own.y_m, gx, gy, clusters, state.vortex_side, cfg.robot_radius_m, lp, final
    )
    if robots:
        plain = msgspec.structs.replace(cfg.leader, vortex_kappa=0.0, goal_scaling=False)
        bx, by, _, near = obstacle_force(own.x_m, own.y_m, gx, gy, robots, 0, cfg.robot_radius_m, plain, final)
        rx, ry, active = rx + bx, ry + by, active or near
    clear = 0.0 if active else state.vortex_clear_s + dt_s
    if clear >= lp.vortex_release_s - 1e-9:
        latch = 0
    v, w = force_to_command(ax + rx, ay + ry, own.theta_rad, lp.cruise_mps, lp)
    return v, w, latch, clear, active


def _step_modes(
    state: LeaderState,
    t_s: float,
    dt_s: float,
    own: Pose,
    mx: np.ndarray,
    my: np.ndarray,
    target: Target,
    cfg: AgentConfig,
    robots: list[Cluster] | None = None,
) -> tuple[float, float, str, dict[str, object]]:
    """Mode logic: done / wall following / APF with the stuck detector, toward ``target``
    (``robots``: other squads' robots, see ``_apf``). Returns (v, w, behaviour, changed state fields)."""
    lp, x, y = cfg.leader, own.x_m, own.y_m
    gx, gy, final = target
    dg = math.hypot(gx - x, gy - y)
    hist = update_history(state.history, t_s, x, y, lp.stuck_window_s)
    if final and dg <= lp.goal_tolerance_m:
        return 0.0, 0.0, "done", {"history": hist, "mode": "apf"}
    escape = lp.escape and not lp.planner  # the map remembers dead ends: no boundary following
    if state.mode == "wall" and escape:
        free = corridor_free(x, y, gx, gy, mx, my, cfg.robot_radius_m)
        if not may_leave(t_s, state.wall_entered_s, dg, state.d_hit_m, free, lp):
            v, w = _wall_command(own, mx, my, state.wall_side, cfg)
            return v, w, "escape", {"history": hist}
        hist = ((t_s, x, y),)
    rho0 = lp.planner_rho0_m if lp.planner else lp.rho0_m
    clusters = cluster_nearest(x, y, mx, my, lp.cluster_gap_m, cfg.robot_radius_m + rho0)
    v, w, latch, clear, active = _apf(state, dt_s, own, clusters, target, cfg, robots)
    fields: dict[str, object] = {"history": hist, "mode": "apf", "vortex_side": latch, "vortex_clear_s": clear}
    if lp.planner:
        creep = _creeping(state, t_s, dt_s, own, mx, my, target, cfg, active and v < HELD_MPS)
        fields.update(creep[0])
        if creep[1] is not None:
            return creep[1][0], creep[1][1], "avoid", fields
    if escape and active and dg > 3.0 * lp.goal_tolerance_m and is_stuck(hist, lp):
        side = choose_side(own.theta_rad, x, y, gx, gy)
        fields.update(mode="wall", d_hit_m=dg, wall_side=side, wall_entered_s=t_s, history=((t_s, x, y),))
        v, w = _wall_command(own, mx, my, side, cfg)
        return v, w, "escape", fields
    return v, w, ("avoid" if active else "goal"), fields


HELD_MPS = 0.1
CREEP_AFTER_S = 3.0
"""A leader the APF has held below HELD_MPS in ``avoid`` this long (the repulsion of both sides of a gap
balancing the pull through it: it would stay there) creeps toward its carrot when the way is free
(:func:`swept_free`, CREEP_M ahead): it turns in place to face it, then drives at CREEP_MPS, for up to
CREEP_S while the way stays free."""
CREEP_MPS = 0.1
CREEP_S = 8.0
CREEP_M = 0.6
CREEP_TURN_RAD = math.radians(20.0)
CREEP_ECHO_M = 0.03
"""The swept capsule keeps this much more than the body radius off every remembered echo."""
CREEP_MAP_M = 0.2
"""... and this far off every occupied map cell centre (cells are 0.1 m: a surface lies within 0.07 m of
its cell's centre, so closer than R - 0.05 would be through it)."""


def swept_free(
    x: float, y: float, tx: float, ty: float, length_m: float, mx: np.ndarray, my: np.ndarray,
    g: mapping.Grid, radius_m: float,
) -> bool:
    """Whether the robot can drive ``length_m`` from (x, y) toward (tx, ty): no remembered echo within
    ``radius_m`` + CREEP_ECHO_M of that segment, no occupied cell centre of the map within CREEP_MAP_M."""
    ex, ey = tx - x, ty - y
    d = math.hypot(ex, ey)
    if d == 0.0:
        return False
    L = min(length_m, d)
    ux, uy = ex / d, ey / d

    def near(px: np.ndarray, py: np.ndarray, r: float) -> bool:
        s = np.clip((px - x) * ux + (py - y) * uy, 0.0, L)
        qx, qy = px - x - s * ux, py - y - s * uy
        return bool((qx * qx + qy * qy < r * r).any())

    if mx.size and near(mx, my, radius_m + CREEP_ECHO_M):
        return False
    k = math.ceil((L + CREEP_MAP_M) / mapping.CELL_M) + 1
    iy, ix = mapping.cell_of(g, x, y)
    occ = mapping.window(g, iy - k, iy + k + 1, ix - k, ix + k + 1) > mapping.OCCUPIED
    if not occ.any():
        return True
    ys, xs = occ.nonzero()
    cx = g.x0_m + (xs + max(0, ix - k) + 0.5) * mapping.CELL_M
    cy = g.y0_m + (ys + max(0, iy - k) + 0.5) * mapping.CELL_M
    return not near(cx, cy, CREEP_MAP_M)


def _creeping(
    state: LeaderState, t_s: float, dt_s: float, own: Pose, mx: np.ndarray, my: np.ndarray, target: Target,
    cfg: AgentConfig, held: bool,
) -> tuple[dict[str, object], tuple[float, float] | None]:
    """The creep (CREEP_AFTER_S): (changed state fields, its (v, w) or None when the APF drives). A creep
    runs for CREEP_S while the swept way stays free; its start restarts the stuck window."""
    on = t_s - state.creep_s < CREEP_S - 1e-9
    held_s = state.held_s + dt_s if held else 0.0
    if (not on and held_s < CREEP_AFTER_S - 1e-9) or state.grid is None:
        return {"held_s": held_s}, None
    cmd = _creep(own, mx, my, state.grid, target[0], target[1], cfg)
    if cmd is None:
        return {"held_s": held_s, "creep_s": -1e9}, None
    if on:
        return {"held_s": 0.0}, cmd
    return {"held_s": 0.0, "creep_s": t_s, "history": ((t_s, own.x_m, own.y_m),)}, cmd


def _creep(
    own: Pose, mx: np.ndarray, my: np.ndarray, g: mapping.Grid, gx: float, gy: float, cfg: AgentConfig,
) -> tuple[float, float] | None:
    """The creep's (v, w) toward (gx, gy), or None when the swept way there is not free."""
    if not swept_free(own.x_m, own.y_m, gx, gy, CREEP_M, mx, my, g, cfg.robot_radius_m):
        return None
    lp = cfg.leader
    e = wrap(trig.atan2(gy - own.y_m, gx - own.x_m) - own.theta_rad)
    w = min(max(lp.k_theta_ps * e, -lp.w_lead_max_radps), lp.w_lead_max_radps)
    return (0.0 if abs(e) > CREEP_TURN_RAD else CREEP_MPS), w


def _stall(
    state: LeaderState, t_s: float, own: Pose, sonar: SonarScan, cfg: AgentConfig, heading_rad: float
) -> tuple[Recovery, float, float] | None:
    """Stall recovery (highest priority): start on a stall, run while active.

    ``own`` is the measured pose (sonar geometry, the manoeuvre's start heading); ``heading_rad``
    the heading predicted for when the command acts, which the turn is steered on.

    Returns (recovery, v, w); v = w = 0 when the manoeuvre has just ended (neither part active
    or no cycles left); None when it is idle.
    """
    rec = state.stall
    if not cfg.leader.stall_recover or (rec.count == 0 and not own.stalled):
        return None
    px, py = beam_points(own, sonar, ALL_SONAR_IDS, cfg.sonar.min_range_m, cfg.sonar.max_range_m)
    dx, dy = px - own.x_m, py - own.y_m
    bearing = np.array([trig.atan2(b, a) for a, b in zip(dx.tolist(), dy.tolist(), strict=True)])
    rel = np.mod(bearing - own.theta_rad + math.pi, TWO_PI) - math.pi
    dist = np.sqrt(dx * dx + dy * dy)
    if rec.count == 0:
        rec = stall_start(rec, t_s, own.theta_rad, rel, dist)
    mx, my = state.memory[0], state.memory[1]  # the remembered echoes too: the swept way, not only this scan's
    mdx, mdy = mx - own.x_m, my - own.y_m
    mb = np.array([trig.atan2(b, a) for a, b in zip(mdx.tolist(), mdy.tolist(), strict=True)])
    near = (np.mod(mb - own.theta_rad + math.pi, TWO_PI) - math.pi, np.sqrt(mdx * mdx + mdy * mdy))
    rec, v, w = stall_step(rec, t_s, heading_rad, rel, dist, cfg.robot_radius_m, cfg.leader.w_lead_max_radps, near)
    return rec, v, w


def leader_step(
    state: LeaderState,
    t_s: float,
    dt_s: float,
    own: Pose,
    sonar: SonarScan,
    slots: tuple[tuple[float, float], ...],
    cfg: AgentConfig,
    others: tuple[Pose, ...] = (),
    traffic: tuple[Pose, ...] = (),
) -> tuple[LeaderState, float, float, LeaderInfo]:
    """One leader control cycle (docs/CONTROL.md 8).

    Args:
        state: previous state (not modified).
        t_s: simulation time [s]; dt_s: time since the previous cycle [s].
        own: own pose (axle centre).
        sonar: own sonar scan (transducers cfg.leader.sonar_ids are used).
        slots: follower h-point slots (forward [m], left [m]) in the leader frame, for the
            governor (during a switch: the union of old and new slots).
        cfg: agent configuration (waypoints, goal, limits, leader parameters). The waypoints
            are visited in order (passed within waypoint_tolerance_m), then the goal.
        others: optional broadcast poses of the other robots; sonar returns on their bodies
            are ignored (so that followers do not repel the leader).
        traffic: broadcast poses of other squads' robots (a world of squads): the leader steps
            aside from one coming head-on (agents/traffic.py).

    Returns:
        (new state, v [m/s], w [rad/s], info); (v, w) after governor, saturation and rate
        limits. v >= 0 except during stall recovery.
    """
    lp = cfg.leader
    sp = cfg.sonar
    px, py = beam_points(own, sonar, lp.sonar_ids, sp.min_range_m, sp.max_range_m, others, cfg.robot_radius_m)
    mem = update_memory(state.memory, px, py, t_s, lp.memory_s)
    mx, my = mem[0], mem[1]
    dg = math.hypot(cfg.goal.x_m - own.x_m, cfg.goal.y_m - own.y_m)
    n = horizon(cfg)
    inflight = pending(state.inflight, n)
    measured, own = own, predict_own(own, inflight, cfg.dt_s)
    target, wp = next_target(state, own, cfg)
    if wp != state.waypoint:  # a new target: any wall following was about the old one
        state = msgspec.structs.replace(state, waypoint=wp, mode="apf", history=(), partial=False)
    if lp.planner:
        plan_fields, target = _planned(state, t_s, own, measured, sonar, others, target, cfg)
        state = msgspec.structs.replace(state, **plan_fields)
    target = keep_clear(own, target, traffic)
    stall = _stall(state, t_s, measured, sonar, cfg, own.theta_rad)
    if stall is not None and stall[1:] == (0.0, 0.0):  # the manoeuvre just ended: resume now
        state, stall = msgspec.structs.replace(state, stall=stall[0]), None
    if stall is None:
        robots = robot_clusters(own, traffic, cfg.robot_radius_m)
        v, w, behaviour, fields = _step_modes(state, t_s, dt_s, own, mx, my, target, cfg, robots)
        v = max(v, 0.0)  # never backwards, except in stall recovery
    else:
        rec, v, w = stall
        behaviour, fields = "stall-recover", {"stall": rec}
    lim = cfg.limits
    v, w = governor(v, w, slots, lp.governor_margin, lim.v_max_mps, lim.w_max_radps)
    v, w = command(state.v_prev_mps, state.w_prev_radps, v, w, cfg.dt_s, lim)
    near_mem = state.near
    if lp.planner:
        # not the echoes on other squads' robots: they move on, and would be remembered where they were
        near_mem = remember_near(state.near, *off_robots(px, py, traffic, cfg.robot_radius_m), measured.x_m,
                                 measured.y_m, t_s)
        if stall is None:  # at the pose this command acts from
            v = brake_guard(v, own.x_m, own.y_m, own.theta_rad, near_mem[0], near_mem[1], cfg.robot_radius_m,
                            lim.decel_mps2)
    new = msgspec.structs.replace(state, v_prev_mps=v, w_prev_radps=w, memory=mem, near=near_mem,
                                  inflight=push(inflight, n, v, w), **fields)
    near = _nearest_distance(measured.x_m, measured.y_m, px, py)
    info = LeaderInfo(behaviour=behaviour, nearest_obstacle_m=near, goal_distance_m=dg)
    return new, v, w, info
