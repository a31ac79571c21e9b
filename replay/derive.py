"""Foxglove channels derived from the raw messages of each tick: pure functions, no I/O.

``derive_tick(state, t_ns, msgs)`` turns one tick's decoded messages into Foxglove messages:

- ``/viz/scene/map`` (SceneUpdate, once, with the map): obstacles, goal, and each robot's body
  and heading, frame-locked to the robot's frame so they move with its transform;
- ``/viz/tf`` (FrameTransforms, every tick): ``world`` -> each robot id;
- ``/viz/scene/sonar`` (SceneUpdate, every tick): each sonar echo as a ray to the echo point;
- ``/viz/path/<id>`` (PosesInFrame, every second of sim time and on the last tick): the last
  90 s of trajectory, one pose a second;
- ``/viz/formation_error/<id>`` (every tick a follower reports): its slot error.

Colours all have alpha > 0 and quaternions are unit (rotations about z). The same messages in
always give the same bytes out.
"""

from __future__ import annotations

import math

import msgspec

from fleetmath import trig
from replay import foxglove as fg
from schemas.messages import AgentState, Pose, SonarScan, Stamped, Tick, WorldMap
from world.sonar import P3DX_SONAR

MAP_TOPIC = "/viz/scene/map"
TF_TOPIC = "/viz/tf"
SONAR_TOPIC = "/viz/scene/sonar"
WORLD_FRAME = "world"
PALETTE = ("#e6194b", "#4363d8", "#3cb44b", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#9a6324")
OBSTACLE = fg.color("#6e6e6e", 0.9)
GOAL = fg.color("#ffd700", 0.9)
ECHO = fg.color("#00c8c8", 0.6)
BODY_HEIGHT_M = 0.3
SAMPLE_NS = 1_000_000_000
PUBLISH_NS = 1_000_000_000
PATH_SAMPLES = 90


def path_topic(robot_id: str) -> str:
    """Topic of one robot's trajectory."""
    return f"/viz/path/{robot_id}"


def error_topic(robot_id: str) -> str:
    """Topic of one follower's formation error series."""
    return f"/viz/formation_error/{robot_id}"


class DeriveState(msgspec.Struct, frozen=True, kw_only=True):
    """What derivation remembers between ticks: robot order and the trajectory samples."""

    robots: tuple[str, ...] = ()
    paths: tuple[tuple[fg.Pose, ...], ...] = ()
    last_sample_ns: int = -SAMPLE_NS
    last_publish_ns: int = -PUBLISH_NS


def robot_color(state: DeriveState, robot_id: str, a: float = 0.9) -> fg.Color:
    """A robot's colour: by its place in the tick's robot list."""
    i = state.robots.index(robot_id) if robot_id in state.robots else len(state.robots)
    return fg.color(PALETTE[i % len(PALETTE)], a)


def _entity(t: fg.Time, frame: str, eid: str, locked: bool, **prims: object) -> fg.SceneEntity:
    return fg.SceneEntity(timestamp=t, frame_id=frame, id=eid, lifetime=fg.ZERO, frame_locked=locked, **prims)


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
                                      size=fg.vec(max(length, 0.02), 0.05, 0.5), color=OBSTACLE))
    return _entity(t, WORLD_FRAME, "obstacles", False, cylinders=cyl, cubes=tuple(cubes))


def _goal(t: fg.Time, world: WorldMap) -> fg.SceneEntity:
    gx, gy = world.goal_x_m, world.goal_y_m
    marker = fg.CylinderPrimitive(pose=fg.pose(gx, gy, 0.01), size=fg.vec(0.3, 0.3, 0.02), bottom_scale=1.0,
                                  top_scale=1.0, color=GOAL)
    label = fg.TextPrimitive(pose=fg.pose(gx, gy, 0.4), billboard=True, font_size=14.0, scale_invariant=True,
                             color=GOAL, text="goal")
    return _entity(t, WORLD_FRAME, "goal", False, cylinders=(marker,), texts=(label,))


