"""Every speed benchmark in turn, and one table of what it measured against its goal (``make bench``).

Each benchmark runs as its own process with the settings below and prints its JSON; this script
takes one figure from each and prints a Markdown table: figure, goal, now, and whether the goal
holds, followed by the date, the machine (CPUs, load before each run) and the commit, so a table
pasted into README.md says where it came from. Timing numbers only, no assertions; other load on the
machine counts (``load_1m``).

    python benchmarks/table.py [--only NAME,...] [--quick] [--json FILE]

``--quick`` runs each at a smaller size (a minute or two in all, for a look; not the README's
figures). NAMES: replay_check, vs_irsim, recorder, realtime_60, realtime_sweep, world_10000, eval_dense.
Before each, it waits (up to a minute) for the machine to fall under 15 % busy, and reports the share.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Bench:
    name: str
    figure: str
    goal: str
    argv: Callable[[bool, Path], list[str]]
    """The command, given --quick and a scratch directory."""
    read: Callable[[dict, Path], tuple[str, bool | None]]
    """The figure as text and whether it meets the goal (None: no goal to meet), from the JSON printed."""


def _py(script: str, *args: str) -> list[str]:
    return [sys.executable, str(ROOT / "benchmarks" / script), *args]


def _replay(j: dict, _: Path) -> tuple[str, bool]:
    x = j["cli_default_jobs"]["x_realtime"]
    one = j["inprocess_1_job"]["x_realtime"]
    return f"{x}x real time (CLI), {one}x in process one job", x >= 500


def _irsim(j: dict, _: Path) -> tuple[str, bool]:
    runs = [round(o / t, 2) for o, t in zip(j["ours_lockstep_with_recorder"]["ticks_per_s_all"],
                                            j["irsim_headless"]["steps_per_s_all"], strict=True)]
    return (f"{j['ratio']}x median ({j['ours_lockstep_with_recorder']['ticks_per_s_median']} vs "
            f"{j['irsim_headless']['steps_per_s_median']} ticks/s), runs {runs}"), min(runs) >= 2.0


def _recorder(j: dict, _: Path) -> tuple[str, bool]:
    z = j["zenoh"]
    return (f"{z['recorder_msgs_per_s']} msg/s ({z['recorder_msgs_per_cpu_s']} per CPU s), {z['dropped']} dropped",
            z["recorder_msgs_per_s"] >= 150_000 and z["dropped"] == 0)


def _realtime(j: dict, _: Path) -> tuple[str, bool]:
    r = j["runs"][-1]
    if "error" in r:
        return f"did not start: {r['error']}", False
    return (f"N={r['n']}: {r['late_commands']} late, {r['missed_ticks']} missed ticks, {r['dropped_total']} drops",
            bool(r["holds"]))


def _sweep(j: dict, _: Path) -> tuple[str, bool]:
    runs = ", ".join(f"{r['n']}: {r.get('late_commands', '?')} late" for r in j["runs"])
    return f"largest N holding: {j['largest_n_holding']} ({runs})", j["largest_n_holding"] >= 120


def _world(j: dict, _: Path) -> tuple[str, bool]:
    r = j["curve"][-1]
    return f"{r['robots']} robots: {r['real_time_factor']}x real time ({r['tick_ms_median']} ms a tick)", \
        r["robots"] >= 10_000 and r["real_time_factor"] >= 1.0


def _eval(_: dict, out: Path) -> tuple[str, bool]:
    s = json.loads((out / "eval" / "eval.json").read_text())
    return f"{s['runs']} runs in {s['wall_s']} s, {s['jobs']} jobs", s["runs"] >= 300 and s["wall_s"] <= 60


BENCHES = (
    Bench("replay_check", "replay check, 10-min 5-robot log (CLI: a job per CPU)", ">= 500x real time",
          lambda q, _: _py("replay_check.py", "--repeat", "1" if q else "3"), _replay),
    Bench("vs_irsim", "lockstep diamond with recorder vs IR-SIM", ">= 2x on every run of 3",
          lambda q, _: _py("vs_irsim.py", "--ticks", "500" if q else "3000", "--repeat", "3"), _irsim),
    Bench("recorder", "recorder over zenoh, 0 drops", ">= 150k msg/s",
          lambda q, _: _py("recorder.py", "--ticks", "400" if q else "2000"), _recorder),
    Bench("realtime_60", "N = 60 realtime, recorder on", "0 late, 0 missed, 0 drops",
          lambda q, _: _py("scale_realtime.py", "--n", "60", "--duration", "15" if q else "60"), _realtime),
    Bench("realtime_sweep", "realtime sweep, recorder on, 30 s each", "N = 120 holds (tried: the largest N that holds)",
          lambda q, _: _py("scale_realtime.py", "--sweep", "16,32" if q else "60,76,90,120", "--duration",
                           "10" if q else "30"), _sweep),
    Bench("world_10000", "world alone, 16 sonars a robot", "10,000 robots >= 1x real time",
          lambda q, _: _py("world_scale.py", "--robots", "1000" if q else "10000", "--ticks", "5" if q else "20",
                           "--warmup", "5" if q else "20"), _world),
    Bench("eval_dense", "fleet eval dense, 300 worlds, 2 jobs", "<= 60 s",
          lambda q, d: [sys.executable, "-m", "fleet", "eval", "dense", "--worlds", "20" if q else "300",
                        "--variant", "default", "--jobs", "2", "--no-artifacts", "--out", str(d / "eval")], _eval),
)


def _commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False)
    return r.stdout.strip() or "unknown"


def _last_json(text: str) -> dict:
    """The last JSON object a benchmark printed (some print progress before it)."""
    start = 0 if text.startswith("{") else text.rfind("\n{") + 1
    try:
        return json.loads(text[start:]) if start or text.startswith("{") else {}
    except ValueError:
        return {}


def _busy(window_s: float = 2.0) -> float:
    """The share of CPU time the machine spent busy over ``window_s`` [%] (from /proc/stat): what other
    work, or the benchmark before, still takes (the 1-minute load average lags by a minute)."""
    def sample() -> tuple[int, int]:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return sum(f), f[3] + f[4]  # total, idle + iowait
    t0, i0 = sample()
    time.sleep(window_s)
    t1, i1 = sample()
    return round(100.0 * (1.0 - (i1 - i0) / max(1, t1 - t0)), 1)


SETTLE_S = 60.0
"""The longest a benchmark waits for the machine to fall quiet (under 15 % busy) after the one before."""


def _settle() -> float:
    """Wait (at most SETTLE_S) until the machine is under 15 % busy; the last share measured [%]."""
    deadline = time.monotonic() + SETTLE_S
    busy = _busy()
    while busy > 15.0 and time.monotonic() < deadline:
        busy = _busy()
    return busy


def run(b: Bench, quick: bool) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        busy = _settle()
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run(b.argv(quick, Path(tmp)), cwd=ROOT, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 and b.name != "eval_dense":  # eval exits 3 when a world fails: its time still counts
            now, met = f"failed (exit {proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}", False
        else:
            try:
                now, met = b.read(_last_json(proc.stdout), Path(tmp))
            except (KeyError, ValueError, OSError) as e:
                now, met = f"no figure ({type(e).__name__}: {e})", False
    return {"name": b.name, "figure": b.figure, "goal": b.goal, "now": now, "met": met,
            "load_1m": round(load, 2), "busy_before_pct": busy, "bench_wall_s": round(wall, 1)}


def table(rows: list[dict[str, object]], quick: bool) -> str:
    lines = ["| figure | goal | now | met |", "|---|---|---|---|"]
    lines += [f"| {r['figure']} | {r['goal']} | {r['now']} | {'yes' if r['met'] else 'no'} |" for r in rows]
    loads = ", ".join(f"{r['name']} {r['busy_before_pct']} %" for r in rows)
    lines.append("")
    lines.append(f"{dt.date.today().isoformat()}, commit {_commit()}, {os.cpu_count()} CPUs, "
                 f"CPU busy just before each: {loads}{' (--quick sizes)' if quick else ''}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="", help="comma-separated benchmark names (default: all)")
    ap.add_argument("--quick", action="store_true", help="smaller sizes, for a quick look")
    ap.add_argument("--json", default="", help="also write the rows as JSON here")
    a = ap.parse_args()
    names = [n for n in a.only.split(",") if n] or [b.name for b in BENCHES]
    unknown = sorted(set(names) - {b.name for b in BENCHES})
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; known: {[b.name for b in BENCHES]}")
    rows = []
    for b in BENCHES:
        if b.name in names:
            print(f"running {b.name} ...", file=sys.stderr, flush=True)
            rows.append(run(b, a.quick))
            print(f"  {rows[-1]['now']} ({rows[-1]['bench_wall_s']} s)", file=sys.stderr, flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    print(table(rows, a.quick))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
