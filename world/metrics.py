"""Pure run metrics: slot errors, success and formation RMS, from ground-truth poses."""

from __future__ import annotations

import math

import msgspec

from fleetmath import formations, trig


def slot_point(xl: float, yl: float, thl: float, fwd_m: float, left_m: float) -> tuple[float, float]:
    """World position of a leader-frame slot offset (forward, left) [m]."""
    c, s = trig.cos(thl), trig.sin(thl)
    return xl + c * fwd_m - s * left_m, yl + s * fwd_m + c * left_m


def slot_error_m(
    follower: tuple[float, float, float], leader: tuple[float, float, float], slot: tuple[float, float], offset_m: float
) -> float:
    """Distance [m] between a follower's h-point (``offset_m`` ahead of its axle) and its slot
    (the follower's own measure, ``fleetmath.formations.slot_error_m``)."""
    return formations.slot_error_m(follower, leader, slot[0], slot[1], offset_m)


class RunMetrics(msgspec.Struct, frozen=True, kw_only=True):
    """Accumulated metrics of a run (updated once per tick by ``update``)."""

    ticks: int = 0
    settled_ticks: int = 0
    sq_err_window: tuple[float, ...] = ()
    sq_err_total: float = 0.0
    """Sum over every tick with followers of the mean squared slot error [m^2]."""
    err_ticks: int = 0
    """Ticks that had followers (the whole-run RMS divides by this)."""
    final_slot_errors_m: tuple[float, ...] = ()
    goal_distance_m: float = -1.0


def update(
    m: RunMetrics, slot_errors: tuple[float, ...], goal_distance_m: float, goal_tol_m: float, slot_tol_m: float,
    window_ticks: int, goal_open: bool = True,
) -> RunMetrics:
    """Metrics after one more tick.

    Args:
        m: metrics so far.
        slot_errors: every follower's slot error this tick [m].
        goal_distance_m: leader centre to goal [m].
        goal_tol_m: goal tolerance [m].
        slot_tol_m: slot tolerance [m].
        window_ticks: ticks in the formation RMS window (last 10 s of sim time).
        goal_open: whether the goal counts yet (false until every waypoint has been passed).
    """
    done = goal_open and goal_distance_m <= goal_tol_m and all(e <= slot_tol_m for e in slot_errors)
    sq = sum(e * e for e in slot_errors) / len(slot_errors) if slot_errors else 0.0
    window = (*m.sq_err_window, sq)[-window_ticks:]
    return RunMetrics(
        ticks=m.ticks + 1,
        settled_ticks=m.settled_ticks + 1 if done else 0,
        sq_err_window=window,
        sq_err_total=m.sq_err_total + sq,
        err_ticks=m.err_ticks + (1 if slot_errors else 0),
        final_slot_errors_m=slot_errors,
        goal_distance_m=goal_distance_m,
    )


def formation_rms_m(m: RunMetrics) -> float:
    """RMS slot error [m] over the window (all followers, all ticks of the window)."""
    if not m.sq_err_window:
        return 0.0
    return math.sqrt(math.fsum(m.sq_err_window) / len(m.sq_err_window))


def formation_rms_run_m(m: RunMetrics) -> float:
    """RMS slot error [m] over the whole run (all followers, every tick; 0 without followers)."""
    return math.sqrt(m.sq_err_total / m.err_ticks) if m.err_ticks else 0.0
