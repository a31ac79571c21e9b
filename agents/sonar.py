"""Sonar geometry for the agents: P3-DX transducer table, beam-axis points and a world-frame memory.

docs/PIONEER.md section 5 / docs/CONTROL.md 4.4. A return r in [min_range, max_range) of transducer i gives
the point O_i = P + R(phi) (s_i + r u(alpha_i)) on the beam axis (ARIA ArSensorReading). The
memory keeps the points of the last ``memory_s`` seconds in the world frame, so that they do not
rotate with the robot.
"""

from __future__ import annotations

import numpy as np

from agents.geometry import EMPTY, frozen_array
from fleetmath import trig
from schemas.messages import Pose, SonarScan
from schemas.pioneer import P3DX_SONAR

ROBOT_MASK_MARGIN_M = 0.15
"""Sonar points closer than R + this to another robot's broadcast centre are that robot's body."""

SONAR_POSES = P3DX_SONAR
"""P3-DX transducers in the robot frame: (x forward [m], y left [m], axis [rad]), ids 0..15."""

ALL_SONAR_IDS: tuple[int, ...] = tuple(range(16))

_TABLE = tuple((x, y, trig.cos(a), trig.sin(a)) for x, y, a in SONAR_POSES)

EMPTY_MEMORY = frozen_array(np.zeros((3, 0)))
"""An empty sonar memory: rows x [m], y [m], t [s]."""


def beam_points(
    own: Pose,
    scan: SonarScan,
    ids: tuple[int, ...],
    min_range_m: float,
    max_range_m: float,
    others: tuple[Pose, ...] = (),
    radius_m: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """World-frame beam-axis points of the valid returns of transducers ``ids``.

    A return is valid when min_range_m <= r < max_range_m (the no-echo value, max range, is
    dropped); ``max_range_m`` is capped by the scan's own no-echo value. Points on another
    robot's body (closer than radius_m + ROBOT_MASK_MARGIN_M to one of ``others``) are dropped:
    robots enter the shell and the filter through their broadcast poses (docs/CONTROL.md 6).

    Returns:
        (x [m], y [m]) arrays of the points, in id order.
    """
    ranges = scan.ranges_m
    n = len(ranges)
    r_max = min(max_range_m, scan.max_range_m)
    c, s = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    xs, ys = [], []
    for i in ids:
        if i < n and min_range_m <= ranges[i] < r_max:
            sx, sy, ca, sa = _TABLE[i]
            bx, by = sx + ranges[i] * ca, sy + ranges[i] * sa
            xs.append(own.x_m + c * bx - s * by)
            ys.append(own.y_m + s * bx + c * by)
    if xs and others:
        xs, ys = _unmasked(xs, ys, others, (radius_m + ROBOT_MASK_MARGIN_M) * (radius_m + ROBOT_MASK_MARGIN_M))
    if not xs:
        return EMPTY, EMPTY
    return np.array(xs), np.array(ys)


def off_robots(px: np.ndarray, py: np.ndarray, robots: tuple[Pose, ...], radius_m: float) -> tuple[np.ndarray, ...]:
    """The points (px, py) that are not on one of ``robots``' bodies (as ``beam_points`` masks them)."""
    if not robots or px.size == 0:
        return px, py
    reach = radius_m + ROBOT_MASK_MARGIN_M
    xs, ys = _unmasked(px.tolist(), py.tolist(), robots, reach * reach)
    return np.array(xs, dtype=float), np.array(ys, dtype=float)


def _unmasked(xs: list[float], ys: list[float], others: tuple[Pose, ...], r2: float) -> tuple[list[float], list[float]]:
    """The points farther than sqrt(r2) [m] from every robot centre in ``others``."""
    centres = [(k.x_m, k.y_m) for k in others]
    kx_out, ky_out = [], []
    for wx, wy in zip(xs, ys, strict=True):
        for kx, ky in centres:
            if (wx - kx) * (wx - kx) + (wy - ky) * (wy - ky) <= r2:
                break
        else:
            kx_out.append(wx)
            ky_out.append(wy)
    return kx_out, ky_out


def update_memory(memory: np.ndarray, new_x: np.ndarray, new_y: np.ndarray, t_s: float, memory_s: float) -> np.ndarray:
    """New memory: the points younger than memory_s [s] at time t_s [s], plus the new points.

    Args:
        memory: (3, n) array, rows x [m], y [m], time [s] (not modified).
        new_x, new_y: the points of this scan [m].

    Returns:
        A fresh read-only (3, m) array (or ``memory`` itself when nothing changes). The current
        scan is always kept, also with memory_s = 0.
    """
    # Times are appended in order, so the points to keep are a suffix: t - t_i < memory_s.
    start = int(memory[2].searchsorted(t_s - memory_s + 1e-9, side="right"))
    k = new_x.size
    if k == 0 and start == 0:
        return memory
    m = memory.shape[1] - start
    out = np.empty((3, m + k))
    out[:, :m] = memory[:, start:]
    out[0, m:] = new_x
    out[1, m:] = new_y
    out[2, m:] = t_s
    out.setflags(write=False)
    return out
