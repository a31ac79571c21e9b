"""Pioneer 3-DX sonar ring: 16 single-ray transducers, as MobileSim models them.

Layout from PIONEER.md section 5 (x forward, y left, heading CCW). Each reading is one ray from
the transducer position along its axis, measured from the transducer, clipped to
[min_range_m, max_range_m]; no echo reads exactly max_range_m (PIONEER.md section 3 "Sonar").
Optional Gaussian noise comes from a generator keyed by (seed, robot, tick).
"""

from __future__ import annotations

import math

import numpy as np

from fleetmath import trig
from schemas.config import SonarParams
from schemas.pioneer import P3DX_SONAR
from world.geometry import ObstacleSet, ray_cast_xy

__all__ = ["N_SONAR", "P3DX_SONAR", "cast_sonar", "finish_ranges", "gaussian_noise", "noise_rng", "sonar_ranges"]



def _ro(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only and return it."""
    a.setflags(write=False)
    return a


N_SONAR = len(P3DX_SONAR)
_SX = _ro(np.array([s[0] for s in P3DX_SONAR]))
_SY = _ro(np.array([s[1] for s in P3DX_SONAR]))
_SA = _ro(np.array([s[2] for s in P3DX_SONAR]))
_CA = _ro(np.array([trig.cos(s[2]) for s in P3DX_SONAR]))
_SNA = _ro(np.array([trig.sin(s[2]) for s in P3DX_SONAR]))
"""Transducer axis directions in the robot frame (scalar ``math``: the numeric contract)."""


def noise_rng(seed: int, robot_index: int, tick: int) -> np.random.Generator:
    """The sonar noise generator of one robot on one tick, independent of call order.

    Args:
        seed: scenario seed (>= 0).
        robot_index: index of the robot in scenario order (>= 0).
        tick: lockstep tick (>= 0).

    Returns:
        ``np.random.default_rng([seed, robot_index, tick])``.
    """
    return np.random.default_rng([seed, robot_index, tick])


def gaussian_noise(rng: np.random.Generator, std_m: float, n: int = N_SONAR) -> np.ndarray:
    """``n`` normal deviates of standard deviation ``std_m`` [m], the same bits on every machine.

    Box-Muller on ``rng.random`` uniforms (exact: 53 random bits each), with ``fleetmath.trig``'s
    log, sin and cos. ``Generator.normal`` is not used: its ziggurat calls the platform libm's
    exp and log1p on the rare slow path (docs/NUMERICS.md).

    Args:
        rng: the generator of one robot and tick (:func:`noise_rng`).
        std_m: standard deviation [m] (>= 0).
        n: how many deviates.

    Returns:
        (n,) deviates [m].
    """
    u = rng.random(2 * ((n + 1) // 2)).tolist()
    out: list[float] = []
    for u1, u2 in zip(u[0::2], u[1::2], strict=True):
        r = std_m * math.sqrt(-2.0 * trig.log(1.0 - u1))  # 1 - u1 in (0, 1]: log is finite
        s, c = trig.sincos(2.0 * math.pi * u2)
        out += (r * c, r * s)
    return np.array(out[:n])


def cast_sonar(
    poses: np.ndarray,
    obstacles: ObstacleSet,
    bodies: np.ndarray,
    robot_radius_m: float,
    own: np.ndarray,
    max_range_m: float,
) -> np.ndarray:
    """Raw single-ray distances of the 16 transducers of N robots, in one vectorised cast.

    Args:
        poses: (N, 3) robot poses (x [m], y [m], theta [rad]).
        obstacles: static obstacles.
        bodies: (M, 2) centres of robot bodies that reflect [m].
        robot_radius_m: body radius of every robot [m].
        own: (N,) index into ``bodies`` of each robot's own body (ignored), -1 for none.
        max_range_m: farthest echo [m].

    Returns:
        (N, 16) distances from each transducer [m]; inf when there is no echo.
    """
    x, y = poses[:, 0:1], poses[:, 1:2]
    # Rotate the layout element by element (no BLAS product: docs/NUMERICS.md); cos and sin of
    # each heading are scalar math calls.
    c = np.array([[trig.cos(t)] for t in poses[:, 2].tolist()]).reshape(-1, 1)
    s = np.array([[trig.sin(t)] for t in poses[:, 2].tolist()]).reshape(-1, 1)
    ox = (x + (c * _SX - s * _SY)).reshape(-1, 1)
    oy = (y + (s * _SX + c * _SY)).reshape(-1, 1)
    dx = (c * _CA - s * _SNA).reshape(-1, 1)
    dy = (s * _CA + c * _SNA).reshape(-1, 1)
    circles = mask = None
    if len(bodies):
        circles = np.empty((len(bodies), 3))
        circles[:, 0:2] = bodies
        circles[:, 2] = robot_radius_m
        mask = np.repeat(own, N_SONAR)[:, None] != np.arange(len(bodies))
    dist = ray_cast_xy(ox, oy, dx, dy, max_range_m, obstacles, circles, mask)
    return dist.reshape(len(poses), N_SONAR)


def finish_ranges(raw: np.ndarray, params: SonarParams, noise: np.ndarray | None) -> np.ndarray:
    """Turn raw distances into readings: noise on echoes, clipping, max range on no echo.

    Args:
        raw: (..., 16) distances from :func:`cast_sonar` [m], inf for no echo.
        params: sonar model.
        noise: noise of the same shape to add to the echoes [m], or None.

    Returns:
        Ranges [m] in [min_range_m, max_range_m], same shape as ``raw``.
    """
    echo = np.isfinite(raw)
    r = np.where(echo, raw if noise is None else raw + noise, params.max_range_m)
    return np.clip(r, params.min_range_m, params.max_range_m)


def sonar_ranges(
    x: float,
    y: float,
    theta: float,
    obstacles: ObstacleSet,
    others: np.ndarray,
    robot_radius_m: float,
    params: SonarParams,
    rng: np.random.Generator | None = None,
) -> tuple[float, ...]:
    """The 16 sonar readings of one robot.

    Args:
        x: robot x [m].
        y: robot y [m].
        theta: robot heading [rad].
        obstacles: static obstacles.
        others: (M, 2) centres of the other robots [m] (bodies of radius ``robot_radius_m``).
        robot_radius_m: body radius [m].
        params: sonar model (ranges, noise).
        rng: noise generator (see :func:`noise_rng`), or None; when used it draws 16 normals,
            one per transducer, so a transducer's noise does not depend on the others' echoes.

    Returns:
        16 ranges [m], indexed by transducer id.
    """
    bodies = np.asarray(others, dtype=np.float64).reshape(-1, 2)
    poses = np.array([[x, y, theta]], dtype=np.float64)
    raw = cast_sonar(poses, obstacles, bodies, robot_radius_m, np.array([-1]), params.max_range_m)
    noise = None
    if params.noise_std_m > 0.0 and rng is not None:
        noise = gaussian_noise(rng, params.noise_std_m)
    return tuple(finish_ranges(raw[0], params, noise).tolist())
