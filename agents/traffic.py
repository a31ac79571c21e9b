"""Right of way between squads: a leader meeting another squad's robot head-on steps aside.

Pure and deterministic. A robot of another squad is *oncoming* when it is ahead along the
leader's way to its target (within ``RANGE_M``), near that line (``LANE_M`` either side) and
heading against it (the cosine of the heading difference below ``ONCOMING_COS``). The leader
then aims ``AHEAD_M`` along its way and ``SIDESTEP_M`` to the side away from the nearest
oncoming robot, to its right on a tie. For two leaders meeting head-on both see the other on
the same side of their own line (exactly so when their headings are opposite), so both step to
their own right (or both to their left) and the squads pass instead of pushing on each other.
Only squads' leaders use it (agents/core.py hands the other squads' poses in a world of squads;
a single formation has no traffic).
"""

from __future__ import annotations

import math

from fleetmath import trig
from schemas.messages import Pose

RANGE_M = 6.0
LANE_M = 1.5
ONCOMING_COS = -0.5
AHEAD_M = 2.0
SIDESTEP_M = 1.2

Target = tuple[float, float, bool]


def keep_clear(own: Pose, target: Target, traffic: tuple[Pose, ...]) -> Target:
    """The point to head for: ``target``, or a side-step past the nearest oncoming robot of another squad."""
    tx, ty = target[0] - own.x_m, target[1] - own.y_m
    d = math.sqrt(tx * tx + ty * ty)
    if d < 1e-9 or not traffic:
        return target
    ux, uy = tx / d, ty / d
    hx, hy = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    best: tuple[float, float] | None = None  # (ahead, lateral) of the nearest oncoming robot
    for p in traffic:
        rx, ry = p.x_m - own.x_m, p.y_m - own.y_m
        ahead, lateral = rx * ux + ry * uy, ry * ux - rx * uy
        heading_cos = hx * trig.cos(p.theta_rad) + hy * trig.sin(p.theta_rad)
        if 0.0 < ahead < RANGE_M and abs(lateral) < LANE_M and heading_cos < ONCOMING_COS and (
                best is None or ahead < best[0]):
            best = (ahead, lateral)
    if best is None:
        return target
    side = -SIDESTEP_M if best[1] >= 0.0 else SIDESTEP_M  # away from it: right (negative left) on a tie
    return own.x_m + AHEAD_M * ux - side * uy, own.y_m + AHEAD_M * uy + side * ux, False
