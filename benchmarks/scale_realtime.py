"""Realtime at scale: N robot processes at 10 Hz on the wall clock, recorder on, for 60 s.

Runs ``fleet up --clock realtime`` on a generated open-field scenario of N robots and prints JSON:
late commands (robot-ticks whose command had not reached the world by the tick's end), missed
ticks (ticks the world itself started late), dropped messages (bad or mislabelled ones the world,
the agents and the recorder dropped, and messages missing from the recording against what every
tick publishes), CPU seconds and PSS [MiB] of every process (from /proc/PID/stat and
/proc/PID/smaps_rollup, sampled until it exits). A run holds when it has 0 late commands, 0 missed
ticks and 0 drops.

Usage: python benchmarks/scale_realtime.py [--n 60] [--duration 60] [--sweep 4,8,16,32,48,60] [--no-planner]
``--sweep`` runs each N in turn (smallest first) and reports the largest N that holds (and every
smaller N of the sweep with it). Other load on the machine counts: say how loaded it was
(``load_1min`` in the output).

The fleet is generated in squads of ``SQUAD`` robots (``squads(n)``). Until the scenario schema has
squads, the whole fleet is one formation abreast, the squads side by side (``fleet_scenario``);
with squads, each squad becomes a diamond of its own leader and three followers.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SQUAD = 4
SPACING_M = 1.0
HPOINT_M = 0.2  # the follower's h-point offset (FollowerParams.offset_m default): slots are of h-points
PAGE_S = 1.0 / os.sysconf("SC_CLK_TCK")
CONNECT_TIMEOUT_S = 30.0


def squads(n: int) -> list[list[str]]:
    """Robot ids r0..r(n-1) in squads of ``SQUAD`` (the last one may be smaller)."""
    ids = [f"r{i}" for i in range(n)]
    return [ids[i:i + SQUAD] for i in range(0, n, SQUAD)]


def abreast_slots(n: int, d: float) -> list[tuple[float, float]]:
    """Slot (forward, left) of each robot of an ``abreast`` formation (fleetmath.formations), leader first."""
    out = [(0.0, 0.0)]
    for i in range(1, n):
        k = (i + 1) // 2
        out.append((0.0, k * d if i % 2 else -k * d))
    return out


def fleet_scenario(n: int, duration_s: float, name: str = "", planner: bool = True) -> str:
    """TOML text of an open field: N robots abreast (leader r0 in the middle) driving to a goal 1 km ahead.

    ``planner=False``: the leader runs the paper's pure APF (no occupancy grid and grid search, which
    cost it some 25 ms a tick), to see the fleet's own scaling apart from the leader's planner.
    """
    lines = [f'name = "{name or f"scale{n}"}"', f'description = "{n} robots abreast (squads of {SQUAD})"',
             f"duration_s = {duration_s}", "seed = 1", f'formation = "{"abreast" if n > 1 else "line"}"',
             f"spacing_m = {SPACING_M}", "", "[goal]", "x_m = 1000.0", "y_m = 0.0", "",
             "[leader]", f"planner = {'true' if planner else 'false'}", ""]
    for i, (fwd, left) in enumerate(abreast_slots(n, SPACING_M)):
        x = 0.0 if i == 0 else fwd - HPOINT_M
        lines += ["[[robots]]", f'id = "r{i}"', f'role = "{"leader" if i == 0 else "follower"}"',
                  f"x_m = {x}", f"y_m = {left}", ""]
    return "\n".join(lines)


def _children(pid: int) -> list[int]:
    out = []
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return out
    for k in map(int, kids):
        out += [k, *_children(k)]
    return out


def _name(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return ""
    args = [a.decode() for a in argv if a]
    if "agent" in args and "--id" in args:
        return "agent:" + args[args.index("--id") + 1]
    for role in ("world", "record"):
        if role in args:
            return "recorder" if role == "record" else role
    return ""


def _cpu(pid: int) -> float | None:
    """CPU seconds of a live process (from /proc/PID/stat), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * PAGE_S


def _pss(pid: int) -> float | None:
    """PSS [MiB] of a live process (from /proc/PID/smaps_rollup, which walks its page tables), or None."""
    try:
        rollup = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    m = re.search(r"^Pss:\s+(\d+) kB", rollup, re.M)
    return int(m.group(1)) / 1024 if m else 0.0


