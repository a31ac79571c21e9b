"""Pioneer 3-DX drive model: speed saturation, acceleration limits and exact unicycle motion.

CONTROL.md 1.2 (exact zero-order-hold integration) and 2.10 (uniform (v, w) scaling), with the
MobileSim p3dx accelerations of PIONEER.md section 3. Units: m, rad, s.
"""

from __future__ import annotations

import math

from schemas.config import DriveLimits
from world.geometry import wrap_angle

__all__ = ["rate_limit", "saturate", "unicycle_step"]

_W_EPS = 1e-9
"""Below this |w| [rad/s] the motion is integrated as a straight line (CONTROL.md 1.2)."""


def saturate(v: float, w: float, limits: DriveLimits) -> tuple[float, float]:
    """Uniformly scale (v, w) into the speed limits, keeping the curvature v/w.

    s = min(1, v_max/|v|, w_max/|w|) and (v, w) <- s (v, w) (CONTROL.md 2.10).

    Args:
        v: translational speed [m/s].
        w: rotational speed [rad/s].
        limits: drive limits (v_max_mps, w_max_radps used).

    Returns:
        The scaled (v [m/s], w [rad/s]).
    """
    s = 1.0
    if abs(v) > limits.v_max_mps:
        s = limits.v_max_mps / abs(v)
    if abs(w) > limits.w_max_radps:
        s = min(s, limits.w_max_radps / abs(w))
    return v * s, w * s


def _step_toward(prev: float, target: float, max_step: float) -> float:
    """Move ``prev`` toward ``target`` by at most ``max_step`` (>= 0)."""
    if target > prev:
        return min(target, prev + max_step)
    return max(target, prev - max_step)


def _rate_v(v_prev: float, v_cmd: float, dt_s: float, accel: float, decel: float) -> float:
    """Translational rate limit: accel while |v| grows, decel while it shrinks.

    A sign change decelerates to zero first and accelerates in the new direction with the
    time left over in ``dt_s``.
    """
    if v_prev == 0.0 or v_prev * v_cmd > 0.0:
        rate = accel if abs(v_cmd) >= abs(v_prev) else decel
        return _step_toward(v_prev, v_cmd, rate * dt_s)
    t_zero = abs(v_prev) / decel
    if t_zero >= dt_s or v_cmd == 0.0:
        return _step_toward(v_prev, v_cmd, decel * dt_s)
    return math.copysign(min(abs(v_cmd), accel * (dt_s - t_zero)), v_cmd)


def rate_limit(
    v_prev: float,
    w_prev: float,
    v_cmd: float,
    w_cmd: float,
    dt_s: float,
    limits: DriveLimits,
) -> tuple[float, float]:
    """Apply the acceleration limits to a command, from the previously executed speeds.

    Translational: ``accel_mps2`` while |v| grows in the same direction, ``decel_mps2`` while it
    shrinks; through a sign change, decel down to 0 then accel for the rest of ``dt_s``.
    Rotational: ``w_accel_radps2`` both ways.

    Args:
        v_prev: executed translational speed over the last tick [m/s].
        w_prev: executed rotational speed over the last tick [rad/s].
        v_cmd: commanded translational speed [m/s].
        w_cmd: commanded rotational speed [rad/s].
        dt_s: tick length [s].
        limits: drive limits.

    Returns:
        The executable (v [m/s], w [rad/s]) for this tick.
    """
    v = _rate_v(v_prev, v_cmd, dt_s, limits.accel_mps2, limits.decel_mps2)
    w = _step_toward(w_prev, w_cmd, limits.w_accel_radps2 * dt_s)
    return v, w


def unicycle_step(x: float, y: float, theta: float, v: float, w: float, dt_s: float) -> tuple[float, float, float]:
    """Exact unicycle motion for a zero-order-held (v, w) over ``dt_s`` (CONTROL.md 1.2).

    Uses the cancellation-free form of the exact arc,
    x+ = x + (2v/w) sin(w dt/2) cos(theta + w dt/2) (same for y with sin), and a straight line
    when |w| < 1e-9.

    Args:
        x: axle-centre x [m].
        y: axle-centre y [m].
        theta: heading [rad].
        v: translational speed [m/s].
        w: rotational speed [rad/s].
        dt_s: duration [s].

    Returns:
        The new (x [m], y [m], theta [rad]) with theta wrapped to (-pi, pi].
    """
    if abs(w) < _W_EPS:
        d = v * dt_s
        return x + d * math.cos(theta), y + d * math.sin(theta), wrap_angle(theta + w * dt_s)
    half = 0.5 * w * dt_s
    chord = 2.0 * v / w * math.sin(half)
    mid = theta + half
    return x + chord * math.cos(mid), y + chord * math.sin(mid), wrap_angle(theta + w * dt_s)
