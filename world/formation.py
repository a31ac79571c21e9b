"""Pure formation manager of the world: initial slots, scheduled and requested switches.

Assignment uses the Hungarian algorithm on squared slot distances (scipy), the ramp
duration follows docs/CONTROL.md section 3.3: T_sw = max(4 s, 1.875 max_i |o_b - o_a| / v_rel).
Among assignments of equal total squared distance (a column and a row of slots across it:
every assignment ties) the one with the smallest sum of fourth powers is taken, which keeps the
longest move, and so the ramp, short.
"""

from __future__ import annotations

import math

import numpy as np

from fleetmath.formations import current_offsets, slot_offsets
from schemas.config import Scenario, Squad
from schemas.messages import Formation, Slot

V_REL_MPS = 0.25
T_MIN_S = 4.0
QUINTIC_PEAK = 1.875
TIE_WEIGHT = 1e-3
"""Weight of sum |o_b - o_a|^4 [1/m^2] in the tie-break; a result that does not keep the
minimum sum of squares (to 1e-9 m^2) is not used."""


def preload() -> None:
    """Import the assignment solver now: the world process of a realtime run calls this before its clock
    starts, so its first formation switch does not pay scipy.optimize's import (about a second) inside a tick."""
    import scipy.optimize  # noqa: F401


def assign(cur: np.ndarray, tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum total squared distance assignment of the rows of ``cur`` to the rows of ``tgt``
    (n x 2 arrays [m]); ties are broken toward the smallest sum of fourth powers.

    Returns:
        (rows, cols) index arrays, rows in increasing order.
    """
    from scipy.optimize import linear_sum_assignment  # here: scipy.optimize takes 2 s to import, every fleet command
    # builds a parser that reaches this module, and only the world assigns slots

    dx = cur[:, None, 0] - tgt[None, :, 0]
    dy = cur[:, None, 1] - tgt[None, :, 1]
    d2 = dx * dx + dy * dy
    rows, cols = linear_sum_assignment(d2)
    best = math.fsum(d2[rows, cols].tolist())  # exactly rounded, whatever the order (docs/NUMERICS.md)
    r2, c2 = linear_sum_assignment(d2 + TIE_WEIGHT * d2 * d2)
    if math.fsum(d2[r2, c2].tolist()) <= best + 1e-9:
        return r2, c2
    return rows, cols


def initial_formation(scn: Scenario, t_ns: int = 0, squad: Squad | None = None) -> Formation:
    """Formation at the start of ``squad`` (default: the first, or only, one): its follower order
    gives slot order, no ramp."""
    sq = squad if squad is not None else scn.squad_list[0]
    offs = slot_offsets(sq.formation, 1 + len(sq.followers), sq.spacing_m)
    slots = tuple(
        Slot(robot_id=rid, forward_m=o[0], left_m=o[1], from_forward_m=o[0], from_left_m=o[1])
        for rid, o in zip(sq.followers, offs, strict=True)
    )
    return Formation(
        tick=0, t_ns=t_ns, name=sq.formation, leader_id=sq.leader, slots=slots, spacing_m=sq.spacing_m
    )


def _ramp_s(cur: np.ndarray, tgt: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> float:
    dist = max((math.dist(cur[r], tgt[c]) for r, c in zip(rows, cols, strict=True)), default=0.0)
    return max(T_MIN_S, QUINTIC_PEAK * dist / V_REL_MPS) if dist > 0 else 0.0


def reform(f: Formation, leader_id: str, members: dict[str, tuple[float, float]], names: tuple[str, ...],
           tick: int, t_ns: int, mission_waypoint: int) -> Formation:
    """The formation over the robots left after a loss (or a robot back), under ``leader_id``.

    Args:
        f: the formation in force.
        leader_id: the leader from now on.
        members: each follower from now on -> where it is in the new leader's frame
            (forward_m, left_m) [m]: the slots ramp from there.
        names: formations to try in order (the first that takes ``len(members) + 1`` robots).
        tick: tick of the change.
        t_ns: sim time of the change [ns].
        mission_waypoint: the mission's next waypoint index, handed to a successor.

    Raises:
        ValueError: no formation of ``names`` takes that many robots.
    """
    n = len(members) + 1
    for name in names:
        try:
            new = slot_offsets(name, n, f.spacing_m)
        except ValueError:
            continue
        ids = sorted(members)
        cur = np.array([members[i] for i in ids]).reshape(-1, 2)
        tgt = np.array(new).reshape(-1, 2)
        rows, cols = assign(cur, tgt) if ids else (np.zeros(0, int), np.zeros(0, int))
        slots = tuple(
            Slot(robot_id=ids[r], forward_m=float(tgt[c][0]), left_m=float(tgt[c][1]),
                 from_forward_m=float(cur[r][0]), from_left_m=float(cur[r][1]))
            for r, c in sorted(zip(rows.tolist(), cols.tolist(), strict=True))
        )
        return Formation(tick=tick, t_ns=t_ns, name=name, leader_id=leader_id, slots=slots,
                         ramp_s=_ramp_s(cur, tgt, rows, cols), spacing_m=f.spacing_m,
                         mission_waypoint=mission_waypoint)
    raise ValueError(f"no formation of {', '.join(names)} takes {n} robots")


def switch(f: Formation, name: str, n_robots: int, tick: int, t_ns: int) -> Formation:
    """A new formation ``name`` starting at ``t_ns``: Hungarian assignment plus a synchronised ramp.

    Raises:
        ValueError: the formation does not take ``n_robots`` robots.
    """
    new = slot_offsets(name, n_robots, f.spacing_m)
    now = current_offsets(f, t_ns)
    ids = [sl.robot_id for sl in f.slots]
    cur = np.array([now[i] for i in ids]).reshape(-1, 2)
    tgt = np.array(new).reshape(-1, 2)
    rows, cols = assign(cur, tgt)
    ramp = _ramp_s(cur, tgt, rows, cols)
    slots = tuple(
        Slot(
            robot_id=ids[r],
            forward_m=float(tgt[c][0]),
            left_m=float(tgt[c][1]),
            from_forward_m=float(cur[r][0]),
            from_left_m=float(cur[r][1]),
        )
        for r, c in sorted(zip(rows, cols, strict=True))
    )
    return Formation(
        tick=tick, t_ns=t_ns, name=name, leader_id=f.leader_id, slots=slots, ramp_s=ramp, spacing_m=f.spacing_m,
        mission_waypoint=f.mission_waypoint
    )