PSS_AFTER_S = 8.0
PSS_EVERY_S = 5.0
"""PSS is sampled from PSS_AFTER_S into the run, every PSS_EVERY_S: reading a process's smaps_rollup walks
its page tables, and 60 of them at 2 Hz during the first seconds (every process still growing) were
enough to make the fleet's first ticks late."""


def _run_sampled(cmd: list[str], period_s: float = 0.5) -> dict[str, dict[str, float]]:
    """Run ``fleet up`` and sample every process of the run until each exits (CPU: the last sample)."""
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        procs: dict[str, dict[str, float]] = {}
        names: dict[int, str] = {}
        t0 = time.monotonic()
        next_pss = t0 + PSS_AFTER_S
        while proc.poll() is None:
            pss_now = time.monotonic() >= next_pss
            if pss_now:
                next_pss += PSS_EVERY_S
            for pid in _children(proc.pid):
                name = names.get(pid) or _name(pid)
                if not name:
                    continue
                names[pid] = name
                cpu = _cpu(pid)
                if cpu is None:
                    continue
                p = procs.setdefault(name, {"cpu_s": 0.0, "pss_mib": 0.0, "pss_max_mib": 0.0})
                p["cpu_s"] = round(cpu, 3)
                if pss_now and (pss := _pss(pid)) is not None:
                    p["pss_mib"] = round(pss, 1)
                    p["pss_max_mib"] = max(p["pss_max_mib"], p["pss_mib"])
            time.sleep(period_s)
        if proc.returncode not in (0, 3):  # 3: the run failed (the goal, 1 km away, is out of reach by design)
            err.seek(0)
            raise RuntimeError(f"fleet up exited with {proc.returncode}: {err.read().decode()[-2000:]}")
    return procs


def _recording_gaps(log: Path, ns: str, robots: int, ticks: int) -> dict[str, int]:
    """Messages each tick publishes that the recording lacks, by kind (pose, sonar, inputs, cmd, state, tick)."""
    from replay.mcapio import read_summary
    from schemas import keys

    summary = read_summary(log)
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    got: dict[str, int] = {}
    for cid, ch in summary.channels.items():
        typ = keys.type_for_key(ns, ch.topic)
        if typ is not None:
            kind = typ.__struct_config__.tag or ""
            got[str(kind)] = got.get(str(kind), 0) + counts.get(cid, 0)
    want = {"pose": robots * ticks, "sonar": robots * ticks, "cmd": robots * ticks, "state": robots * ticks,
            "tick": ticks}
    if "inputs" in got:
        want["inputs"] = robots * ticks
    return {k: max(0, w - got.get(k, 0)) for k, w in want.items()}


def _agent_drops(logs: Path) -> int:
    n = 0
    for f in logs.glob("r*.log"):
        for m in re.finditer(r"dropped (\d+) bad, (\d+) out-of-window and (\d+) mislabelled", f.read_text()):
            n += sum(int(g) for g in m.groups())
    return n


