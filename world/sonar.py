"""Pioneer 3-DX sonar ring: 16 single-ray transducers, as MobileSim models them.

Layout from PIONEER.md section 5 (x forward, y left, heading CCW). Each reading is one ray from
the transducer position along its axis, measured from the transducer, clipped to
[min_range_m, max_range_m]; no echo reads exactly max_range_m (PIONEER.md section 3 "Sonar").
Optional Gaussian noise comes from a generator keyed by (seed, robot, tick).
"""

from __future__ import annotations

import numpy as np

from schemas.config import SonarParams
from schemas.pioneer import P3DX_SONAR
from world.geometry import ObstacleSet, ray_cast_xy

__all__ = ["N_SONAR", "P3DX_SONAR", "cast_sonar", "finish_ranges", "noise_rng", "sonar_ranges"]



def _ro(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only and return it."""
    a.setflags(write=False)
    return a


N_SONAR = len(P3DX_SONAR)
_SX = _ro(np.array([s[0] for s in P3DX_SONAR]))
_SY = _ro(np.array([s[1] for s in P3DX_SONAR]))
_SA = _ro(np.array([s[2] for s in P3DX_SONAR]))
_ROT = _ro(np.block([[_SX, _SY, np.cos(_SA), np.sin(_SA)], [-_SY, _SX, -np.sin(_SA), np.cos(_SA)]]))
"""(cos th, sin th) @ _ROT = rotated transducer offsets x, y and axis directions x, y (4 x 16)."""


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
    x, y, th = poses[:, 0:1], poses[:, 1:2], poses[:, 2:3]
    a = np.concatenate((np.cos(th), np.sin(th)), axis=1) @ _ROT  # (N, 64): rotated layout
    ox = (x + a[:, :N_SONAR]).reshape(-1, 1)
    oy = (y + a[:, N_SONAR : 2 * N_SONAR]).reshape(-1, 1)
    dx = a[:, 2 * N_SONAR : 3 * N_SONAR].reshape(-1, 1)
    dy = a[:, 3 * N_SONAR :].reshape(-1, 1)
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
        noise = rng.normal(0.0, params.noise_std_m, N_SONAR)
    return tuple(finish_ranges(raw[0], params, noise).tolist())
