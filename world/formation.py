"""Pure formation manager of the world: initial slots, scheduled and requested switches.

Assignment uses the Hungarian algorithm on squared slot distances (scipy), the ramp
duration follows CONTROL.md section 3.3: T_sw = max(4 s, 1.875 max_i |o_b - o_a| / v_rel).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from agents.formations import current_offsets, slot_offsets
from schemas.config import Scenario
from schemas.messages import Formation, Slot

V_REL_MPS = 0.25
T_MIN_S = 4.0
QUINTIC_PEAK = 1.875


def initial_formation(scn: Scenario, t_ns: int = 0) -> Formation:
    """Formation at the start: scenario order gives slot order, no ramp."""
    offs = slot_offsets(scn.formation, len(scn.robots), scn.spacing_m)
    slots = tuple(
        Slot(robot_id=rid, forward_m=o[0], left_m=o[1], from_forward_m=o[0], from_left_m=o[1])
        for rid, o in zip(scn.follower_ids, offs, strict=True)
    )
    return Formation(
        tick=0, t_ns=t_ns, name=scn.formation, leader_id=scn.leader_id, slots=slots, spacing_m=scn.spacing_m
    )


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
    cost = ((cur[:, None, :] - tgt[None, :, :]) ** 2).sum(axis=2)
    rows, cols = linear_sum_assignment(cost)
    dist = max((math.dist(cur[r], tgt[c]) for r, c in zip(rows, cols, strict=True)), default=0.0)
    ramp = max(T_MIN_S, QUINTIC_PEAK * dist / V_REL_MPS) if dist > 0 else 0.0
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
        tick=tick, t_ns=t_ns, name=name, leader_id=f.leader_id, slots=slots, ramp_s=ramp, spacing_m=f.spacing_m
    )
