"""Signed distance from a point to one obstacle shape: the one formula per shape.

The world's clearance queries (``world.geometry``) and the scenario check that no robot starts
inside an obstacle (``schemas.config``) both use these, so a start the check accepts is one the
world sees clear, to the last bit. Lengths in metres; negative inside a circle or box, 0 on a
segment. Scalar arithmetic only (the numeric contract).
"""

from __future__ import annotations

import math

__all__ = ["box_clearance", "circle_clearance", "segment_clearance"]


def circle_clearance(x: float, y: float, cx: float, cy: float, r: float) -> float:
    """Distance from (x, y) to the circle of centre (cx, cy) and radius r (negative inside)."""
    return math.hypot(x - cx, y - cy) - r


def box_clearance(x: float, y: float, x_min: float, y_min: float, x_max: float, y_max: float) -> float:
    """Distance from (x, y) to an axis-aligned box (negative inside: minus the depth)."""
    qx = max(x_min - x, x - x_max)
    qy = max(y_min - y, y - y_max)
    return math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)


def segment_clearance(x: float, y: float, x0: float, y0: float, ex: float, ey: float) -> float:
    """Distance from (x, y) to the segment from (x0, y0) along (ex, ey) (a point when it has no length)."""
    wx, wy = x - x0, y - y0
    len2 = ex * ex + ey * ey
    u = min(max((wx * ex + wy * ey) / len2, 0.0), 1.0) if len2 > 0.0 else 0.0
    return math.hypot(wx - u * ex, wy - u * ey)
