"""Leader stall recovery: a pure re-implementation of ARIA's ArActionStallRecover (docs/PIONEER.md 6).

Highest-priority leader behaviour (docs/CONTROL.md 4.9): it handles wheel stall, not APF minima.
On a stall it runs the next manoeuvre of a fixed sequence for up to 50 cycles (5 s): back up
or drive forward at 0.15 m/s and/or turn 45 deg. This is the only time the leader backs up.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from agents.geometry import wrap

SEQUENCE: tuple[tuple[int, int], ...] = (
    (-1, 2), (1, 2), (-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1),
)  # fmt: skip
"""(translation: -1 back, +1 forward, 0 none; rotation: 2 auto side, +1 left, -1 right, 0 none)."""

CYCLES = 50
SPEED_MPS = 0.15
TURN_RAD = math.radians(45.0)
OBSTACLE_M = 0.225
HARD_M = 0.03
"""Whatever the cycle, the translation stops when a remembered echo (``near``) in the direction of travel
is within this of the hull: the first half of a manoeuvre drives blind in ARIA, not here."""
REFIRE_S = 5.0
HEADING_TOL_RAD = math.radians(3.0)
TURN_GAIN_PS = 2.0


class Recovery(msgspec.Struct, frozen=True, kw_only=True):
    """A running (or finished, count = 0) manoeuvre.

    Attributes:
        index: entry of SEQUENCE (-1 before the first stall).
        count: cycles left, this one included (0 = inactive).
        fired_s: time of the last active cycle [s] (ARIA's myLastFired, set on every cycle of a
            running manoeuvre): a stall within REFIRE_S of it takes the next entry.
        move: translation part: -1 back, +1 forward, 0 none.
        turning: the manoeuvre has a rotation part; target_rad: its heading target [rad].
    """

    index: int = -1
    count: int = 0
    fired_s: float = -1e9
    move: int = 0
    turning: bool = False
    target_rad: float = 0.0


def _closest(rel: np.ndarray, dist: np.ndarray, lo: float, hi: float, inside: bool = True) -> float:
    """Closest distance [m] among points with bearing in [lo, hi] (or outside it), -1 if none."""
    sel = (rel >= lo) & (rel <= hi)
    if not inside:
        sel = ~sel
    return float(dist[sel].min()) if sel.any() else -1.0


def start(rec: Recovery, t_s: float, theta_rad: float, rel: np.ndarray, dist: np.ndarray) -> Recovery:
    """Start the next manoeuvre (next entry if the last one was active <= 5 s ago, else entry 0).

    TURN picks the side as ARIA does: right if there is no reading in -120..-60 deg, left if
    none in 60..120 deg, else toward the side whose closest reading is farther.

    Args:
        rel, dist: bearings [rad, robot frame] and centre distances [m] of the current sonar points.
    """
    index = (rec.index + 1) % len(SEQUENCE) if t_s - rec.fired_s <= REFIRE_S + 1e-9 else 0
    move, rot = SEQUENCE[index]
    if rot == 2:
        right = _closest(rel, dist, -2.0 * math.pi / 3.0, -math.pi / 3.0)
        left = _closest(rel, dist, math.pi / 3.0, 2.0 * math.pi / 3.0)
        rot = -1 if right < 0.0 else 1 if left < 0.0 else (1 if right < left else -1)
    return Recovery(index=index, count=CYCLES, fired_s=t_s, move=move, turning=rot != 0,
                    target_rad=wrap(theta_rad + rot * TURN_RAD))  # fmt: skip


def step(
    rec: Recovery,
    t_s: float,
    theta_rad: float,
    rel: np.ndarray,
    dist: np.ndarray,
    radius_m: float,
    w_max_radps: float,
    near: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[Recovery, float, float]:
    """One cycle of a running manoeuvre (ARIA's doit()). Returns (new recovery, v [m/s], w [rad/s]).

    Both parts are decided afresh every cycle: the translation stops, in the second half of
    the cycles, while the closest reading in the direction of travel (front -120..120 deg when
    going forward, the rear sector when backing) is 0-225 mm beyond the hull; the rotation
    stops within 3 deg of the target. The manoeuvre ends when the cycles run out or neither
    part is active. ``near``: (bearings, distances) of the leader's remembered echoes (its sonar
    memory), checked on every cycle against HARD_M.
    """
    if rec.count <= 0:
        return msgspec.structs.replace(rec, count=0), 0.0, 0.0
    count = rec.count - 1  # cycles left after this one
    trans = rec.move
    if trans != 0 and count < CYCLES // 2:
        front = math.radians(120.0)
        d = _closest(rel, dist, -front, front, inside=trans > 0)
        if 0.0 < d - radius_m < OBSTACLE_M:
            trans = 0
    if trans != 0 and near is not None:
        front = math.radians(120.0)
        d = _closest(near[0], near[1], -front, front, inside=trans > 0)
        if 0.0 <= d < radius_m + HARD_M:
            trans = 0
    err = wrap(rec.target_rad - theta_rad)
    rot = rec.turning and abs(err) >= HEADING_TOL_RAD
    if trans == 0 and not rot:
        return msgspec.structs.replace(rec, count=0), 0.0, 0.0
    w = min(max(TURN_GAIN_PS * err, -w_max_radps), w_max_radps) if rot else 0.0
    return msgspec.structs.replace(rec, count=count, fired_s=t_s), trans * SPEED_MPS, w
