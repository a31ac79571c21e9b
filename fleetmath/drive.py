"""Pioneer 3-DX drive limits: the one saturation and the one rate limiter of the project.

The world applies these to every command it executes (``world.sim``); the agents apply the same
functions to what they send (``agents.leader``, ``agents.follower``), so that the (v, w) an agent
believes it commanded is bit for bit the (v, w) the world executes, and followers can feed the
leader's executed command forward. Both functions are idempotent for that reason:
``f(prev, f(prev, cmd)) == f(prev, cmd)`` exactly (``tests/test_drive.py`` checks it).

CONTROL.md 2.10 (uniform (v, w) scaling) and the MobileSim p3dx accelerations of PIONEER.md
section 3. Units: m, rad, s. Scalar arithmetic only (the numeric contract).
"""

from __future__ import annotations

import math

from schemas.config import DriveLimits

__all__ = ["rate_limit", "saturate"]


def _clamp(x: float, limit: float) -> float:
    """``x`` clipped to [-limit, limit]."""
    return max(-limit, min(limit, x))


def saturate(v_mps: float, w_radps: float, v_max_mps: float, w_max_radps: float) -> tuple[float, float]:
    """Uniformly scale (v, w) into the speed limits, keeping the curvature v/w.

    s = min(1, v_max/|v|, w_max/|w|) and (v, w) <- s (v, w) (CONTROL.md 2.10). The scaled values
    are clipped to the limits as well, so a result never exceeds a limit by a rounding ulp and a
    second call returns its input unchanged.

    Args:
        v_mps: translational speed [m/s].
        w_radps: rotational speed [rad/s].
        v_max_mps: speed limit [m/s] (> 0).
        w_max_radps: rotational speed limit [rad/s] (> 0).

    Returns:
        The scaled (v [m/s], w [rad/s]).
    """
    av, aw = abs(v_mps), abs(w_radps)
    if av <= v_max_mps and aw <= w_max_radps:
        return v_mps, w_radps
    s = 1.0
    if av > v_max_mps:
        s = v_max_mps / av
    if aw > w_max_radps:
        s = min(s, w_max_radps / aw)
    return _clamp(v_mps * s, v_max_mps), _clamp(w_radps * s, w_max_radps)


def _step_toward(prev: float, target: float, max_step: float) -> float:
    """Move ``prev`` toward ``target`` by at most ``max_step`` (>= 0); exactly ``target`` if in reach."""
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
    v_prev_mps: float,
    w_prev_radps: float,
    v_cmd_mps: float,
    w_cmd_radps: float,
    dt_s: float,
    limits: DriveLimits,
) -> tuple[float, float]:
    """Apply the acceleration limits to a command, from the previously executed speeds.

    Translational: ``accel_mps2`` while |v| grows in the same direction, ``decel_mps2`` while it
    shrinks; through a sign change, decel down to 0 then accel for the rest of ``dt_s``.
    Rotational: ``w_accel_radps2`` both ways. A command within reach is returned exactly.

    Args:
        v_prev_mps: executed translational speed over the last tick [m/s].
        w_prev_radps: executed rotational speed over the last tick [rad/s].
        v_cmd_mps: commanded translational speed [m/s].
        w_cmd_radps: commanded rotational speed [rad/s].
        dt_s: tick length [s].
        limits: drive limits.

    Returns:
        The executable (v [m/s], w [rad/s]) for this tick.
    """
    v = _rate_v(v_prev_mps, v_cmd_mps, dt_s, limits.accel_mps2, limits.decel_mps2)
    w = _step_toward(w_prev_radps, w_cmd_radps, limits.w_accel_radps2 * dt_s)
    return v, w
