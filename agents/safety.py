"""Follower obstacle handling: protected shell (eq. 13, docs/CONTROL.md 5.1) and h-point CBF filter (5.3).

Both are pure. The shell slides the follower's slot along its rho_d circle around the leader,
away from the nearest obstacle or robot point; the CBF projects the h-point velocity so that
the h-point keeps its distance to remembered sonar points and to the other robots.
"""

from __future__ import annotations

import math

import numpy as np

from agents.geometry import wrap
from agents.sonar import update_memory
from fleetmath import trig
from schemas.config import FollowerParams
from schemas.messages import Pose


def nearest_point(
    own: Pose, px: np.ndarray, py: np.ndarray, others: tuple[Pose, ...], radius_m: float
) -> tuple[float, float, float]:
    """Nearest obstacle point to the robot centre: a sonar point, or another robot's body.

    Args:
        own: own pose (axle centre).
        px, py: sonar points of this scan, world frame [m].
        others: other robots' poses; their distance is |c_k - c| - radius_m.
        radius_m: robot radius R [m].

    Returns:
        (l [m], bearing [rad, world frame] of the point from the centre, sonar-only nearest
        distance [m] or -1 when there is no sonar point). l is inf when there is nothing.
    """
    best, bearing, sonar_best = math.inf, 0.0, -1.0
    x, y = own.x_m, own.y_m
    for a, b in zip(px.tolist(), py.tolist(), strict=True):
        d = math.hypot(a - x, b - y)
        if d < best:
            best, bearing = d, trig.atan2(b - y, a - x)
    if best < math.inf:
        sonar_best = best
    for k in others:
        dx, dy = k.x_m - x, k.y_m - y
        d = math.hypot(dx, dy) - radius_m
        if d < best:
            best, bearing = d, trig.atan2(dy, dx)
    return best, bearing, sonar_best


def shell_shift(
    sign: int,
    shift_rad: float,
    l_m: float,
    gamma_rad: float,
    rho_d_m: float,
    phi_d_rad: float,
    dt_s: float,
    fp: FollowerParams,
) -> tuple[int, float]:
    """One step of eq. 13 with a latched sign and a rate-limited shift.

    phi'_d = phi_d - sgn(wrap(phi_d - gamma)) arccos(1 - (l_d - l)^2 / (2 rho_d^2)) when l < l_d.

    Args:
        sign: latched sign (0 = not latched).
        shift_rad: current shift phi'_d - phi_d [rad].
        l_m: distance from the follower centre to the nearest obstacle point [m].
        gamma_rad: bearing of that point from the follower centre, referenced to the leader
            heading [rad].
        rho_d_m, phi_d_rad: nominal slot in polar form (docs/CONTROL.md 1.4).
        dt_s: period [s].
        fp: follower parameters (shell_radius_m = l_d, shell_rate_radps).

    Returns:
        (new latched sign, new shift [rad]).
    """
    target = 0.0
    if l_m < fp.shell_radius_m and rho_d_m > 1e-6:
        if sign == 0:
            sign = -1 if wrap(phi_d_rad - gamma_rad) < 0.0 else 1
        c = fp.shell_radius_m - l_m
        arg = min(1.0, max(-1.0, 1.0 - c * c / (2.0 * rho_d_m * rho_d_m)))
        target = -sign * trig.acos(arg)
    else:
        sign = 0
    step = fp.shell_rate_radps * dt_s
    return sign, shift_rad + min(max(target - shift_rad, -step), step)


