"""Where the other robots are, by the follower's own sonar: a correction of their broadcast poses.

Every robot broadcasts the pose its odometry reports, in the frame its odometry started in. When
odometry errs (a real robot, MobileSim's default, a scenario's ``[odometry]``) those frames drift
apart: the leader's broadcast position, read in a follower's frame, is off by the sum of both
robots' drift, and the follower holds its slot around a leader that is not there. What the
follower's sonar sees of another robot's body is in its own frame, whatever either odometry did.

``sight_others`` keeps, per other robot, an offset (dx, dy) [m] added to its broadcast position.
Each tick, every valid sonar return (its beam-axis point, placed with the follower's own pose) is
given to the robot whose corrected body surface it lies nearest, if within ``sonar_fix_gate_m`` of
it: a return on a body of radius R centred at C lies on the circle |p - C| = R. The offset moves
by ``sonar_fix_gain`` times the mean Gauss-Newton step of that circle fit (each return moves the
centre along the line from the return to the centre, by its residual |p - C| - R), and is kept
within ``sonar_fix_max_m``. ``sonar_fix_body = "p3dx"`` fits the P3-DX's box instead (turned
with the robot's broadcast heading; each return moves the body along the outward normal of the
outline at its nearest point): the body of MobileSim's and a real robot's, whose rear face is
301 mm behind the rotation centre, where a circle of 250 mm would put it 51 mm too near. A
robot no return touches keeps its offset: drift is slow, and an offset is right until the drift
moves on. Only the position is corrected: a heading difference
between two frames still turns the slot about the leader.

This is relative localisation from what one robot senses of another, as in cooperative
localisation (Roumeliotis and Bekey, "Distributed multirobot localization", IEEE Trans. Robotics
and Automation 18(5), 2002; Howard, Mataric and Sukhatme, "Localization for mobile robot teams using
maximum likelihood estimation", IROS 2002) and formations kept by local sensing of a friend (Fredslund
and Mataric, "A general algorithm for robot formations using local sensing and minimal
communication", IEEE Trans. Robotics and Automation 18(5), 2002), reduced to a filtered circle fit
on the Pioneer's 16 sonar returns. Pure: inputs to outputs, plain float arithmetic (docs/NUMERICS.md).
"""

from __future__ import annotations

import math

import msgspec

from agents.sonar import ALL_SONAR_IDS, beam_points
from fleetmath import trig
from schemas.config import AgentConfig
from schemas.messages import Pose, SonarScan

Fixes = tuple[tuple[str, float, float], ...]
"""Per other robot: (robot id, dx [m], dy [m]) added to its broadcast position, in the order first seen."""


def shifted(p: Pose, fixes: Fixes) -> Pose:
    """``p`` moved by its robot's offset in ``fixes`` (itself when it has none)."""
    for rid, dx, dy in fixes:
        if rid == p.robot_id:
            return msgspec.structs.replace(p, x_m=p.x_m + dx, y_m=p.y_m + dy)
    return p


P3DX_FRONT_M, P3DX_REAR_M, P3DX_HALF_WIDTH_M = 0.210, 0.301, 0.2125
"""The P3-DX's body box about its rotation centre: 210 mm ahead, 301 mm behind, 425 mm wide (ARIA's
p3dx.p: RobotLengthFront, RobotLengthRear, RobotWidth)."""


def surface(x: float, y: float, p: Pose, body: str, radius_m: float) -> tuple[float, float, float] | None:
    """Where the point (x, y) lies against robot ``p``'s body: (residual e [m], unit direction nx, ny)
    such that moving the body by e along (nx, ny) puts the point on its surface (e > 0: the point is
    outside). ``body``: ``circle`` (radius ``radius_m`` about the pose) or ``p3dx`` (the box, turned
    with the pose's heading). None where the direction is undefined (the point at the centre)."""
    dx, dy = x - p.x_m, y - p.y_m
    if body == "circle":
        d = math.hypot(dx, dy)
        return None if d < 1e-9 else (d - radius_m, dx / d, dy / d)
    c, s = trig.cos(p.theta_rad), trig.sin(p.theta_rad)
    u, v = c * dx + s * dy, -s * dx + c * dy  # in the robot's frame
    qu, qv = min(max(u, -P3DX_REAR_M), P3DX_FRONT_M), min(max(v, -P3DX_HALF_WIDTH_M), P3DX_HALF_WIDTH_M)
    if qu != u or qv != v:  # outside: the nearest point of the outline
        eu, ev = u - qu, v - qv
        e = math.hypot(eu, ev)
        nu, nv = eu / e, ev / e
    else:  # inside: out through the nearest face
        faces = ((P3DX_FRONT_M - u, 1.0, 0.0), (u + P3DX_REAR_M, -1.0, 0.0), (P3DX_HALF_WIDTH_M - v, 0.0, 1.0),
                 (v + P3DX_HALF_WIDTH_M, 0.0, -1.0))
        depth, nu, nv = min(faces)
        e = -depth
    return e, c * nu - s * nv, s * nu + c * nv


def sight_others(fixes: Fixes, own: Pose, others: tuple[Pose, ...], scan: SonarScan,
                 cfg: AgentConfig) -> tuple[Fixes, tuple[Pose, ...]]:
    """One tick of the correction: the new offsets and ``others`` moved by them.

    Args:
        fixes: the offsets of the previous tick.
        own: the follower's pose (its odometry's), with which its sonar returns are placed.
        others: the other robots' broadcast poses of this tick.
        scan: the follower's sonar scan of this tick.
        cfg: agent configuration (``follower.sonar_fix_*``, ``robot_radius_m``, ``sonar``).
    """
    fp = cfg.follower
    table = {rid: (dx, dy) for rid, dx, dy in fixes}
    order = [rid for rid, _, _ in fixes] + [p.robot_id for p in others if p.robot_id not in table]
    moved = [shifted(p, fixes) for p in others]
    px, py = beam_points(own, scan, ALL_SONAR_IDS, cfg.sonar.min_range_m, cfg.sonar.max_range_m)
    gate = fp.sonar_fix_gate_m
    steps: dict[str, list[float]] = {}
    for x, y in zip(px.tolist(), py.tolist(), strict=True):
        best: tuple[float, float, float, Pose] | None = None  # (|residual|, step direction x, y, robot)
        for p in moved:
            got = surface(x, y, p, fp.sonar_fix_body, cfg.robot_radius_m)
            if got is not None and abs(got[0]) < gate and (best is None or abs(got[0]) < best[0]):
                best = (abs(got[0]), got[0] * got[1], got[0] * got[2], p)
        if best is None:
            continue
        _, sx, sy, p = best
        acc = steps.setdefault(p.robot_id, [0.0, 0.0, 0.0])
        acc[0] += sx
        acc[1] += sy
        acc[2] += 1.0
    out: list[tuple[str, float, float]] = []
    for rid in order:
        dx, dy = table.get(rid, (0.0, 0.0))
        if rid in steps:
            sx, sy, n = steps[rid]
            dx, dy = dx + fp.sonar_fix_gain * sx / n, dy + fp.sonar_fix_gain * sy / n
            norm = math.hypot(dx, dy)
            if norm > fp.sonar_fix_max_m:
                dx, dy = dx * fp.sonar_fix_max_m / norm, dy * fp.sonar_fix_max_m / norm
        if dx != 0.0 or dy != 0.0 or rid in table:
            out.append((rid, dx, dy))
    new = tuple(out)
    return new, tuple(shifted(p, new) for p in others)
