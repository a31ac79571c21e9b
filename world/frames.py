"""Per-robot input frames: each agent's one message per tick (``schemas.messages.AgentInputs``).

An agent needs its own pose and sonar, its leader's pose and the poses of robots near enough to
matter to it: sonar echoes on their bodies (within the sonar's range) are masked, and the
follower's shell and safety filter react to robots a few metres away at most. A robot farther
than ``sensing_radius_m`` has no effect on an agent's outputs: its body is beyond every sonar
point (masks), beyond the shell radius, and its safety-filter half-plane
``n.u >= v_k - alpha (d - D_rob)`` is slack for any h-point speed under alpha (R - D_rob - 1) m/s
(about 2 m/s with the defaults). So a frame holds a bounded number of poses in a fleet of any
size, and the agent's work per tick does not grow with N.

Which robots are a robot's formation partners is decided in one place, ``partners``: today every
robot of a squad needs its squad's leader (a scenario without squads is one squad).
Pure: no I/O, no clock; plain arithmetic only (docs/NUMERICS.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from schemas.messages import AgentInputs, Pose, SonarScan

__all__ = ["SENSE_MARGIN_M", "build_frames", "needed_robots", "partners", "sensing_radius_m"]

SENSE_MARGIN_M = 2.0
"""Added to the sonar's maximum range: body radius, the sonar and map masks' margins (0.15 m,
0.4 m), the delay extrapolation of the other robots (v_max times the delay), and slack."""


def sensing_radius_m(max_range_m: float) -> float:
    """Robots whose centres are within this distance [m] of a robot's centre go in its frame."""
    return max_range_m + SENSE_MARGIN_M


def partners(leaders: Mapping[str, str], robot_id: str) -> frozenset[str]:
    """The robots ``robot_id`` needs wherever they are: the leader of its squad's formation
    (``leaders``: robot id -> its squad's leader now)."""
    return frozenset((leaders[robot_id],)) if robot_id in leaders else frozenset()


def needed_robots(i: int, xy: Sequence[tuple[float, float]], ids: Sequence[str], always: frozenset[str],
                  radius_m: float) -> list[int]:
    """Indices (scenario order) of the robots robot ``i`` needs: itself, ``always`` (its partners)
    and every robot whose centre is within ``radius_m`` of its own."""
    x, y = xy[i]
    r2 = radius_m * radius_m
    out = []
    for j, (xj, yj) in enumerate(xy):
        dx, dy = xj - x, yj - y
        if j == i or ids[j] in always or dx * dx + dy * dy <= r2:
            out.append(j)
    return out


def build_frames(poses: Sequence[Pose], scans: Sequence[SonarScan], leaders: Mapping[str, str], formation_tick: int,
                 dt_s: float, final: bool, max_range_m: float) -> list[AgentInputs]:
    """One frame per robot (scenario order) from the tick's poses and scans (same order);
    ``formation_tick`` is the Tick's (the formation message in force)."""
    xy = [(p.x_m, p.y_m) for p in poses]
    ids = [p.robot_id for p in poses]
    radius = sensing_radius_m(max_range_m)
    out = []
    for i, (p, scan) in enumerate(zip(poses, scans, strict=True)):
        near = needed_robots(i, xy, ids, partners(leaders, p.robot_id), radius)
        out.append(AgentInputs(tick=p.tick, t_ns=p.t_ns, robot_id=p.robot_id, dt_s=dt_s,
                               poses=tuple(poses[j] for j in near), sonar=scan,
                               formation_tick=formation_tick, final=final))
    return out
