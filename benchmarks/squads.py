"""Squads scenarios through the lockstep engine, in one process: the outcome per squad and the cost.

Prints JSON, one object per scenario: collisions, minimum hull clearance, the closest centres of two
robots of different squads, and per squad its time to goal, final goal distance and formation RMS
(whole run and last 10 s); plus ticks and wall time (the engine's cores, no processes, no Zenoh).
Usage: python benchmarks/squads.py [SCENARIO ...]   (default: squads_crossing squads_corridor)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from engine.lockstep import Fleet, lockstep  # noqa: E402
from schemas.config import load_scenario  # noqa: E402
from schemas.messages import Pose  # noqa: E402
from world.run import WorldRun  # noqa: E402


def measure(name: str) -> dict[str, object]:
    """One scenario's outcome and wall time."""
    scn = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    squad_of = {r: sq.id for sq in scn.squad_list for r in (sq.leader, *sq.followers)}
    run = WorldRun(scn, scn.seed, "fleet/bench")
    closest = math.inf
    t0 = time.perf_counter()
    for step in lockstep(run, Fleet(scn, "fleet/bench", run.robot_ids)):
        poses = [m for _, m in step.messages if isinstance(m, Pose)]
        for i, a in enumerate(poses):
            for b in poses[i + 1:]:
                if squad_of[a.robot_id] != squad_of[b.robot_id]:
                    closest = min(closest, math.hypot(a.x_m - b.x_m, a.y_m - b.y_m))
    wall = time.perf_counter() - t0
    s = run.summary()
    squads = {k: {f: v[f] for f in ("success", "goal_s", "goal_distance_m", "formation_rms_run_m", "formation_rms_m")}
              for k, v in s.get("squads", {}).items()}
    return {"scenario": name, "robots": len(scn.robots), "ticks": s["ticks"], "success": s["success"],
            "collisions": s["collisions"], "min_clearance_m": s["min_clearance_m"],
            "closest_other_squad_m": round(closest, 4), "squads": squads, "wall_s": round(wall, 2),
            "ticks_per_s": round(s["ticks"] / wall, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["squads_crossing", "squads_corridor"])
    for name in ap.parse_args().scenarios:
        print(json.dumps(measure(name)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
