"""`fleet replay check` speed on a 10-minute, 5-robot log, in multiples of real time (JSON out).

The log is made with resim of benchmarks/five_robots.toml (5 robots in a wedge, 600 s of sim
time, two formation switches, posts beside the path), then checked three ways: the real
``fleet replay check`` command (a fresh process, startup included), and in-process with one
worker and with the default (one worker per CPU). No timed assertions.

Usage: python benchmarks/replay_check.py [--repeat 3] [--log FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from replay.check import check_log  # noqa: E402
from replay.resim import resim  # noqa: E402
from replay.spec import spec_from_scenario  # noqa: E402

SCENARIO = ROOT / "benchmarks" / "five_robots.toml"


def make_log(path: Path) -> dict[str, float]:
    """Resimulate the benchmark scenario into ``path``; returns what it took."""
    spec = spec_from_scenario(SCENARIO)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        stats = resim(spec, f)
    wall = time.perf_counter() - t0
    return {"ticks": stats.ticks, "messages": stats.messages, "bytes": path.stat().st_size,
            "resim_wall_s": round(wall, 2), "resim_x_realtime": round(spec.scenario.duration_s / wall, 1)}


def time_cli(log: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "fleet", "replay", "check", str(log)], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"check failed: {proc.stdout}{proc.stderr}")
    return wall


def time_inprocess(log: Path, jobs: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    r = check_log(log, jobs=jobs)
    wall = time.perf_counter() - t0
    if r.divergence is not None:
        raise SystemExit(f"check diverged: {r.divergence.line()}")
    return wall, r.sim_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--log", default="", help="reuse this log instead of making one")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(a.log) if a.log else Path(tmp) / "five_robots.mcap"
        made = make_log(log) if not a.log else {}
        results: dict[str, object] = {"log": made, "cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}
        sim_s = time_inprocess(log, 1)[1]
        runs = {"cli_default_jobs": [time_cli(log) for _ in range(a.repeat)],
                "inprocess_1_job": [time_inprocess(log, 1)[0] for _ in range(a.repeat)],
                "inprocess_default_jobs": [time_inprocess(log, 0)[0] for _ in range(a.repeat)]}
        for name, walls in runs.items():
            med = statistics.median(walls)
            results[name] = {"wall_s_median": round(med, 3), "x_realtime": round(sim_s / med, 1),
                             "wall_s_all": [round(w, 3) for w in walls]}
        results["sim_s"] = sim_s
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