def run_once(n: int, duration_s: float, planner: bool = True, record: bool = True) -> dict[str, object]:
    """One realtime run of N robots; its figures."""
    with tempfile.TemporaryDirectory() as tmp:
        scn = Path(tmp) / f"scale{n}.toml"
        scn.write_text(fleet_scenario(n, duration_s, planner=planner))
        out = Path(tmp) / "run"
        # N processes importing at once on 2 cores: give clients longer than the bus's 2 s to connect.
        zconf = Path(tmp) / "zenoh.json5"
        zconf.write_text(json.dumps({"connect": {"timeout_ms": round(CONNECT_TIMEOUT_S * 1000)}}))
        cmd = [sys.executable, "-m", "fleet", "up", str(scn), "--clock", "realtime", "--out", str(out),
               "--no-plot", "--force", "--duration", str(duration_s), "--zenoh-config", str(zconf),
               *(() if record else ("--no-record",))]
        procs = _run_sampled(cmd)
        s = json.loads((out / "summary.json").read_text())
        rt = s.get("realtime", {})
        ticks = int(s["ticks"])
        gaps = _recording_gaps(out / "run.mcap", "fleet/default", n, ticks) if record else {}
        agents = [v for k, v in procs.items() if k.startswith("agent:")]
        # world_bad: malformed or mislabelled commands, and (realtime) commands more than 0.5 s late
        dropped = {"world_bad": int(s.get("bad_messages", 0)), "agents": _agent_drops(out / "logs"),
                   "recorder_bad": 0, "missing_from_recording": gaps}
        rec_log = (out / "logs" / "recorder.log")
        if rec_log.exists() and (m := re.search(r"(\d+) bad dropped", rec_log.read_text())):
            dropped["recorder_bad"] = int(m.group(1))
        total_drops = dropped["world_bad"] + dropped["agents"] + dropped["recorder_bad"] + sum(gaps.values())
        late, missed = rt.get("late_commands", -1), rt.get("missed_ticks", -1)
        return {
            "n": n, "duration_s": duration_s, "leader_planner": planner, "recorder": record, "ticks": ticks,
            "end_reason": s.get("end_reason"),
            "late_commands": late, "late_by_robot": rt.get("late_by_robot"),
            "late_by_second": rt.get("late_by_second"), "missed_ticks": missed,
            "max_overrun_s": rt.get("max_overrun_s"),
            "dropped": dropped, "dropped_total": total_drops,
            "holds": late == 0 and missed == 0 and total_drops == 0,
            "cpu_s": {"world": procs.get("world", {}).get("cpu_s"), "recorder": procs.get("recorder", {}).get("cpu_s"),
                      "agents_total": round(sum(a["cpu_s"] for a in agents), 2),
                      "agent_mean": round(sum(a["cpu_s"] for a in agents) / max(1, len(agents)), 3),
                      "agent_max": max((a["cpu_s"] for a in agents), default=0.0)},
            "agent_cpu_ms_per_tick": round(1000 * sum(a["cpu_s"] for a in agents) / max(1, len(agents)) / ticks, 3),
            "pss_mib": {"world": procs.get("world", {}).get("pss_max_mib"),
                        "recorder": procs.get("recorder", {}).get("pss_max_mib"),
                        "agent_mean": round(sum(a["pss_max_mib"] for a in agents) / max(1, len(agents)), 1),
                        "total": round(sum(p["pss_max_mib"] for p in procs.values()), 1)},
            "per_process": procs,
        }


def _run_tries(n: int, duration_s: float, planner: bool, tries: int, record: bool = True) -> dict[str, object]:
    """``run_once``, again (up to ``tries`` times) when the run did not start or end (e.g. a process that
    could not connect within its timeout on a loaded machine)."""
    errors = []
    for _ in range(max(1, tries)):
        try:
            r = run_once(n, duration_s, planner=planner, record=record)
            return {**r, "failed_starts": errors} if errors else r
        except RuntimeError as exc:
            errors.append(str(exc)[-600:])
    return {"n": n, "holds": False, "error": errors[-1], "failed_starts": errors, "per_process": {}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=60, help="robots (default 60)")
    ap.add_argument("--duration", type=float, default=60.0, help="sim = wall seconds per run (default 60)")
    ap.add_argument("--sweep", default="", help="comma-separated N to run, smallest first; reports the largest N "
                    "that holds with every smaller one")
    ap.add_argument("--no-planner", action="store_true", help="the leader without its occupancy-grid planner")
    ap.add_argument("--no-record", action="store_true", help="without the recorder (to see what it costs the fleet)")
    ap.add_argument("--tries", type=int, default=2, help="runs of one N when a run fails to start (default 2)")
    ap.add_argument("--per-process", action="store_true", help="print every process's CPU and PSS")
    a = ap.parse_args(argv)
    ns = sorted(int(x) for x in a.sweep.split(",")) if a.sweep else [a.n]
    runs, largest = [], 0
    for n in ns:
        r = _run_tries(n, a.duration, not a.no_planner, a.tries, record=not a.no_record)
        if not a.per_process:
            r.pop("per_process")
        runs.append(r)
        print(json.dumps(r), file=sys.stderr, flush=True)
        if r["holds"] and all(x["holds"] for x in runs):
            largest = n
    print(json.dumps({"load_1min": os.getloadavg()[0], "cpus": os.cpu_count(), "largest_n_holding": largest,
                      "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
