"""Lockstep throughput: the 4-robot diamond for a fixed number of ticks, real processes.

Prints JSON: ticks, world loop wall time, ticks/s, with and without the recorder.
Usage: python benchmarks/lockstep.py [--ticks N] [--repeat K]
The goal is moved 1 km away so the run lasts exactly N ticks.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_once(scn: Path, out: Path, ticks: int, record: bool) -> dict:
    dur = f"{ticks / 10:.1f}"
    args = [sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--duration", dur, "--no-plot"]
    if not record:
        args.append("--no-record")
    subprocess.run(args, cwd=ROOT, check=False, capture_output=True, timeout=600)
    return json.loads((out / "summary.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    text = (ROOT / "scenarios" / "diamond.toml").read_text().replace("x_m = 14.0", "x_m = 1000.0", 1)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        scn = Path(tmp) / "diamond_bench.toml"
        scn.write_text(text.replace('name = "diamond"', 'name = "diamond_bench"'))
        for record in (False, True):
            rates, walls = [], []
            for i in range(a.repeat):
                s = run_once(scn, Path(tmp) / f"run{i}{record}", a.ticks, record)
                rates.append(s["ticks_per_s"])
                walls.append(s["loop_wall_s"])
            results["with_recorder" if record else "no_recorder"] = {
                "ticks": s["ticks"], "robots": len(s["robots"]), "ticks_per_s_median": statistics.median(rates),
                "ticks_per_s_all": rates, "loop_wall_s_median": statistics.median(walls),
                "realtime_factor": round(statistics.median(rates) / 10.0, 1),
            }
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
