"""``fleet eval --cluster``: a real Dask scheduler and workers, on loopback and across network namespaces.

The cluster's results must be the one machine's: results.csv equal apart from ``wall_s``, failed
runs' scenario files and MCAPs byte-identical. A worker node killed mid-suite loses nothing; Ctrl-C
writes what finished. The sweep grid (``--sweep``, ``--seeds``) is checked locally.
"""

from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_fleet, wait_for_file, wait_until
from tests.netns import Net, stop_processes

DASK = str(Path(sys.executable).parent / "dask")


def _table(path: Path) -> list[list[str]]:
    """results.csv without its wall_s column (the only one a cluster may change)."""
    rows = list(csv.reader(path.read_text().splitlines()))
    drop = rows[0].index("wall_s")
    return [[c for j, c in enumerate(r) if j != drop] for r in rows]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


class Cluster:
    """A Dask scheduler and workers, each its own process, started by the test (and stopped by it)."""

    def __init__(self, tmp: Path, host: str = "127.0.0.1", popen=subprocess.Popen) -> None:
        self.tmp, self.host, self.popen = tmp, host, popen
        self.procs: list[subprocess.Popen] = []
        sched_file = tmp / "scheduler.json"
        self._start("scheduler", [DASK, "scheduler", "--host", host, "--port", "0", "--no-dashboard",
                                  "--scheduler-file", str(sched_file)])
        wait_for_file(sched_file, 60)
        self.address = wait_until(lambda: _address(sched_file), 30, "the scheduler wrote no address")

    def _start(self, name: str, args: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")  # noqa: SIM115 - the child has its own copy
        try:
            p = self.popen(args, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        finally:
            log.close()
        self.procs.append(p)
        return p

    def worker(self, name: str, host: str | None = None, popen=None) -> subprocess.Popen:
        """One worker process (one thread, no nanny: killing it kills the worker), returned once it
        has registered with the scheduler (its log says so), so every worker can get tasks."""
        args = [DASK, "worker", self.address, "--host", host or self.host, "--nthreads", "1", "--no-nanny",
                "--no-dashboard", "--name", name]
        if popen is not None:
            self.popen, old = popen, self.popen
            try:
                proc = self._start(name, args)
            finally:
                self.popen = old
        else:
            proc = self._start(name, args)
        log = self.tmp / f"{name}.log"
        wait_until(lambda: "Registered to" in log.read_text() or proc.poll() is not None, 120,
                   f"worker {name} never registered")
        assert proc.poll() is None, log.read_text()[-2000:]
        return proc

    def close(self) -> None:
        """Workers first (a worker whose scheduler is gone waits for it), then the scheduler."""
        stop_processes(list(reversed(self.procs)), 15.0)


def _address(sched_file: Path) -> str:
    try:
        return json.loads(sched_file.read_text())["address"]
    except (ValueError, KeyError):
        return ""


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    c = Cluster(tmp_path)
    yield c
    c.close()


def test_a_cluster_run_is_the_local_run_byte_for_byte(cluster: Cluster, tmp_path: Path) -> None:
    """Two workers on loopback; 3 s of sim time per world, so some runs fail and leave files."""
    cluster.worker("w1")
    cluster.worker("w2")
    args = ("eval", "ci", "--worlds", "6", "--variant", "default", "--time-limit", "3")
    local = run_fleet(*args, "--jobs", "1", "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr[-2000:]
    remote = run_fleet(*args, "--cluster", cluster.address, "--out", str(tmp_path / "cluster"))
    assert remote.returncode == 0, remote.stderr[-2000:]
    assert _table(tmp_path / "cluster" / "results.csv") == _table(tmp_path / "local" / "results.csv")
    failed = _files(tmp_path / "local" / "failures")
    assert failed and any(k.endswith(".mcap") for k in failed)  # something to compare
    assert _files(tmp_path / "cluster" / "failures") == failed  # the workers' files, shipped back
    info = json.loads((tmp_path / "cluster" / "eval.json").read_text())["cluster"]
    assert info["address"] == cluster.address and sum(info["tasks_by_worker"].values()) == 6
    assert len(info["tasks_by_worker"]) == 2 and info["workers_lost"] == []
    assert "on a Dask cluster (2 workers ran tasks)" in (tmp_path / "cluster" / "report.md").read_text()


def test_no_scheduler_other_code_and_ctrl_c(cluster: Cluster, tmp_path: Path) -> None:
    bad = run_fleet("eval", "ci", "--worlds", "1", "--cluster", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x"))
    assert bad.returncode == 1 and "no Dask scheduler answers: connection refused" in bad.stderr, bad.stderr[-1000:]
    auto = run_fleet("eval", "ci", "--worlds", "1", "--cluster", "auto", "--out", str(tmp_path / "x"),
                     env={k: v for k, v in __import__("os").environ.items() if k != "DASK_SCHEDULER_ADDRESS"})
    assert auto.returncode == 2 and "DASK_SCHEDULER_ADDRESS is not set" in auto.stderr
    cluster.worker("w1")
    # Ctrl-C once some runs are in: the rest are cancelled, what finished is written, exit 130
    p = subprocess.Popen([sys.executable, "-m", "fleet", "eval", "ci", "--worlds", "40", "--variant", "default",
                          "--cluster", cluster.address, "--out", str(tmp_path / "int")], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen = _watch_progress(p)
    try:
        wait_until(lambda: seen["done"] >= 2, 120, lambda: f"progress {seen}")
        p.send_signal(signal.SIGINT)
        assert _finish(p, seen, 60) == 130, seen["text"][-2000:]
    finally:  # a failure leaves no process behind to fail the next test with its warnings
        if p.poll() is None:
            p.kill()
            _finish(p, seen, 30)
    rows = list(csv.DictReader((tmp_path / "int" / "results.csv").read_text().splitlines()))
    assert 2 <= len(rows) < 40 and all(r["end_reason"] for r in rows)
    assert json.loads((tmp_path / "int" / "eval.json").read_text())["cluster"]["interrupted"] is True


def _watch_progress(p: subprocess.Popen) -> dict:
    """The newest ``N/M`` of the eval's progress bar (stderr), read by a thread as it comes."""
    seen: dict = {"done": 0, "text": ""}

    def read() -> None:
        assert p.stderr is not None
        while chunk := p.stderr.read(64):
            seen["text"] += chunk
            if m := re.findall(r"(\d+)/\d+ \[", seen["text"][-400:]):
                seen["done"] = int(m[-1])

    seen["thread"] = threading.Thread(target=read, daemon=True)
    seen["thread"].start()
    return seen


def _finish(p: subprocess.Popen, seen: dict, timeout_s: float) -> int:
    """Wait for the eval to exit and its progress reader to drain; its exit code."""
    code = p.wait(timeout=timeout_s)
    seen["thread"].join(30)
    assert p.stderr is not None
    p.stderr.close()
    return code


@pytest.fixture
def net() -> Iterator[Net]:
    n = Net()
    yield n
    n.close()


def test_a_node_in_another_namespace_shares_the_work_and_its_death_loses_nothing(net: Net, tmp_path: Path) -> None:
    """The scheduler, one worker and the driver on the base host; a second node on its own network
    namespace, joined over a veth link. The second node runs tasks, then is killed (SIGKILL)
    mid-suite: its tasks go to the first, and the results are the local run's, each world once."""
    base_ip = net.add_host("node2")  # 10.77.1.1, as node2 sees the base

    def in_base(args, **kw):
        return net.popen("base", args, **kw)

    c = Cluster(tmp_path, host=base_ip, popen=in_base)
    try:
        c.worker("w1")
        node2 = c.worker("w2", host="10.77.1.2", popen=lambda args, **kw: net.popen("node2", args, **kw))
        args = ["eval", "ci", "--worlds", "12", "--variant", "default"]
        local = run_fleet(*args, "--jobs", "2", "--out", str(tmp_path / "local"))  # first, on this host
        assert local.returncode == 0, local.stderr[-2000:]
        p = net.popen("base", [sys.executable, "-m", "fleet", *args, "--cluster", c.address, "--out",
                               str(tmp_path / "cluster")], cwd=ROOT, stdout=subprocess.DEVNULL,
                      stderr=subprocess.PIPE, text=True)
        seen = _watch_progress(p)
        wait_until(lambda: seen["done"] >= 4 or p.poll() is not None, 300, lambda: f"progress {seen}")
        assert p.poll() is None and seen["done"] < 9, f"the suite went too far before the node was killed: {seen}"
        node2.kill()
        assert _finish(p, seen, 300) == 0, seen["text"][-3000:]
    finally:
        c.close()
    assert _table(tmp_path / "cluster" / "results.csv") == _table(tmp_path / "local" / "results.csv")
    info = json.loads((tmp_path / "cluster" / "eval.json").read_text())["cluster"]
    by = info["tasks_by_worker"]
    assert sum(by.values()) == 12 and len(by) == 2, info  # both nodes ran tasks, every world once
    assert any(w.startswith("tcp://10.77.1.2:") for w in by)
    assert [w.rpartition(":")[0] for w in info["workers_lost"]] == ["tcp://10.77.1.2"], info
    assert info["retried"] >= 1, info  # what it was running when it died ran again on the other node


def test_a_task_that_raises_is_its_row_and_a_failed_run_ships_its_files() -> None:
    """remote_run, the worker's side, called here: a run that raises becomes an error row naming its
    world and variant; a failed run's files come back as bytes, under the path --out would have."""
    from evaluate.cluster import remote_run
    from evaluate.runner import Task

    row, files, worker = remote_run(Task(suite="no-such-suite", seed=2, index=7, variant="v", sets=(), out="/x"))
    assert row["end_reason"] == "error" and row["world"] == "7" and row["variant"] == "v"
    assert "run failed: KeyError" in str(row["error"]) and files == {} and worker == ""
    row, files, _ = remote_run(Task(suite="ci", seed=2, index=0, variant="default", sets=(), out="/x",
                                    time_limit_s=1.0))
    assert row["success"] is False
    assert sorted(files) == ["failures/default/dense-s2-w0-n1.mcap", "failures/default/dense-s2-w0-n1.toml"]
    toml = files["failures/default/dense-s2-w0-n1.toml"]
    assert toml.startswith(b"# fleet eval failure: suite ci, variant default, world 0")
    assert files["failures/default/dense-s2-w0-n1.mcap"][:8] == b"\x89MCAP0\r\n"


def test_a_sweep_is_a_grid_of_variants_with_its_own_report(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    r = run_fleet("eval", "ci", "--worlds", "2", "--seeds", "2..3", "--sweep", "follower.k1_ps=0.5,1",
                  "--sweep", "limits.delay_s=0.1,0.3", "--time-limit", "20", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader((out / "results.csv").read_text().splitlines()))
    names = {"k1_ps=0.5,delay_s=0.1", "k1_ps=0.5,delay_s=0.3", "k1_ps=1,delay_s=0.1", "k1_ps=1,delay_s=0.3"}
    assert {row["variant"] for row in rows} == names
    assert len(rows) == 2 * 2 * 4 and {row["seed"] for row in rows} == {"2", "3"}
    info = json.loads((out / "eval.json").read_text())
    assert info["seeds"] == [2, 3] and info["sweep"]["k1_ps=1,delay_s=0.3"] == {"follower.k1_ps": "1",
                                                                                 "limits.delay_s": "0.3"}
    report = (out / "report.md").read_text()
    assert "## Sweep" in report and "### `limits.delay_s`" in report and "(seeds 2..3)" in report
    for key in ("follower.k1_ps", "limits.delay_s"):
        assert (out / f"sweep_{key}.png").stat().st_size > 1000
    # every run's parameters are what its variant says: the two delays give two different runs
    by = {(row["variant"], row["seed"], row["world"]): row for row in rows}
    assert any(by[("k1_ps=1,delay_s=0.1", s, w)]["goal_distance_m"] != by[("k1_ps=1,delay_s=0.3", s, w)][
        "goal_distance_m"] for s in ("2", "3") for w in ("0", "1"))
    bad = run_fleet("eval", "ci", "--sweep", "follower.k1_ps", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "give KEY=V1,V2" in bad.stderr
    bad = run_fleet("eval", "ci", "--sweep", "follower.nope=1,2", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 1 and "nope" in bad.stderr
