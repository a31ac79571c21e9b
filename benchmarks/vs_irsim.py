"""Our lockstep fleet against IR-SIM on the same kind of scene, side by side, printed as JSON.

- ``ours``: the 4-robot diamond in lockstep with the recorder on, real processes (``fleet up``:
  world, 4 agents, recorder), the goal moved 1 km away so the run lasts exactly ``--ticks``
  ticks, 5 more posts beside the course so the scene has 10 obstacles, the paper's APF leader
  (``planner = false``, see ``PURE_APF``); ticks/s of the world loop from the run's summary.
- ``irsim``: IR-SIM (``pip install -e '.[bench]'``), a single-process Python simulator, headless
  (no figure, no plotting): 4 diff-drive robots with a 16-beam lidar each, 10 circular obstacles,
  driving to a far goal ("dash"); ``env.step()`` calls per second.

The two are interleaved (ours, IR-SIM, ours, ...) ``--repeat`` times and the medians compared:
``ratio`` = ours / IR-SIM (the goal: at least 1.5). Timing numbers, no assertions.
Usage: python benchmarks/vs_irsim.py [--ticks 3000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OBSTACLES = ((4.0, 1.9, 0.35), (7.0, -0.4, 0.3), (10.0, 2.3, 0.4), (11.5, -2.0, 0.4), (16.5, 1.0, 0.35),
             (20.0, 6.0, 0.4), (26.0, -6.0, 0.4), (32.0, 6.5, 0.3), (38.0, -6.5, 0.35), (44.0, 6.0, 0.4))
"""The scene's posts (x, y, r) [m]: the diamond's first five, then five beside the course."""
ROBOTS = ((0.0, 0.0), (-0.907, 0.707), (-0.907, -0.707), (-1.614, 0.0))
IRSIM_ROBOTS = ((0.0, 0.3), (-0.907, 3.0), (-0.907, -1.2), (-1.614, -2.8))
"""IR-SIM's robots drive straight ("dash"), so each gets a lane clear of the posts (within sonar range of them):
a collision would stop it ("stop" mode) and make its later steps cheaper."""
EXTRA_POSTS = "".join(f"\n[[obstacles.circles]]\nx_m = {x}\ny_m = {y}\nr_m = {r}\n" for x, y, r in OBSTACLES[5:])
PURE_APF = "\n[leader]\nplanner = false\n"
"""The paper's leader (APF to the goal), not the grid planner: with the goal 1 km away, the planner's
searches over the map take most of the tick (like IR-SIM's "dash", the leader does not plan)."""


def our_scenario(tmp: Path) -> Path:
    """diamond.toml with the goal 1 km away and the five extra posts."""
    text = (ROOT / "scenarios" / "diamond.toml").read_text().replace("x_m = 14.0", "x_m = 1000.0", 1)
    text = text.replace('name = "diamond"', 'name = "diamond_vs_irsim"') + EXTRA_POSTS + PURE_APF
    path = tmp / "diamond_vs_irsim.toml"
    path.write_text(text)
    return path


def run_ours(scn: Path, out: Path, ticks: int) -> float:
    """Ticks/s of one lockstep run with the recorder on."""
    args = [sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--duration", f"{ticks / 10:.1f}",
            "--no-plot"]
    done = subprocess.run(args, cwd=ROOT, check=False, capture_output=True, text=True, timeout=900)
    summary_file = out / "summary.json"
    if not summary_file.exists():
        raise SystemExit(f"fleet up failed ({done.returncode}): {done.stderr[-2000:]}")
    summary = json.loads(summary_file.read_text())
    if summary["ticks"] < ticks or not summary.get("recording", {}).get("complete"):
        raise SystemExit(f"run did not last {ticks} ticks with a complete recording: {summary}")
    return float(summary["ticks_per_s"])


def irsim_world(tmp: Path) -> Path:
    """The IR-SIM world file of the scene (0.1 s steps like our tick)."""
    robots = [{"kinematics": {"name": "diff"}, "shape": {"name": "circle", "radius": 0.25},
               "state": [x, y, 0.0], "goal": [1000.0, y, 0.0], "behavior": {"name": "dash"},
               "vel_max": [0.6, 1.0],
               "sensors": [{"name": "lidar2d", "range_min": 0.1, "range_max": 5.0, "angle_range": 6.283,
                            "number": 16}]}
              for x, y in IRSIM_ROBOTS]
    obstacles = [{"shape": {"name": "circle", "radius": r}, "state": [x, y, 0.0]} for x, y, r in OBSTACLES]
    world = {"world": {"height": 20, "width": 60, "step_time": 0.1, "sample_time": 0.1, "offset": [-5, -10],
                       "collision_mode": "stop"},
             "robot": robots, "obstacle": obstacles}
    path = tmp / "irsim_world.yaml"
    path.write_text(json.dumps(world))  # JSON is YAML
    return path


def run_irsim(world: Path, steps: int) -> float:
    """env.step() calls per second of one headless IR-SIM run."""
    import irsim

    env = irsim.make(str(world), headless=True, log_level="WARNING", seed=3)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step()
    wall = time.perf_counter() - t0
    if any(r.collision_flag for r in env.robot_list):
        raise SystemExit("an IR-SIM robot collided: its lane is not clear")
    return steps / wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    ours, theirs = [], []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        scn, world = our_scenario(tmp), irsim_world(tmp)
        for i in range(a.repeat):
            ours.append(round(run_ours(scn, tmp / f"run{i}", a.ticks), 1))
            theirs.append(round(run_irsim(world, a.ticks), 1))
    mo, mt = statistics.median(ours), statistics.median(theirs)
    print(json.dumps({
        "scene": {"robots": len(ROBOTS), "obstacles": len(OBSTACLES), "beams_per_robot": 16, "steps": a.ticks},
        "ours_lockstep_with_recorder": {"ticks_per_s_median": mo, "ticks_per_s_all": ours},
        "irsim_headless": {"steps_per_s_median": mt, "steps_per_s_all": theirs},
        "ratio": round(mo / mt, 2), "goal_ratio": 1.5, "goal_met": mo / mt >= 1.5,
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
