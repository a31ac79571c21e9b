"""Foxglove channels derived from the raw messages of each tick: pure functions, no I/O.

``derive_tick(state, t_ns, msgs)`` turns one tick's decoded messages into Foxglove messages:

- ``/viz/scene/map`` (SceneUpdate, once, with the map): obstacles, goal, waypoints, and each
  robot's body, heading arrow and label, frame-locked to the robot's frame so they move with its
  transform (the label sits behind the body, never on it);
- ``/viz/tf`` (FrameTransforms, every tick): ``world`` -> each robot id;
- ``/viz/scene/sonar`` (SceneUpdate, every tick): each sonar echo as a cone of the transducer's
  beam width (30 degrees, docs/PIONEER.md section 5) out to the echo range, coloured by range
  (red near, green far); transducers without an echo draw nothing;
- ``/viz/scene/slots`` (SceneUpdate, on each Formation and every tick of a switch's ramp):
  each follower's slot as a ghost disc in its colour (the target of its control point) and a
  link from the leader, frame-locked to the leader's frame;
- ``/viz/path/<id>`` (PosesInFrame, every second of sim time and on the last tick): the last
  90 s of trajectory, one pose a second;
- ``/viz/formation_error/<id>`` (every tick a follower reports): its slot error;
- ``/viz/scene/truth`` (SceneUpdate, every tick of a run whose odometry errs): each robot's true
  pose as a ghost (a translucent disc in its colour with a heading arrow and a "true" label) in
  the world frame, beside its body drawn solid where it believes it is;
- ``/viz/log`` (``foxglove.Log``, one per Event): start, formation switches, faults, the end
  (with "goal reached" when the run succeeded).

Message timestamps are ``state.epoch_ns`` + sim time (see ``replay.canonical``). Colours all
have alpha > 0 and quaternions are unit (rotations about z). The same messages in always give
the same bytes out.
"""

from __future__ import annotations

import json
import math

import msgspec

from agents.formations import current_offsets
from fleetmath import trig
from replay import foxglove as fg
from schemas.messages import (
    AgentState,
    Event,
    Formation,
    Pose,
    SonarScan,
    SquadFormations,
    Stamped,
    Tick,
    TruePose,
    WorldMap,
)
from world.sonar import P3DX_SONAR

