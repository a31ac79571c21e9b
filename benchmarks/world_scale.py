"""The world simulation alone at scale: ``world_step`` + ``sense`` for 10, 100 and 1,000 robots.

No agents and no bus: a deterministic in-process policy (seeded wander, turn away when the front
sonars see something close) drives every robot. The field keeps the density of the issue's
1,000-robot case (1,000 robots and 2,000 posts of 0.05 m in 100 m x 100 m, i.e. one robot per
10 m^2 and two posts per robot), walled by four boundary segments, so 10 robots get a 10 m field
and 100 robots a 31.6 m one. Every scale runs ``--ticks`` timed ticks at the scenario's 10 Hz
after ``--warmup`` untimed ones (the 0.3 s actuation delay and the 0.3 m/s^2 ramp: robots at rest
are cheap to step).

Prints JSON: per robot count, ms per tick of ``world_step`` and of ``sense`` (median and mean
over the ticks, wall clock), the real-time factor (dt / (step + sense)), the same per tick in
process CPU time (``tick_cpu_ms_median``: less disturbed on a shared, loaded machine), the
fastest tick (``*_min``, the least disturbed one), and a
digest of every sensed range and final pose (to compare runs of two code versions: same digest = same numbers).
Usage: python benchmarks/world_scale.py [--robots 10,100,1000] [--ticks 20] [--warmup 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas.config import Goal, Obstacles, RobotSpec, Scenario
from schemas.messages import Circle, Segment
from world.sim import WorldState, initial_state, obstacles_of, sense, world_step

AREA_PER_ROBOT_M2 = 10.0
POSTS_PER_ROBOT = 2
POST_R_M = 0.05


def _layout(n: int, seed: int) -> tuple[float, list[tuple[float, float, float]], list[tuple[float, float]]]:
    """Field side [m], robot start poses (x, y, theta_deg) and post centres, non-overlapping."""
    side = math.sqrt(AREA_PER_ROBOT_M2 * n)
    rng = np.random.default_rng(seed)
    taken: dict[tuple[int, int], list[tuple[float, float, float]]] = {}

    def free(x: float, y: float, r: float) -> bool:
        cx, cy = int(x), int(y)
        for i in range(cx - 1, cx + 2):
            for j in range(cy - 1, cy + 2):
                for ox, oy, orad in taken.get((i, j), ()):
                    if (x - ox) * (x - ox) + (y - oy) * (y - oy) < (r + orad + 0.05) * (r + orad + 0.05):
                        return False
        return True

    def place(r: float) -> tuple[float, float]:
        while True:
            x, y = (float(v) for v in rng.uniform(0.6, side - 0.6, 2))
            if free(x, y, r):
                taken.setdefault((int(x), int(y)), []).append((x, y, r))
                return x, y

    robots = [(*place(0.25), float(rng.uniform(-180.0, 180.0))) for _ in range(n)]
    posts = [place(POST_R_M) for _ in range(POSTS_PER_ROBOT * n)]
    return side, robots, posts


def scenario(n: int, seed: int) -> Scenario:
    """The benchmark world of ``n`` robots."""
    side, robots, posts = _layout(n, seed)
    walls = [(0.0, 0.0, side, 0.0), (side, 0.0, side, side), (side, side, 0.0, side), (0.0, side, 0.0, 0.0)]
    return Scenario(
        name=f"world_scale_{n}",
        robots=tuple(
            RobotSpec(id=f"r{i}", role="leader" if i == 0 else "follower", x_m=x, y_m=y, theta_deg=t)
            for i, (x, y, t) in enumerate(robots)
        ),
        goal=Goal(x_m=side / 2, y_m=side / 2),
        seed=seed,
        obstacles=Obstacles(
            circles=tuple(Circle(x_m=x, y_m=y, r_m=POST_R_M) for x, y in posts),
            segments=tuple(Segment(x1_m=a, y1_m=b, x2_m=c, y2_m=d) for a, b, c, d in walls),
        ),
    )


def policy(state: WorldState, ranges: tuple[tuple[float, ...], ...], seed: int) -> dict[str, tuple[float, float]]:
    """Seeded wander: cruise with a random turn; stop and turn away when a front sonar reads < 0.7 m."""
    rng = np.random.default_rng([seed, state.tick])
    turns = rng.uniform(-0.5, 0.5, len(state.robots)).tolist()
    out: dict[str, tuple[float, float]] = {}
    for r, rs, turn in zip(state.robots, ranges, turns, strict=True):
        left, right = min(rs[1:4]), min(rs[4:7])
        if min(left, right) < 0.7:
            out[r.id] = (0.0, -1.0 if left < right else 1.0)
        else:
            out[r.id] = (0.4, turn)
    return out


def run(n: int, ticks: int, seed: int, warmup: int) -> dict[str, object]:
    """Time ``ticks`` ticks of one scale; returns its JSON row."""
    scn = scenario(n, seed)
    obstacles = obstacles_of(scn)
    state = initial_state(scn, obstacles)
    digest = hashlib.sha256()
    for _ in range(warmup):  # the 0.3 s actuation delay and the acceleration limit: up to speed first
        ranges = sense(state, scn, obstacles, seed)
        state = world_step(state, policy(state, ranges, seed), scn, obstacles)
    step_ms: list[float] = []
    sense_ms: list[float] = []
    cpu_ms: list[float] = []
    for _ in range(ticks):
        c0, t0 = time.process_time(), time.perf_counter()
        ranges = sense(state, scn, obstacles, seed)
        t1 = time.perf_counter()
        c1 = time.process_time()
        cmds = policy(state, ranges, seed)
        c2, t2 = time.process_time(), time.perf_counter()
        state = world_step(state, cmds, scn, obstacles)
        t3 = time.perf_counter()
        c3 = time.process_time()
        sense_ms.append((t1 - t0) * 1e3)
        step_ms.append((t3 - t2) * 1e3)
        cpu_ms.append((c1 - c0 + c3 - c2) * 1e3)
        for row in ranges:
            digest.update(struct.pack(f"{len(row)}d", *row))
    for r in state.robots:
        digest.update(struct.pack("3d", r.x_m, r.y_m, r.theta_rad))
    digest.update(struct.pack("d", state.min_clearance_m))
    digest.update(struct.pack("q", state.contacts))
    tick_ms = statistics.median(a + b for a, b in zip(step_ms, sense_ms, strict=True))
    return {
        "robots": n,
        "posts": len(scn.obstacles.circles),
        "field_m": round(math.sqrt(AREA_PER_ROBOT_M2 * n), 2),
        "ticks": ticks,
        "warmup_ticks": warmup,
        "moving": sum(1 for r in state.robots if r.v_mps != 0.0),
        "step_ms_median": round(statistics.median(step_ms), 3),
        "step_ms_mean": round(statistics.fmean(step_ms), 3),
        "sense_ms_median": round(statistics.median(sense_ms), 3),
        "sense_ms_mean": round(statistics.fmean(sense_ms), 3),
        "tick_ms_median": round(tick_ms, 3),
        "real_time_factor": round(scn.dt_s * 1e3 / tick_ms, 3),
        "tick_ms_min": round(min(a + b for a, b in zip(step_ms, sense_ms, strict=True)), 3),
        "tick_cpu_ms_median": round(statistics.median(cpu_ms), 3),
        "tick_cpu_ms_min": round(min(cpu_ms), 3),
        "real_time_factor_cpu": round(scn.dt_s * 1e3 / statistics.median(cpu_ms), 3),
        "contacts": state.contacts,
        "min_clearance_m": state.min_clearance_m,
        "digest": digest.hexdigest()[:16],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="10,100,1000", help="comma-separated robot counts")
    ap.add_argument("--ticks", type=int, default=20, help="timed ticks per scale")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warmup", type=int, default=20, help="untimed ticks first (robots reach cruise speed)")
    args = ap.parse_args()
    rows = [run(int(n), args.ticks, args.seed, args.warmup) for n in args.robots.split(",")]
    print(json.dumps({"benchmark": "world_scale", "dt_s": 0.1, "goal_tick_ms": 50.0, "curve": rows}, indent=1))


if __name__ == "__main__":
    main()
