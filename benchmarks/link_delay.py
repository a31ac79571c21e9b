"""The ARCOS path's delay: what ``fleet calibrate`` fits on ``fleet pioneer-sim`` and what delay the agents want.

    python benchmarks/link_delay.py [--delays 0.15,0.45] [--told 0.45=0.3,0.4,0.5] [--runs 3] [--keep DIR]
                                    [--calibrate-only] [--limits-from DIR] [--no-calibrated]
    python benchmarks/link_delay.py --phases N [--delays ...]

Wall-clock processes (``fleet pioneer-sim`` and ``fleet up --backend arcos``), by hand: several minutes.
For each pioneer-sim ``delay_s``:

1. the step test (scenarios/calibration.toml with that delay) on a fresh pioneer-sim over ARCOS, then
   ``fleet calibrate`` of its log (unless ``--limits-from DIR`` has its log already);
2. two_robot_line on a fresh pioneer-sim with that delay, the agents told ``delay_s`` = each value of the
   sweep (the scenario's other limits as they are), and told the calibrated table (``--limits``), the
   runs interleaved (round robin) so that load drifts hit every setting alike.

Prints one JSON line per run (formation RMS over the last 10 s, the command-to-pose delay ``fleet calibrate``
fits to the run's own log, late commands, missed ticks, the load average) and one per setting with the runs'
RMS. ``--keep DIR`` keeps the logs and fitted tables.

``--phases N``: the link alone, no fleet (about 2.5 s a trial): pioneer-sim in a thread, one RobotLink, a
loop paced as the realtime world's (sleep to the tick, send the last tick's command, take the SIPs), started
at a random phase against pioneer-sim's cycle for each of N step commands; per link (as it was, sending at
the worker's next poll, and as it is, sending at once) how many trials showed the step n + 1 and n + 2
ticks after it (docs/CALIBRATION.md, the arcos path's tick).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

import msgspec

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from calibration import _fleet, on_pioneer_sim, scenario  # noqa: E402

from replay.spec import to_toml  # noqa: E402


def _write_scenario(name: str, delay: float, path: Path) -> Path:
    scn = scenario(name, {"delay_s": delay}, noise_m=0.0)
    path.write_text(to_toml(msgspec.json.decode(msgspec.json.encode(scn))))
    return path


def _limits_file(scn_path: Path, delay: float, path: Path) -> Path:
    """The scenario's [limits] with ``delay_s`` replaced."""
    from schemas.config import load_scenario

    lim = msgspec.structs.replace(load_scenario(scn_path).limits, delay_s=delay)
    body = to_toml({"limits": msgspec.to_builtins(lim)})
    path.write_text(body)
    return path


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _run_delay(log: Path) -> float:
    """The command-to-recorded-pose delay [ticks] ``fleet calibrate`` fits to this run's own log (the robot's
    and its path's)."""
    from fleet.calibrate import calibrate as fit_logs

    try:
        result = fit_logs([log])[0]
        return round(result.delay_ticks + max(result.path), 2)
    except Exception:  # a figure, not a gate
        return math.nan


def calibrate(delay: float, tmp: Path, cal_from: Path | None) -> Path:
    """The fitted [limits] file for pioneer-sim at ``delay`` (the step test run and fitted unless kept)."""
    out = tmp / f"cal-{delay}"
    if cal_from is not None and (cal_from / f"cal-{delay}" / "run.mcap").exists():
        out = cal_from / f"cal-{delay}"
    else:
        load = _load()
        s = on_pioneer_sim(_write_scenario("calibration", delay, tmp / f"calibration-{delay}.toml"), out)
        print(json.dumps({"run": "step test", "pioneer_sim_delay_s": delay, "load": load,
                          "late_commands": s.get("realtime", {}).get("late_commands"),
                          "missed_ticks": s.get("realtime", {}).get("missed_ticks")}), flush=True)
    fitted = tmp / f"fitted-{delay}.toml"
    proc = _fleet("calibrate", str(out / "run.mcap"), "-o", str(fitted), "--no-plot")
    print(json.dumps({"calibrate": delay, "rc": proc.returncode,
                      "printout": [x.strip() for x in proc.stdout.splitlines() if "delay" in x or "age" in x]}),
          flush=True)
    return fitted


