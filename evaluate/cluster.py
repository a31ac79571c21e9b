"""``fleet eval --cluster ADDRESS``: every run a task on a Dask cluster, results back at the driver.

Dask (``distributed``), not Ray: a run is one pure Python function call of about a second on a
task of a few hundred bytes, which is what Dask's scheduler is built for (a few hundred
microseconds of overhead per task, measured in benchmarks/cluster.py). Dask is pure Python, a
small wheel with no daemons to install, and a worker is one ``dask worker ADDRESS`` on any
machine that has this project installed. It reschedules the tasks of a worker that died, and
recomputes results that were lost with it, without any code here. Ray would bring a 100 MB
runtime, a raylet and an object store per node for the same scheduling.

Each task is ``remote_run(task)`` on a worker. It runs ``evaluate.runner.run_task`` with its
artifacts (a failed run's scenario file and MCAP) written to a temporary directory on the worker,
and returns the row, those files as bytes, and the worker's address. The driver writes the files
under its own ``--out``, so nothing needs a shared filesystem. Rows come back in task order and are
the rows a local run gives, byte for byte apart from ``wall_s``. A task that raises becomes an
error row naming its world and variant, and the other tasks go on. A task whose worker died too
often (Dask's ``allowed-failures``) is an error row too.

Before any task runs, every worker's code is checked against the driver's (a digest of the
project's sources): a worker running other code would give other numbers.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit

import msgspec

from evaluate.runner import Task, error_row, run_task
from schemas.errors import FleetError

ENV_ADDRESS = "DASK_SCHEDULER_ADDRESS"
"""Where ``--cluster auto`` finds the scheduler."""
CONNECT_TIMEOUT_S = 20.0
PACKAGES = ("schemas", "fleetmath", "transport", "world", "arcos", "pioneer_fleet", "agents", "engine", "nodes",
            "replay", "fleet", "evaluate")
"""The project's packages, whose sources make the code digest."""


class ClusterStats(msgspec.Struct, kw_only=True):
    """What the cluster did: tasks per worker, tasks retried after a worker was lost, workers lost."""

    address: str
    tasks_by_worker: dict[str, int] = msgspec.field(default_factory=dict)
    retried: int = 0
    workers_lost: list[str] = msgspec.field(default_factory=list)
    interrupted: bool = False


