"""Small pure planar helpers for the agents: angle wrap, rotation, saturation, rate limits.

Conventions (CONTROL.md 1.1): world x right, y up, angles CCW positive [rad]. No state, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.config import DriveLimits

TWO_PI = 2.0 * math.pi


def wrap(a_rad: float) -> float:
    """Wrap an angle [rad] to (-pi, pi]."""
    r = math.remainder(a_rad, TWO_PI)
    return math.pi if r == -math.pi else r


def rotate(x: float, y: float, th_rad: float) -> tuple[float, float]:
    """Rotate the vector (x, y) by th_rad [rad] CCW: R(th) (x, y)."""
    c, s = math.cos(th_rad), math.sin(th_rad)
    return c * x - s * y, s * x + c * y


def frozen_array(a: np.ndarray) -> np.ndarray:
    """Return ``a`` as a float64 array marked read-only (state arrays are never mutated)."""
    out = np.asarray(a, dtype=float)
    out.setflags(write=False)
    return out


EMPTY = frozen_array(np.zeros(0))
"""Shared read-only empty array (default for empty sonar memories)."""


def saturate(v_mps: float, w_radps: float, v_max_mps: float, w_max_radps: float) -> tuple[float, float]:
    """Uniform scaling (CONTROL.md 2.10): (v, w) <- s (v, w), s = min(1, v_max/|v|, w_max/|w|).

    Keeps the curvature (and the direction of the h-point velocity, which is linear in (v, w)).

    Args:
        v_mps: forward speed [m/s].
        w_radps: yaw rate [rad/s].
        v_max_mps: speed limit [m/s] (> 0).
        w_max_radps: yaw-rate limit [rad/s] (> 0).
    """
    s = 1.0
    av, aw = abs(v_mps), abs(w_radps)
    if av > v_max_mps:
        s = v_max_mps / av
    if aw * s > w_max_radps:
        s = w_max_radps / aw
    return v_mps * s, w_radps * s


def rate_limit(
    v_prev_mps: float,
    w_prev_radps: float,
    v_cmd_mps: float,
    w_cmd_radps: float,
    dt_s: float,
    limits: DriveLimits,
) -> tuple[float, float]:
    """Limit the change of a command over one period dt_s [s] (MobileSim p3dx accelerations).

    The speed may grow in magnitude (same sign, or from 0) by at most accel_mps2 * dt; any other
    change (shrinking, or a sign change) by at most decel_mps2 * dt. The yaw rate changes by at
    most w_accel_radps2 * dt either way.

    Returns:
        (v [m/s], w [rad/s]) actually commanded.
    """
    dv = v_cmd_mps - v_prev_mps
    growing = abs(v_cmd_mps) > abs(v_prev_mps) and v_cmd_mps * v_prev_mps >= 0.0
    a = (limits.accel_mps2 if growing else limits.decel_mps2) * dt_s
    dv = min(max(dv, -a), a)
    aw = limits.w_accel_radps2 * dt_s
    dw = min(max(w_cmd_radps - w_prev_radps, -aw), aw)
    return v_prev_mps + dv, w_prev_radps + dw