def sweep(delay: float, told: list[float], runs: int, tmp: Path, fitted: Path | None) -> None:
    """two_robot_line on pioneer-sim at ``delay``: the agents told each of ``told``, and the fitted table."""
    scn = _write_scenario("two_robot_line", delay, tmp / f"two_robot_line-{delay}.toml")
    settings: dict[str, Path] = {f"told {t:g}": _limits_file(scn, t, tmp / f"told-{delay}-{t}.toml") for t in told}
    if fitted is not None:
        settings["calibrated"] = fitted
    rms: dict[str, list[float]] = {k: [] for k in settings}
    for i in range(runs):
        for name, lim in settings.items():
            out = tmp / f"run-{delay}-{name.replace(' ', '')}-{i}"
            load = _load()
            s = on_pioneer_sim(scn, out, "--limits", str(lim))
            rt = s.get("realtime") or {}
            if s.get("formation_rms_m") is None:  # the run failed (e.g. an agent that did not start in time)
                print(json.dumps({"pioneer_sim_delay_s": delay, "agents": name, "run": i, "load": load,
                                  "failed": s.get("end_reason"), "why": s.get("world_last_log_line")}), flush=True)
                continue
            rms[name].append(float(s["formation_rms_m"]))
            print(json.dumps({"pioneer_sim_delay_s": delay, "agents": name, "run": i, "load": load,
                              "rms_m": round(float(s["formation_rms_m"]), 4), "goal": s.get("end_reason"),
                              "command_to_pose_ticks": _run_delay(out / "run.mcap"),
                              "late_commands": rt.get("late_commands"), "missed_ticks": rt.get("missed_ticks")}),
                  flush=True)
    for name, xs in rms.items():
        print(json.dumps({"pioneer_sim_delay_s": delay, "agents": name, "runs": len(xs),
                          "rms_m": [round(x, 4) for x in xs], "median_m": round(statistics.median(xs), 4)}),
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--delays", default="0.15,0.45", help="pioneer-sim delay_s values, comma separated")
    ap.add_argument("--told", action="append", default=[],
                    help="DELAY=T1,T2,...: the delays the agents are told on pioneer-sim at DELAY (default: the "
                         "delay and the whole ticks around it)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--keep", default="", help="keep the logs and tables in this directory")
    ap.add_argument("--calibrate-only", action="store_true", help="only the step tests and their fits")
    ap.add_argument("--limits-from", default="", help="a --keep DIR whose step-test logs to fit again")
    ap.add_argument("--no-calibrated", action="store_true", help="no runs with the fitted table")
    ap.add_argument("--phases", type=int, default=0, metavar="N",
                    help="instead: N step trials per delay on the link alone (no fleet), at random phases of the "
                         "world's tick against pioneer-sim's cycle, the link as it was (polled) and sending at once")
    a = ap.parse_args()
    if a.phases:
        phases_main([float(d) for d in a.delays.split(",")], a.phases)
        return
    told = {float(k): [float(x) for x in v.split(",")] for k, v in (t.split("=") for t in a.told)}
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp())
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        for delay in (float(d) for d in a.delays.split(",")):
            fitted = calibrate(delay, tmp, Path(a.limits_from) if a.limits_from else None)
            if a.calibrate_only:
                continue
            ticks = round(delay / 0.1, 6)
            values = told.get(delay, sorted({round(x / 10, 1) for x in (int(ticks) - 1, int(ticks), int(ticks) + 1,
                                                                         int(ticks) + 2) if x >= 0}))
            sweep(delay, values, a.runs, tmp, None if a.no_calibrated else fitted)
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)


# --- the link alone: the command-to-pose delay over ARCOS for random phases of the world's tick ----------------

def _polled_link():  # the link before commands were sent at once: the worker sent them at its next poll
    from arcos.links import RobotLink

    class PolledLink(RobotLink):
        def command(self, v_mps: float, w_radps: float) -> None:
            import time

            with self._lock:
                self._seq += 1
                self._cmd = (self._seq, v_mps, w_radps, time.monotonic())

    return PolledLink


def phase_trials(delay: float, trials: int, polled: bool, seed: int = 1) -> list[int]:
    """Per trial, the ticks from a step command to the world pose that shows it (the ``sim`` backend's
    definition: command k seen in the pose of tick k + n + 1 is a delay of n), on a loop paced as the
    realtime world's (sleep to the tick, send the last tick's command, take the SIPs), started at a random
    phase against pioneer-sim's cycle."""
    import random
    import threading
    import time

    from arcos.address import parse_robot_url
    from arcos.links import RobotLink
    from arcos.pioneer_sim import PioneerSim
    from arcos.sim_server import SimServer
    from arcos.track import fold, initial_track

    scn = msgspec.structs.replace(scenario("leader_alone", {"delay_s": delay}, open_=True, noise_m=0.0))
    scn = msgspec.structs.replace(scn, robots=scn.robots[:1])
    server = SimServer(PioneerSim(scn, 0), 0)
    port = server.open()[0]
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    thread.start()
    cls = _polled_link() if polled else RobotLink
    link = cls("r0", parse_robot_url(f"tcp://127.0.0.1:{port}"))
    link.start()
    rng = random.Random(seed)
    out = []
    try:
        assert link.up_once.wait(10.0), "no session"
        track = initial_track(0.0, 0.0, 0.0, scn.sonar.max_range_m)
        dt = scn.dt_s
        for _ in range(trials):
            time.sleep(rng.uniform(0.0, dt))  # a new phase against pioneer-sim's cycle
            next_t, prev_cmd, x0, start, seen = time.monotonic(), 0.0, None, 4, -1
            for k in range(start + 12):
                next_t += dt
                time.sleep(max(0.0, next_t - time.monotonic()))
                link.command(prev_cmd, 0.0)  # advance: the last tick's command
                track = fold(track, link.take(), scn.sonar)  # the next tick's pose
                if k == start:
                    x0 = (track.x_m, track.y_m)
                if k > start and seen < 0 and x0 is not None and math.hypot(track.x_m - x0[0],
                                                                               track.y_m - x0[1]) > 5e-4:
                    seen = k
                prev_cmd = 0.3 if start <= k < start + 8 else 0.0
            out.append(seen - start - 1 if seen >= 0 else -1)
            link.command(0.0, 0.0)
            time.sleep(1.0)  # stop (decel 0.6 m/s^2 from at most 0.3 m/s)
    finally:
        link.stop()
        stop.set()
        thread.join(2.0)
        server.close()
    return out


def phases_main(delays: list[float], trials: int) -> None:
    from collections import Counter

    for delay in delays:
        for polled in (True, False):
            load = _load()
            got = phase_trials(delay, trials, polled)
            print(json.dumps({"figure": "command to pose delay over ARCOS [ticks], random phases",
                              "pioneer_sim_delay_s": delay, "link": "polled (before)" if polled else "sent at once",
                              "trials": trials, "load": load, "ticks": dict(sorted(Counter(got).items()))}),
                  flush=True)


if __name__ == "__main__":
    main()
