"""What a Dask cluster costs ``fleet eval`` per task, and what N machines would give.

Starts a Dask scheduler and ``--workers`` one-thread workers on 127.0.0.1 (separate processes),
then measures:

* the scheduler's bare round trip per task: ``--noop`` empty tasks submitted and gathered;
* the same dense worlds run by ``fleet eval`` with ``--jobs W`` (local workers) and with
  ``--cluster`` (the same number of Dask workers), wall time of each; the difference per run
  against the mean run time is the cluster's overhead in practice (shipping tasks, rows and
  files, the code check at connect);
* from the runs' own durations (``wall_s``), the wall time N machines of C cores would need
  (sum / (N C), but no less than the longest run) and the speed-up over one core.

Prints one JSON object. Timing only, no assertions; other load on the machine counts.

    python benchmarks/cluster.py [--worlds 40] [--workers 2] [--noop 2000]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DASK = str(Path(sys.executable).parent / "dask")


def _noop(x: int) -> int:
    return x


def _start(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as f:
        return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)


def _eval(out: Path, worlds: int, extra: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fleet", "eval", "dense", "--worlds", str(worlds), "--variant", "default",
                    "--no-artifacts", "--out", str(out), *extra], cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--noop", type=int, default=2000)
    a = ap.parse_args()
    from distributed import Client

    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        d = Path(tmp)
        sched = d / "scheduler.json"
        procs = [_start([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                         "--scheduler-file", str(sched)], d / "scheduler.log")]
        try:
            while not sched.exists() or "address" not in sched.read_text():
                time.sleep(0.1)
            address = json.loads(sched.read_text())["address"]
            procs += [_start([DASK, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                              "--no-dashboard"], d / f"worker{i}.log") for i in range(a.workers)]
            with Client(address, set_as_default=False) as client:
                client.wait_for_workers(a.workers, timeout=60)
                client.gather(client.map(_noop, range(50), pure=False))  # warm
                t0 = time.perf_counter()
                client.gather(client.map(_noop, range(a.noop), pure=False))
                noop_s = (time.perf_counter() - t0) / a.noop
            local_s = _eval(d / "local", a.worlds, ["--jobs", str(a.workers)])
            cluster_s = _eval(d / "cluster", a.worlds, ["--cluster", address])
        finally:
            for p in reversed(procs):  # workers first: a worker whose scheduler is gone waits for it
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=20)
        runs, local_runs = ([float(r["wall_s"]) for r in csv.DictReader((d / k / "results.csv").read_text()
                                                                         .splitlines())] for k in ("cluster", "local"))
    mean = statistics.fmean(runs)
    total = sum(runs)
    estimate = {}
    for machines in (1, 4, 16, 64):
        cores = machines * 2
        wall = max(total / cores, max(runs))
        estimate[f"{machines}x2_cores"] = {"wall_s": round(wall, 1), "speedup_vs_1_core": round(total / wall, 1)}
    per_run = (cluster_s - local_s) / a.worlds
    print(json.dumps({
        "workers": a.workers, "worlds": a.worlds, "cpus": os.cpu_count(), "load_1m": round(os.getloadavg()[0], 2),
        "noop_task_ms": round(noop_s * 1000, 3),
        "noop_share_of_mean_run": round(noop_s / mean, 5),
        "eval_local_jobs_s": round(local_s, 1), "eval_cluster_s": round(cluster_s, 1),
        "cluster_minus_local_per_run_s": round(per_run, 3),
        "cluster_minus_local_share_of_mean_run": round(per_run / mean, 4),
        "mean_run_s": round(mean, 3), "mean_run_local_s": round(statistics.fmean(local_runs), 3),
 "max_run_s": round(max(runs), 2), "sum_runs_s": round(total, 1),
        "estimate_for_n_machines_of_2_cores": estimate,
    }, indent=1))


if __name__ == "__main__":
    main()
