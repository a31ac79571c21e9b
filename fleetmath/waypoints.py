"""Waypoint passing: the one rule the leader steers by and the world scores by.

A waypoint is passed once the leader is within the tolerance of it; several may be passed in one
tick. The leader heads for the first waypoint not yet passed (then the goal); the world's metrics
count the goal only once every waypoint has been passed. Points are anything with ``x_m`` and
``y_m`` (``schemas.messages.Point`` on the wire and in the config). Scalar arithmetic only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

__all__ = ["passed"]


class _Point(Protocol):
    x_m: float
    y_m: float


def passed(waypoints: Sequence[_Point], index: int, x_m: float, y_m: float, tolerance_m: float) -> int:
    """The index of the first waypoint not passed, from ``index`` on, for a leader at (x_m, y_m).

    Waypoints from ``index`` on within ``tolerance_m`` [m] of the leader are passed in order;
    ``len(waypoints)`` once all are.
    """
    i = index
    while i < len(waypoints) and math.hypot(waypoints[i].x_m - x_m, waypoints[i].y_m - y_m) <= tolerance_m:
        i += 1
    return i
