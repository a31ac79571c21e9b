"""Angle wrapping: the one implementation the world, the agents and the ARCOS link share."""

from __future__ import annotations

import math

__all__ = ["TWO_PI", "wrap"]

TWO_PI = 2.0 * math.pi


def wrap(a_rad: float) -> float:
    """Wrap an angle [rad] to (-pi, pi].

    ``math.remainder`` is exact (IEEE remainder, no rounding), so the result is the same bits on
    every CPU and no error builds up from an intermediate ``a + pi``.
    """
    r = math.remainder(a_rad, TWO_PI)
    return math.pi if r == -math.pi else r