def _body(t: fg.Time, state: DeriveState, robot_id: str, radius_m: float) -> fg.SceneEntity:
    col = robot_color(state, robot_id)
    body = fg.CylinderPrimitive(pose=fg.pose(0.0, 0.0, BODY_HEIGHT_M / 2), size=fg.vec(2 * radius_m, 2 * radius_m,
                                BODY_HEIGHT_M), bottom_scale=1.0, top_scale=1.0, color=col)
    arrow = fg.ArrowPrimitive(pose=fg.pose(0.0, 0.0, BODY_HEIGHT_M + 0.02), shaft_length=radius_m,
                              shaft_diameter=0.04, head_length=0.12, head_diameter=0.1, color=fg.color("#ffffff", 0.9))
    label = fg.TextPrimitive(pose=fg.pose(0.0, 0.0, BODY_HEIGHT_M + 0.3), billboard=True, font_size=14.0,
                             scale_invariant=True, color=col, text=robot_id)
    return _entity(t, robot_id, f"body/{robot_id}", True, cylinders=(body,), arrows=(arrow,), texts=(label,))


def map_scene(t_ns: int, state: DeriveState, world: WorldMap) -> fg.SceneUpdate:
    """Obstacles, goal and the robot bodies (frame-locked to each robot's frame)."""
    t = fg.stamp(t_ns)
    bodies = tuple(_body(t, state, r, world.robot_radius_m) for r in state.robots)
    return fg.SceneUpdate(entities=(_obstacles(t, world), _goal(t, world), *bodies))


def transforms(t_ns: int, poses: list[Pose]) -> fg.FrameTransforms:
    """``world`` -> robot frame for every pose of the tick."""
    t = fg.stamp(t_ns)
    return fg.FrameTransforms(transforms=tuple(
        fg.FrameTransform(timestamp=t, parent_frame_id=WORLD_FRAME, child_frame_id=p.robot_id,
                          translation=fg.vec(p.x_m, p.y_m), rotation=fg.yaw(p.theta_rad)) for p in poses))


def sonar_scene(t_ns: int, scans: list[SonarScan]) -> fg.SceneUpdate:
    """Every echo (a reading below the maximum range) as a ray from its transducer to the echo point."""
    t = fg.stamp(t_ns)
    entities = []
    for s in scans:
        pts: list[fg.Vector3] = []
        for (sx, sy, axis), r in zip(P3DX_SONAR, s.ranges_m, strict=False):
            if r >= s.max_range_m:
                continue
            ex, ey = sx + r * trig.cos(axis), sy + r * trig.sin(axis)
            pts += [fg.vec(sx, sy, 0.2), fg.vec(ex, ey, 0.2)]
        rays = fg.LinePrimitive(type=2, pose=fg.pose(0.0, 0.0), thickness=0.02, scale_invariant=False,
                                points=tuple(pts), color=ECHO)
        entities.append(_entity(t, s.robot_id, f"sonar/{s.robot_id}", True, lines=(rays,)))
    return fg.SceneUpdate(entities=tuple(entities))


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
    t = fg.stamp(t_ns)
    out = [(path_topic(r), fg.PosesInFrame(timestamp=t, frame_id=WORLD_FRAME, poses=path))
           for r, path in zip(state.robots, paths, strict=True) if path]
    return msgspec.structs.replace(state, last_publish_ns=t_ns), out


def derive_tick(state: DeriveState, t_ns: int, msgs: list[Stamped]) -> tuple[DeriveState, list[tuple[str, object]]]:
    """The derived messages of one tick, as (topic, Foxglove Struct) pairs in a fixed order.

    Args:
        state: what earlier ticks left (``DeriveState()`` at the start).
        t_ns: sim time of the tick [ns].
        msgs: the tick's raw messages, decoded, in canonical order.
    """
    by_type: dict[type, list] = {}
    for m in msgs:
        by_type.setdefault(type(m), []).append(m)
    ticks: list[Tick] = by_type.get(Tick, [])
    if ticks and not state.robots:
        state = DeriveState(robots=ticks[0].robots)
    poses: list[Pose] = by_type.get(Pose, [])
    scans: list[SonarScan] = by_type.get(SonarScan, [])
    out: list[tuple[str, object]] = [(MAP_TOPIC, map_scene(t_ns, state, w)) for w in by_type.get(WorldMap, [])]
    if poses:
        out.append((TF_TOPIC, transforms(t_ns, poses)))
    if scans:
        out.append((SONAR_TOPIC, sonar_scene(t_ns, scans)))
    if state.robots:
        state, paths = _paths(state, t_ns, poses, any(t.final for t in ticks))
        out += paths
    t = fg.stamp(t_ns)
    out += [(error_topic(m.robot_id), fg.FormationError(timestamp=t, tick=m.tick, robot_id=m.robot_id,
                                                        error_m=m.formation_error_m, behaviour=m.behaviour))
            for m in by_type.get(AgentState, []) if m.role == "follower"]
    return state, out
