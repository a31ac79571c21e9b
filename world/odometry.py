"""Odometry that errs: what a simulated robot believes its pose is, beside where it truly is.

A real Pioneer knows its pose only by integrating its wheel encoders from where it started, and
MobileSim models that with a proportional error on each axis of the integrated motion (its
``--odom-error-mode``: none, random_init, random_each_update, constant). This module is that model,
pure: per tick, the robot's true motion over the tick (from ``world.sim``'s two states) is
expressed in the robot's own frame at the tick's start (forward, sideways, turn), each part is
scaled by ``1 + error`` and the result is integrated from the believed pose in the believed frame.
So a forward error makes every distance too long or too short, a turn error bends straight legs
into arcs after each turn, and the believed pose drifts away from the truth without bound, as an
encoder's does.

Errors per mode (``schemas.config.OdometryModel``; E is an axis' bound):

* ``constant``: every error is +E.
* ``random_init``: each error is drawn once per robot, uniformly in [-E, E].
* ``random_each_update``: drawn anew every tick, uniformly in [-E, E] (zero mean: the drift grows
  like a random walk, not linearly).

The draws come from ``numpy.random.default_rng([seed, robot index, tick, stream])``'s ``random``
(53 exact random bits), so they are the same bits on every machine and independent of call order;
``stream`` keeps them apart from the sonar noise. The sines and cosines are ``fleetmath.trig``'s.
A robot whose model is ``none`` has no odometry state: its believed pose is its true pose, bit for bit.
"""

from __future__ import annotations

import msgspec
import numpy as np

from fleetmath import trig
from schemas.config import OdometryModel, Scenario
from world.geometry import wrap_angle
from world.sim import RobotState

INIT_STREAM = 0x0D0
"""Seed word of the draws made once at the start (random_init)."""
UPDATE_STREAM = 0x0D1
"""Seed word of the draws made each tick (random_each_update)."""


class Odometry(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's odometry: its believed pose and velocities, and the errors in force."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float = 0.0
    w_radps: float = 0.0
    ex: float = 0.0
    """Forward error in force (proportion)."""
    ey: float = 0.0
    """Sideways error in force (proportion)."""
    eth: float = 0.0
    """Turn error in force (proportion)."""


def _draw(model: OdometryModel, words: list[int]) -> tuple[float, float, float]:
    """Errors drawn uniformly within the model's bounds."""
    u = np.random.default_rng(words).random(3).tolist()
    return (model.x_error * (2.0 * u[0] - 1.0), model.y_error * (2.0 * u[1] - 1.0),
            model.theta_error * (2.0 * u[2] - 1.0))


def initial(scn: Scenario, robots: tuple[RobotState, ...], seed: int) -> tuple[Odometry | None, ...]:
    """Each robot's odometry at the start (None: perfect odometry), at its true start pose."""
    out: list[Odometry | None] = []
    for i, r in enumerate(robots):
        model = scn.odometry_of(i)
        if model.mode == "none":
            out.append(None)
            continue
        if model.mode == "constant":
            ex, ey, eth = model.x_error, model.y_error, model.theta_error
        elif model.mode == "random_init":
            ex, ey, eth = _draw(model, [seed, i, INIT_STREAM])
        else:
            ex = ey = eth = 0.0  # drawn at every update
        out.append(Odometry(x_m=r.x_m, y_m=r.y_m, theta_rad=r.theta_rad, ex=ex, ey=ey, eth=eth))
    return tuple(out)


def step(odo: Odometry, before: RobotState, after: RobotState, model: OdometryModel, dt_s: float,
         seed: int, index: int, tick: int) -> Odometry:
    """The odometry after one tick in which the robot truly went from ``before`` to ``after``.

    Args:
        odo: the odometry before the tick.
        before, after: the robot's true state at the tick's start and end (the turn is the change
            of true heading between them, so a blocked or stalled robot's odometry turns as it did).
        model: the robot's error model (not ``none``).
        dt_s: the tick [s].
        seed, index, tick: the run's seed, the robot's index, the tick stepped from (the draws).
    """
    ex, ey, eth = odo.ex, odo.ey, odo.eth
    if model.mode == "random_each_update":
        ex, ey, eth = _draw(model, [seed, index, tick, UPDATE_STREAM])
    c, s = trig.cos(before.theta_rad), trig.sin(before.theta_rad)
    dx, dy = after.x_m - before.x_m, after.y_m - before.y_m
    fwd = (c * dx + s * dy) * (1.0 + ex)
    side = (-s * dx + c * dy) * (1.0 + ey)
    turn = wrap_angle(after.theta_rad - before.theta_rad) * (1.0 + eth)
    bc, bs = trig.cos(odo.theta_rad), trig.sin(odo.theta_rad)
    return Odometry(
        x_m=odo.x_m + bc * fwd - bs * side, y_m=odo.y_m + bs * fwd + bc * side,
        theta_rad=wrap_angle(odo.theta_rad + turn),
        v_mps=after.v_mps * (1.0 + ex), w_radps=after.w_radps * (1.0 + eth), ex=ex, ey=ey, eth=eth,
    )


def step_all(odos: tuple[Odometry | None, ...], before: tuple[RobotState, ...], after: tuple[RobotState, ...],
             scn: Scenario, seed: int, tick: int) -> tuple[Odometry | None, ...]:
    """Every robot's odometry after the tick from ``tick`` (None stays None)."""
    return tuple(
        None if o is None else step(o, b, a, scn.odometry_of(i), scn.dt_s, seed, i, tick)
        for i, (o, b, a) in enumerate(zip(odos, before, after, strict=True))
    )


def believed(odo: Odometry | None, r: RobotState) -> tuple[float, float, float, float, float]:
    """(x, y, theta, v, w) the robot believes: its odometry's, or the truth when it has none."""
    if odo is None:
        return r.x_m, r.y_m, r.theta_rad, r.v_mps, r.w_radps
    return odo.x_m, odo.y_m, odo.theta_rad, odo.v_mps, odo.w_radps