MAP_TOPIC = "/viz/scene/map"
TF_TOPIC = "/viz/tf"
SONAR_TOPIC = "/viz/scene/sonar"
SLOTS_TOPIC = "/viz/scene/slots"
"""Not ending in /formation: tools that pick the fleet's Formation channel by its suffix must not take it."""
LOG_TOPIC = "/viz/log"
TRUTH_TOPIC = "/viz/scene/truth"
TRUTH_ALPHA = 0.35
"""Alpha of a true-pose ghost (the body where the robot believes it is is drawn at 0.95)."""
WORLD_FRAME = "world"
PALETTE = ("#e6194b", "#4363d8", "#3cb44b", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#9a6324")
OBSTACLE = fg.color("#6e6e6e", 0.95)
GOAL = fg.color("#ffd700", 0.9)
WAYPOINT = fg.color("#00a0a0", 0.8)
WHITE = fg.color("#ffffff", 0.95)
BODY_HEIGHT_M = 0.3
SAMPLE_NS = 1_000_000_000
PUBLISH_NS = 1_000_000_000
PATH_SAMPLES = 90
SONAR_BEAM_RAD = math.radians(30.0)
"""Beam width drawn for each transducer [rad]: the 30 degree field of view of MobileSim's model."""
RANGE_BANDS = (("#e6194b", 0.75, 0.55), ("#f58231", 1.5, 0.45), ("#ffe119", 2.5, 0.35), ("#3cb44b", math.inf, 0.25))
"""Sonar cone colours by echo range: (colour, upper bound of the band [m], alpha), nearest first."""
LOG_LEVELS = {"start": 2, "end": 2, "formation": 2, "link-up": 2, "bad-formation-request": 3, "late-command": 3,
              "stale-command": 3, "agent-silent": 3, "stall": 3,
              "bad-message": 3, "agent-lost": 4, "link-lost": 4, "collision": 4}
"""foxglove.Log level per Event kind (2 info, 3 warning, 4 error); unknown kinds are warnings."""


def path_topic(robot_id: str) -> str:
    """Topic of one robot's trajectory."""
    return f"/viz/path/{robot_id}"


def error_topic(robot_id: str) -> str:
    """Topic of one follower's formation error series."""
    return f"/viz/formation_error/{robot_id}"


class DeriveState(msgspec.Struct, frozen=True, kw_only=True):
    """What derivation remembers between ticks: robot order, trajectories, the formation in force.

    ``epoch_ns`` [ns since 1970] is added to sim time in every timestamp written.
    """

    robots: tuple[str, ...] = ()
    paths: tuple[tuple[fg.Pose, ...], ...] = ()
    last_sample_ns: int = -SAMPLE_NS
    last_publish_ns: int = -PUBLISH_NS
    epoch_ns: int = 0
    formation: Formation | None = None
    squads: tuple[tuple[str, Formation], ...] = ()
    """A world of squads: each squad's formation in force (squad id, formation)."""
    robot_radius_m: float = 0.26
    """The map's robot radius (true-pose ghosts are drawn at it)."""


def robot_hex(robots: tuple[str, ...], robot_id: str) -> str:
    """A robot's colour as ``#rrggbb``: by its place in the run's robot list (the layout uses the same)."""
    i = robots.index(robot_id) if robot_id in robots else len(robots)
    return PALETTE[i % len(PALETTE)]


def robot_color(state: DeriveState, robot_id: str, a: float = 0.9) -> fg.Color:
    """A robot's colour with alpha ``a``."""
    return fg.color(robot_hex(state.robots, robot_id), a)


def _entity(t: fg.Time, frame: str, eid: str, locked: bool, **prims: object) -> fg.SceneEntity:
    return fg.SceneEntity(timestamp=t, frame_id=frame, id=eid, lifetime=fg.ZERO, frame_locked=locked, **prims)


def _disc(x: float, y: float, diameter_m: float, col: fg.Color, z: float = 0.01) -> fg.CylinderPrimitive:
    return fg.CylinderPrimitive(pose=fg.pose(x, y, z), size=fg.vec(diameter_m, diameter_m, 0.02), bottom_scale=1.0,
                                top_scale=1.0, color=col)


def _label(x: float, y: float, z: float, text: str, col: fg.Color, size: float = 13.0) -> fg.TextPrimitive:
    return fg.TextPrimitive(pose=fg.pose(x, y, z), billboard=True, font_size=size, scale_invariant=True, color=col,
                            text=text)


def _obstacles(t: fg.Time, world: WorldMap) -> fg.SceneEntity:
    cyl = tuple(fg.CylinderPrimitive(pose=fg.pose(c.x_m, c.y_m, 0.25), size=fg.vec(2 * c.r_m, 2 * c.r_m, 0.5),
                                     bottom_scale=1.0, top_scale=1.0, color=OBSTACLE) for c in world.circles)
    cubes = [fg.CubePrimitive(pose=fg.pose((b.x_min_m + b.x_max_m) / 2, (b.y_min_m + b.y_max_m) / 2, 0.25),
                              size=fg.vec(b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m, 0.5), color=OBSTACLE)
             for b in world.boxes]
    for s in world.segments:
        length = math.hypot(s.x2_m - s.x1_m, s.y2_m - s.y1_m)
        heading = trig.atan2(s.y2_m - s.y1_m, s.x2_m - s.x1_m)
        cubes.append(fg.CubePrimitive(pose=fg.pose((s.x1_m + s.x2_m) / 2, (s.y1_m + s.y2_m) / 2, 0.25, heading),
                                      size=fg.vec(max(length, 0.02), 0.08, 0.5), color=OBSTACLE))
    return _entity(t, WORLD_FRAME, "obstacles", False, cylinders=cyl, cubes=tuple(cubes))


def _goal(t: fg.Time, world: WorldMap) -> fg.SceneEntity:
    gx, gy = world.goal_x_m, world.goal_y_m
    return _entity(t, WORLD_FRAME, "goal", False, cylinders=(_disc(gx, gy, 0.5, GOAL),),
                   texts=(_label(gx + 0.45, gy + 0.45, 0.1, "goal", GOAL),))


def _waypoints(t: fg.Time, world: WorldMap) -> fg.SceneEntity:
    wps = world.waypoints
    return _entity(t, WORLD_FRAME, "waypoints", False, cylinders=tuple(_disc(w.x_m, w.y_m, 0.3, WAYPOINT) for w in wps),
                   texts=tuple(_label(w.x_m + 0.35, w.y_m + 0.35, 0.1, f"wp{i + 1}", WAYPOINT)
                               for i, w in enumerate(wps)))


def _body(t: fg.Time, state: DeriveState, robot_id: str, radius_m: float) -> fg.SceneEntity:
    col = robot_color(state, robot_id, 0.95)
    body = fg.CylinderPrimitive(pose=fg.pose(0.0, 0.0, BODY_HEIGHT_M / 2), size=fg.vec(2 * radius_m, 2 * radius_m,
                                BODY_HEIGHT_M), bottom_scale=1.0, top_scale=1.0, color=col)
    arrow = fg.ArrowPrimitive(pose=fg.pose(0.0, 0.0, BODY_HEIGHT_M + 0.02), shaft_length=radius_m,
                              shaft_diameter=0.06, head_length=0.18, head_diameter=0.16, color=WHITE)
    label = _label(-(radius_m + 0.35), 0.0, 0.05, robot_id, col)
    return _entity(t, robot_id, f"body/{robot_id}", True, cylinders=(body,), arrows=(arrow,), texts=(label,))


def map_scene(t_ns: int, state: DeriveState, world: WorldMap) -> fg.SceneUpdate:
    """Obstacles, goal, waypoints and the robot bodies (frame-locked to each robot's frame)."""
    t = fg.stamp(state.epoch_ns + t_ns)
    bodies = tuple(_body(t, state, r, world.robot_radius_m) for r in state.robots)
    return fg.SceneUpdate(entities=(_obstacles(t, world), _goal(t, world), _waypoints(t, world), *bodies))


def truth_scene(t_ns: int, state: DeriveState, truths: list[TruePose], radius_m: float) -> fg.SceneUpdate:
    """Each robot's true pose as a ghost in the world frame: translucent disc, heading arrow, label."""
    t = fg.stamp(state.epoch_ns + t_ns)
    ents = []
    for p in truths:
        col = robot_color(state, p.robot_id, TRUTH_ALPHA)
        disc = fg.CylinderPrimitive(pose=fg.pose(p.x_m, p.y_m, BODY_HEIGHT_M / 2), size=fg.vec(
            2 * radius_m, 2 * radius_m, BODY_HEIGHT_M), bottom_scale=1.0, top_scale=1.0, color=col)
        arrow = fg.ArrowPrimitive(pose=fg.pose(p.x_m, p.y_m, BODY_HEIGHT_M + 0.02, p.theta_rad), shaft_length=radius_m,
                                  shaft_diameter=0.06, head_length=0.18, head_diameter=0.16, color=col)
        label = _label(p.x_m + radius_m + 0.3, p.y_m, 0.05, f"{p.robot_id} true", col, 11.0)
        ents.append(_entity(t, WORLD_FRAME, f"truth/{p.robot_id}", False, cylinders=(disc,), arrows=(arrow,),
                            texts=(label,)))
    return fg.SceneUpdate(entities=tuple(ents))


def transforms(t_ns: int, poses: list[Pose], epoch_ns: int = 0) -> fg.FrameTransforms:
    """``world`` -> robot frame for every pose of the tick."""
    t = fg.stamp(epoch_ns + t_ns)
    # fg.vec(p.x_m, p.y_m) and fg.yaw(p.theta_rad) written out: a recorder's busiest derivation
    vec, quat, tf, sin, cos = fg.Vector3, fg.Quaternion, fg.FrameTransform, trig.sin, trig.cos
    return fg.FrameTransforms(transforms=tuple(
        tf(timestamp=t, parent_frame_id=WORLD_FRAME, child_frame_id=p.robot_id,
           translation=vec(x=round(p.x_m, 4), y=round(p.y_m, 4), z=0.0),
           rotation=quat(x=0.0, y=0.0, z=sin(half := p.theta_rad / 2.0), w=cos(half))) for p in poses))


def _band(r: float) -> int:
    return next(i for i, (_, top, _) in enumerate(RANGE_BANDS) if r < top)


def _cones(scan: SonarScan) -> tuple[fg.TriangleListPrimitive, ...]:
    """One triangle list per range band: a 30 degree wedge from each echoing transducer to its range."""
    bands: list[list[fg.Vector3]] = [[] for _ in RANGE_BANDS]
    half = SONAR_BEAM_RAD / 2
    for (sx, sy, axis), r in zip(P3DX_SONAR, scan.ranges_m, strict=False):
        if r >= scan.max_range_m:
            continue
        reach = r / trig.cos(half)
        bands[_band(r)] += [fg.vec(sx, sy, 0.15), fg.vec(sx + reach * trig.cos(axis - half),
                            sy + reach * trig.sin(axis - half), 0.15),
                            fg.vec(sx + reach * trig.cos(axis + half), sy + reach * trig.sin(axis + half), 0.15)]
    return tuple(fg.TriangleListPrimitive(pose=fg.pose(0.0, 0.0), points=tuple(pts), color=fg.color(hex_rgb, a))
                 for pts, (hex_rgb, _, a) in zip(bands, RANGE_BANDS, strict=True) if pts)


def sonar_scene(t_ns: int, scans: list[SonarScan], epoch_ns: int = 0) -> fg.SceneUpdate:
    """Every echo (a reading below the maximum range) as a cone from its transducer to the echo range."""
    t = fg.stamp(epoch_ns + t_ns)
    return fg.SceneUpdate(entities=tuple(_entity(t, s.robot_id, f"sonar/{s.robot_id}", True, triangles=_cones(s))
                                         for s in scans))


def formation_scene(t_ns: int, state: DeriveState, f: Formation) -> fg.SceneUpdate:
    """Each follower's slot at ``t_ns`` (along the switch ramp) as a ghost disc linked to the leader."""
    return fg.SceneUpdate(entities=(_formation_entity(t_ns, state, f, "formation"),))


def _formation_entity(t_ns: int, state: DeriveState, f: Formation, eid: str) -> fg.SceneEntity:
    t = fg.stamp(state.epoch_ns + t_ns)
    offsets = current_offsets(f, t_ns)
    ghosts = tuple(_disc(fwd, left, 0.4, robot_color(state, rid, 0.3), 0.02) for rid, (fwd, left) in offsets.items())
    links = fg.LinePrimitive(type=2, pose=fg.pose(0.0, 0.0), thickness=0.03, scale_invariant=False,
                             points=tuple(p for fwd, left in offsets.values() for p in (fg.vec(0, 0, 0.03),
                                                                                        fg.vec(fwd, left, 0.03))),
                             color=robot_color(state, f.leader_id, 0.5))
    return _entity(t, f.leader_id, eid, True, cylinders=ghosts, lines=(links,))


def _ramping(f: Formation | None, t_ns: int) -> bool:
    return f is not None and f.ramp_s > 0 and f.t_ns <= t_ns <= f.t_ns + round(f.ramp_s * 1e9)


def event_log(ev: Event, stamp_ns: int) -> fg.Log:
    """An Event as a foxglove.Log line stamped ``stamp_ns`` [ns]; the end says whether the goal was reached."""
    text = f"{ev.kind}{' ' + ev.robot_id if ev.robot_id else ''}"
    detail = ev.detail
    if ev.kind == "end":
        try:
            s = json.loads(detail)
            text += f": {'goal reached' if s.get('success') else 'goal not reached'} ({s.get('end_reason', '?')})"
        except (ValueError, AttributeError):
            pass
    return fg.Log(timestamp=fg.stamp(stamp_ns), level=LOG_LEVELS.get(ev.kind, 3),
                  message=f"{text}: {detail}" if detail else text, name="world", file="", line=0)


def _paths(state: DeriveState, t_ns: int, poses: list[Pose], final: bool) -> tuple[DeriveState, list]:
    """Sample the trajectories every second; publish them every second and at the end."""
    by_id = {p.robot_id: p for p in poses}
    paths = state.paths or tuple(() for _ in state.robots)
    if t_ns - state.last_sample_ns >= SAMPLE_NS and by_id:
        paths = tuple(
            (*path, fg.pose(by_id[r].x_m, by_id[r].y_m, 0.0, by_id[r].theta_rad))[-PATH_SAMPLES:] if r in by_id
            else path for r, path in zip(state.robots, paths, strict=True))
        state = msgspec.structs.replace(state, last_sample_ns=t_ns)
    state = msgspec.structs.replace(state, paths=paths)
    if not by_id or (t_ns - state.last_publish_ns < PUBLISH_NS and not final):
        return state, []
    t = fg.stamp(state.epoch_ns + t_ns)
    out = [(path_topic(r), fg.PosesInFrame(timestamp=t, frame_id=WORLD_FRAME, poses=path))
           for r, path in zip(state.robots, paths, strict=True) if path]
    return msgspec.structs.replace(state, last_publish_ns=t_ns), out


def _formation(state: DeriveState, t_ns: int, formations: list[Formation]) -> tuple[DeriveState, list]:
    if formations:
        state = msgspec.structs.replace(state, formation=formations[-1])
    f = state.formation
    if f is None or not (formations or _ramping(f, t_ns)) or not f.slots:
        return state, []
    return state, [(SLOTS_TOPIC, formation_scene(t_ns, state, f))]


def _squads(state: DeriveState, t_ns: int, msgs: list[SquadFormations]) -> tuple[DeriveState, list]:
    """A world of squads: every squad's slots (entity ``formation/<squad>``) on a change and while one ramps."""
    if msgs:
        state = msgspec.structs.replace(state, squads=tuple((sf.squad, sf.formation) for sf in msgs[-1].squads))
    if not state.squads or not (msgs or any(_ramping(f, t_ns) for _, f in state.squads)):
        return state, []
    ents = tuple(_formation_entity(t_ns, state, f, f"formation/{sid}") for sid, f in state.squads if f.slots)
    return state, [(SLOTS_TOPIC, fg.SceneUpdate(entities=ents))] if ents else []


def derive_tick(state: DeriveState, t_ns: int, msgs: list[Stamped]) -> tuple[DeriveState, list[tuple[str, object]]]:
    """The derived messages of one tick, as (topic, Foxglove Struct) pairs in a fixed order.

    Args:
        state: what earlier ticks left (``DeriveState(epoch_ns=...)`` at the start).
        t_ns: sim time of the tick [ns].
        msgs: the tick's raw messages, decoded, in canonical order.
    """
    by_type: dict[type, list] = {}
    for m in msgs:
        by_type.setdefault(type(m), []).append(m)
    ticks: list[Tick] = by_type.get(Tick, [])
    if ticks and not state.robots:
        state = msgspec.structs.replace(state, robots=ticks[0].robots)
    poses: list[Pose] = by_type.get(Pose, [])
    scans: list[SonarScan] = by_type.get(SonarScan, [])
    epoch = state.epoch_ns
    out: list[tuple[str, object]] = [(MAP_TOPIC, map_scene(t_ns, state, w)) for w in by_type.get(WorldMap, [])]
    for w in by_type.get(WorldMap, []):
        state = msgspec.structs.replace(state, robot_radius_m=w.robot_radius_m)
    if poses:
        out.append((TF_TOPIC, transforms(t_ns, poses, epoch)))
    if scans:
        out.append((SONAR_TOPIC, sonar_scene(t_ns, scans, epoch)))
    if truths := by_type.get(TruePose, []):
        out.append((TRUTH_TOPIC, truth_scene(t_ns, state, truths, state.robot_radius_m)))
    state, formation = _formation(state, t_ns, by_type.get(Formation, []))
    out += formation
    state, squads = _squads(state, t_ns, by_type.get(SquadFormations, []))
    out += squads
    if state.robots:
        state, paths = _paths(state, t_ns, poses, any(t.final for t in ticks))
        out += paths
    t = fg.stamp(epoch + t_ns)
    out += [(error_topic(m.robot_id), fg.FormationError(timestamp=t, tick=m.tick, robot_id=m.robot_id,
                                                        error_m=m.formation_error_m, behaviour=m.behaviour))
            for m in by_type.get(AgentState, []) if m.role == "follower"]
    out += [(LOG_TOPIC, event_log(ev, epoch + t_ns)) for ev in by_type.get(Event, [])]
    return state, out
