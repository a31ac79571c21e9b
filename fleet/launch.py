"""``fleet up``: start the world, the recorder and one agent process per robot; wait; stop; summarise."""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fleet.bus import StopFlag, free_port
from schemas.config import Scenario
from schemas.errors import FleetError

log = logging.getLogger("fleet.up")
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM if the launcher dies, so a killed launcher leaves no orphans."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _spawn(name: str, args: list[str], logs: Path) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "fleet", *args]
    err = open(logs / f"{name}.log", "wb")  # noqa: SIM115 - handed to the child, closed by the OS
    log.debug("start %s: %s", name, " ".join(cmd))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err, env=env,
                            preexec_fn=_die_with_parent if sys.platform == "linux" else None)


def _stop_all(procs: dict[str, subprocess.Popen[bytes]], grace_s: float) -> None:
    """SIGTERM what still runs, wait ``grace_s``, then SIGKILL the rest."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _write_layout(out: Path, scn: Scenario, ns: str, recorded: bool) -> Path:
    """The Foxglove layout made for this run, beside run.mcap (from the log, else from the scenario)."""
    from replay.layout import layout_for_log, layout_for_scenario

    log_file = out / "run.mcap"
    try:
        layout = layout_for_log(log_file) if recorded and log_file.exists() else layout_for_scenario(scn, ns)
    except FleetError as exc:
        log.warning("layout from the log failed (%s); made from the scenario instead", exc)
        layout = layout_for_scenario(scn, ns)
    path = out / "layout.json"
    path.write_text(json.dumps(layout, indent=1) + "\n")
    return path


def _observers(out: Path, endpoint: str, common: list[str], record: bool,
               foxglove: str) -> dict[str, subprocess.Popen[bytes]]:
    """The recorder (which also serves the live view) or, without recording, a ``fleet view``."""
    live = ["--foxglove", foxglove] if foxglove else []
    logs = out / "logs"
    if record:
        rec_args = ["record", "--out", str(out / "run.mcap"), "--connect", endpoint, "--nice", "10", *common, *live]
        return {"recorder": _spawn("recorder", rec_args, logs)}
    if foxglove:
        return {"view": _spawn("view", ["view", "--connect", endpoint, "--until-end", *common, *live], logs)}
    return {}


def up(scn_path: str, scn: Scenario, out: Path, clock: str, seed: int, listen: str, connect: str,
       ns: str, record: bool, plot: bool, stop: StopFlag, extra_world: list[str] | None = None,
       foxglove: str = "") -> dict[str, object]:
    """Run a whole fleet; returns the summary that is also written to ``out/summary.json``.

    ``foxglove`` (``HOST:PORT``) serves the run live over the Foxglove WebSocket protocol: from the
    recorder (which derives the ``/viz`` channels anyway), or from a ``fleet view`` process
    without recording.

    Raises:
        FleetError: a process failed to start or the world failed.
    """
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    endpoint = connect or listen or f"tcp/127.0.0.1:{free_port()}"
    common = ["--ns", ns]
    world_args = ["world", scn_path, "--clock", clock, "--seed", str(seed), "--summary", str(out / "world.json"),
                  *common, *(extra_world or [])]
    world_args += ["--connect", connect, "--mode", "peer"] if connect else ["--listen", endpoint]
    if record:
        world_args += ["--wait-for", "recorder"]
    if foxglove:  # a live viewer needs its layout now; it is made again from the log at the end
        _write_layout(out, scn, ns, recorded=False)
    t0 = time.monotonic()
    procs: dict[str, subprocess.Popen[bytes]] = {"world": _spawn("world", world_args, logs)}
    procs.update(_observers(out, endpoint, common, record, foxglove))
    for r in scn.robots:
        procs[r.id] = _spawn(r.id, ["agent", "--id", r.id, "--connect", endpoint, *common], logs)
    try:
        while procs["world"].poll() is None and not stop:
            time.sleep(0.05)
            crashed = [n for n, p in procs.items() if p.poll() not in (None, 0) and n != "world"]
            if crashed and any(n == "recorder" for n in crashed):
                raise FleetError(f"recorder exited with {procs['recorder'].returncode}: see {logs / 'recorder.log'}")
        grace = time.monotonic() + 15.0
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < grace and not stop:
            time.sleep(0.05)
    finally:
        _stop_all(procs, 5.0)
    wall_s = time.monotonic() - t0
    world_rc = procs["world"].returncode
    summary_file = out / "world.json"
    if not summary_file.exists():
        tail = (logs / "world.log").read_text(errors="replace").strip().splitlines()[-3:]
        raise FleetError(f"world exited with {world_rc} and wrote no summary: " + " | ".join(tail))
    summary: dict[str, object] = json.loads(summary_file.read_text())
    summary["interrupted"] = bool(summary.get("interrupted")) or bool(stop)
    summary.update({
        "world_pid": procs["world"].pid,
        "agent_pids": {r.id: procs[r.id].pid for r in scn.robots},
        "recorder_pid": procs["recorder"].pid if record else None,
        "exit_codes": {n: p.returncode for n, p in procs.items()},
        "wall_s": round(wall_s, 3),
        "endpoint": endpoint,
        "log": str(out / "run.mcap") if record else None,
    })
    summary["layout"] = str(_write_layout(out, scn, ns, record))
    if plot and record:
        from replay.plot import plot_run  # matplotlib only loads when a plot is asked for

        plot_run(out / "run.mcap", out / "trajectories.png")
        summary["plot"] = str(out / "trajectories.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