def code_digest() -> str:
    """SHA-256 of the project's Python sources (path and bytes of every .py file, sorted)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def remote_run(task: Task) -> tuple[dict[str, object], dict[str, bytes], str]:
    """One run on a worker: (row, artifacts as {path under --out: bytes}, the worker's address)."""
    from distributed import get_worker

    with tempfile.TemporaryDirectory(prefix="fleet-eval-") as tmp:
        try:
            row = run_task(msgspec.structs.replace(task, out=tmp))
        except Exception as exc:  # one world's failure is its row; the other tasks go on
            row = error_row(task.suite, task.world_id or str(task.index), task.variant, task.file,
                            f"run failed: {type(exc).__name__}: {exc}")
        base = Path(tmp)
        files = {str(p.relative_to(base)): p.read_bytes() for p in sorted(base.rglob("*")) if p.is_file()}
    try:
        worker = get_worker().address
    except ValueError:  # called outside a worker (tests, a debugger)
        worker = ""
    return row, files, worker


def resolve_address(address: str) -> str:
    """``auto`` -> $DASK_SCHEDULER_ADDRESS; anything else as given (``tcp://HOST:PORT``)."""
    if address != "auto":
        return address
    env = os.environ.get(ENV_ADDRESS, "")
    if not env:
        raise FleetError(f"--cluster auto: {ENV_ADDRESS} is not set (give --cluster tcp://HOST:PORT)")
    return env


def _refused(address: str) -> str:
    """Why nothing listens at a ``tcp://HOST:PORT`` (the OS refuses at once; Dask's client would retry for
    CONNECT_TIMEOUT_S before saying so, and that long again after a probe that timed out), or "" if
    something may: then Dask's own connect decides."""
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        return ""
    if parts.scheme != "tcp" or not parts.hostname or port is None:
        return ""
    try:
        with socket.create_connection((parts.hostname, port), timeout=CONNECT_TIMEOUT_S):
            return ""
    except ConnectionRefusedError:
        return "connection refused"
    except TimeoutError:  # not Dask's connect after it: that would wait as long again
        return f"no answer in {CONNECT_TIMEOUT_S:g} s"
    except OSError:  # unreachable, unresolvable: left to Dask, which says so in its own words
        return ""


def connect(address: str):  # -> distributed.Client
    """A client of the scheduler at ``address``, its workers checked to run this code.

    Raises:
        FleetError: the extra is not installed, no scheduler answers, it has no workers, or a
            worker runs other code than the driver.
    """
    try:
        from distributed import Client
    except ImportError:
        raise FleetError("--cluster needs Dask: pip install -e '.[cluster]'") from None
    if why := _refused(address):
        raise FleetError(f"--cluster {address}: no Dask scheduler answers: {why}")
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise FleetError(f"--cluster {address}: no Dask scheduler answers: {exc}") from None
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        client.close()
        raise FleetError(f"--cluster {address}: the scheduler has no workers (start some: dask worker "
                         f"{address})") from None
    mine = code_digest()
    theirs = client.run(code_digest)
    other = sorted(w for w, d in theirs.items() if d != mine)
    if other:
        client.close()
        raise FleetError(f"--cluster {address}: worker(s) {', '.join(other)} run other code than this driver "
                         "(install the same pioneer-fleet tree on every node)")
    return client


@contextmanager
def _ctrl_c() -> Iterator[threading.Event]:
    """Ctrl-C sets the event instead of raising wherever the main thread is: raised inside one of Dask's
    blocking calls, a KeyboardInterrupt could leave its client waiting on its event loop for good (a
    Ctrl-C'd suite under load did not exit in 60 s). A second Ctrl-C raises as usual."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def on_sigint(signum, frame) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, old)


def _take(f, task: Task, out: Path, stats: ClusterStats) -> dict[str, object]:
    """A finished future's row; its files written under ``out``, its worker counted."""
    try:
        row, files, worker = f.result()
    except Exception as exc:  # e.g. KilledWorker: its worker died allowed-failures times
        row, files, worker = error_row(task.suite, task.world_id or str(task.index), task.variant, task.file,
                                       f"run failed on the cluster: {type(exc).__name__}: {exc}"), {}, ""
    for rel, data in files.items():
        p = out / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    if worker:
        stats.tasks_by_worker[worker] = stats.tasks_by_worker.get(worker, 0) + 1
    f.release()
    return row


def run_tasks_cluster(tasks: list[Task], address: str, out: Path,
                      on_progress: Callable[[int, int, int], None] | None = None,
                      ) -> tuple[list[dict[str, object] | None], ClusterStats]:
    """Run ``tasks`` on the cluster; their rows in task order (None: not run, after Ctrl-C) and what
    the cluster did. ``on_progress(done, running, retried)`` is called as tasks finish and
    about twice a second. Ctrl-C (looked at twice a second) cancels what has not finished and returns the rest.
    """
    from distributed import wait

    client = connect(address)
    stats = ClusterStats(address=address)
    rows: list[dict[str, object] | None] = [None] * len(tasks)
    prefix = f"fleet-eval-{secrets.token_hex(4)}"
    keys = [f"{prefix}-{i}" for i in range(len(tasks))]
    futures: list = []
    index: dict[str, int] = {}
    try:
        with _ctrl_c() as stop:
            futures = client.map(remote_run, tasks, key=keys, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            pending = set(futures)
            seen_on: dict[str, set[str]] = {}  # worker -> our keys it was running at the last look
            workers = set(client.scheduler_info()["workers"])
            while pending and not stop.is_set():
                try:
                    with client.as_current():
                        done, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
                except TimeoutError:  # the refresh tick of the progress line
                    done = set()
                for f in done:
                    rows[index[f.key]] = _take(f, tasks[index[f.key]], out, stats)
                now = set(client.scheduler_info()["workers"])
                for lost in sorted(workers - now):  # its running tasks go to another worker
                    stats.workers_lost.append(lost)
                    stats.retried += len({k for k in seen_on.get(lost, set()) if rows[index[k]] is None})
                workers = now
                processing = client.processing()
                seen_on = {w: {k for k in ks if str(k).startswith(prefix)} for w, ks in processing.items()}
                if on_progress is not None:
                    on_progress(sum(r is not None for r in rows), sum(len(v) for v in seen_on.values()), stats.retried)
            stats.interrupted = stop.is_set() and any(r is None for r in rows)
    except KeyboardInterrupt:  # a second Ctrl-C, or one before the handler was in place
        stats.interrupted = True
    finally:
        if stats.interrupted:
            client.cancel([f for f in futures if rows[index[f.key]] is None])
        client.close()
    return rows, stats