def _point_constraints(
    hx: float, hy: float, mx: np.ndarray, my: np.ndarray, fp: FollowerParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half-planes n.u >= b of the memory points within cbf_range_m of h (memory order)."""
    dx, dy = hx - mx, hy - my
    d2 = dx * dx + dy * dy
    sel = (d2 < fp.cbf_range_m * fp.cbf_range_m).nonzero()[0]
    d = np.maximum(np.sqrt(d2[sel]), 1e-9)
    return dx[sel] / d, dy[sel] / d, -fp.cbf_alpha_ps * (d - fp.cbf_d_obs_m)


def _robot_constraints(
    hx: float, hy: float, others: tuple[Pose, ...], fp: FollowerParams
) -> list[tuple[float, float, float]]:
    """Half-planes of the other robots: n.u >= n.(v_k u(phi_k)) - alpha (|h - c_k| - D_rob)."""
    out = []
    for k in others:
        dx, dy = hx - k.x_m, hy - k.y_m
        d = math.hypot(dx, dy)
        if d > 1e-9:
            nx, ny = dx / d, dy / d
            vk = k.v_mps * (nx * trig.cos(k.theta_rad) + ny * trig.sin(k.theta_rad))
            out.append((nx, ny, vk - fp.cbf_alpha_ps * (d - fp.cbf_d_rob_m)))
    return out


def _project(ux: float, uy: float, cons: list[tuple[float, float, float]], sweeps: int) -> tuple[float, float, bool]:
    """Sequential projection onto the half-planes n.u >= b, ``sweeps`` passes (early exit)."""
    active = False
    for _ in range(sweeps):
        changed = False
        for nx, ny, b in cons:
            gap = b - nx * ux - ny * uy
            if gap > 1e-12:
                ux, uy, changed = ux + gap * nx, uy + gap * ny, True
        if not changed:
            break
        active = True
    return ux, uy, active


def cbf_filter(
    hx: float,
    hy: float,
    ux: float,
    uy: float,
    mx: np.ndarray,
    my: np.ndarray,
    others: tuple[Pose, ...],
    fp: FollowerParams,
    sweeps: int = 4,
) -> tuple[float, float, bool]:
    """Sequential projection of the h-point velocity u_h [m/s] onto the CBF half-planes (5.3).

    For each constraint in order, if n.u < b then u <- u + (b - n.u) n; ``sweeps`` passes.
    Constraints: memory points O_j within cbf_range_m (n = (h - O_j)/|h - O_j|,
    b = -alpha (|h - O_j| - D_obs)), then robots k (b = n.(v_k u(phi_k)) - alpha (|h - c_k| - D_rob)).

    Args:
        hx, hy: h-point [m]; ux, uy: nominal h velocity [m/s]; mx, my: memory points [m];
        others: other robots' poses with their velocities; fp: parameters.

    Returns:
        (u_x, u_y [m/s], whether any projection was applied).
    """
    cons = _robot_constraints(hx, hy, others, fp)
    violated = any(b - nx * ux - ny * uy > 1e-12 for nx, ny, b in cons)
    if mx.size:
        nx, ny, b = _point_constraints(hx, hy, mx, my, fp)
        if nx.size:
            violated = violated or bool((b - nx * ux - ny * uy).max() > 1e-12)
            cons = list(zip(nx.tolist(), ny.tolist(), b.tolist(), strict=True)) + cons
    if not violated:
        return ux, uy, False
    return _project(ux, uy, cons, sweeps)


BODY_MARGIN_M = 0.03
BODY_TAU_S = 0.2
"""The body guard (:func:`body_guard`): the robot centre approaches a remembered sonar point at most at
(d - R - BODY_MARGIN_M) / BODY_TAU_S. The h-point filter keeps h, ahead of the axle, off the points; the
body beside and behind it (a door jamb as a follower on the trail turns past it) is this guard's."""


def body_guard(v_mps: float, x: float, y: float, theta_rad: float, mx: np.ndarray, my: np.ndarray,
               radius_m: float) -> float:
    """The forward speed ``v_mps`` limited so that the body (centre (x, y), heading ``theta_rad``, radius
    ``radius_m``) does not close on any remembered point (mx, my) faster than the BODY_TAU_S rule allows
    (or at all within BODY_MARGIN_M of it); a rotation moves no part of a round body and is never limited."""
    if mx.size == 0 or v_mps == 0.0:
        return v_mps
    dx, dy = mx - x, my - y
    d = np.sqrt(dx * dx + dy * dy)
    reach = radius_m + BODY_MARGIN_M + abs(v_mps) * BODY_TAU_S
    sel = (d < reach) & (d > 1e-9)
    if not sel.any():
        return v_mps
    c, s = trig.cos(theta_rad), trig.sin(theta_rad)
    sign = 1.0 if v_mps > 0.0 else -1.0
    closing = sign * (dx[sel] * c + dy[sel] * s) / d[sel]  # > 0: driving toward the point
    room = np.maximum(0.0, d[sel] - radius_m - BODY_MARGIN_M) / BODY_TAU_S
    ok = closing > 1e-9
    if not ok.any():
        return v_mps
    cap = float((room[ok] / closing[ok]).min())
    return sign * min(abs(v_mps), cap)


BRAKE_MARGIN_M = 0.08
BRAKE_WEDGE_RAD = math.radians(30.0)
BRAKE_SIDE_MARGIN_M = 0.01
"""The brake guard (:func:`brake_guard`) keeps the body BRAKE_MARGIN_M off every point it remembers within
BRAKE_WEDGE_RAD of its heading (the last echo of a wall seen before its end went into the blind wedge lies
a few cm short of the end), and BRAKE_SIDE_MARGIN_M off the others (a creep through a gap passes posts at
a few cm: a margin there stopped it)."""
_WEDGE_TAN = trig.sin(BRAKE_WEDGE_RAD) / trig.cos(BRAKE_WEDGE_RAD)
NEAR_SEEN_M = 1.2
NEAR_MEMORY_S = 10.0
"""The brake guard's memory: every echo seen within NEAR_SEEN_M of the robot's centre, for NEAR_MEMORY_S.
The sonar's 16 rays leave a wedge straight ahead in which a post or the end of a wall met end on gives
no echo until the body touches it; turning toward a wall end seen a few seconds before (a start box's
door jamb) drove a leader into it, and a follower on the trail meets the same wedge. The APF's and the
h-point filter's own memories (``leader.memory_s``, ``follower.memory_s``) are 1 s."""


def remember_near(near: np.ndarray, px: np.ndarray, py: np.ndarray, x: float, y: float, t_s: float) -> np.ndarray:
    """The brake guard's memory ``near`` with this scan's points (px, py) within NEAR_SEEN_M of the centre
    (x, y) added at time ``t_s``, and those older than NEAR_MEMORY_S dropped (``sonar.update_memory``)."""
    ex, ey = px - x, py - y
    close = ex * ex + ey * ey <= NEAR_SEEN_M * NEAR_SEEN_M
    return update_memory(near, px[close], py[close], t_s, NEAR_MEMORY_S)


def brake_guard(v_mps: float, x: float, y: float, theta_rad: float, mx: np.ndarray, my: np.ndarray,
                radius_m: float, decel_mps2: float) -> float:
    """The forward speed ``v_mps`` limited so that the body (centre (x, y), heading ``theta_rad``, radius
    ``radius_m``), driving straight on, can still brake at ``decel_mps2`` before it comes within the margin
    (BRAKE_MARGIN_M, or BRAKE_SIDE_MARGIN_M off the wedge ahead) of any point (mx, my): at most sqrt(2 a s),
    s the way left until the body's circle meets the point. A point the straight way passes by is not a
    limit; forward only (v >= 0); a rotation moves no part of a round body and is never limited."""
    if mx.size == 0 or v_mps <= 0.0:
        return v_mps
    c, sn = trig.cos(theta_rad), trig.sin(theta_rad)
    dx, dy = mx - x, my - y
    ahead, side = dx * c + dy * sn, dy * c - dx * sn
    wedge = np.abs(side) <= _WEDGE_TAN * ahead
    reach = radius_m + np.where(wedge, BRAKE_MARGIN_M, BRAKE_SIDE_MARGIN_M)
    sel = (ahead > 0.0) & (np.abs(side) < reach)
    if not sel.any():
        return v_mps
    r, q = reach[sel], side[sel]
    way = ahead[sel] - np.sqrt(r * r - q * q)  # straight on, until the circle meets it
    if way.min() >= v_mps * v_mps / (2.0 * decel_mps2):
        return v_mps
    return min(v_mps, math.sqrt(2.0 * decel_mps2 * max(0.0, float(way.min()))))
