"""``fleet up``: start the world, the recorder and one agent process per robot; wait; stop; summarise.

The world starts first and the rest only once it listens (it writes a ready file), so a world
that cannot bind or reach its robots starts nothing else, and its own error line is what the
operator reads. While the run goes, ``fleet.monitor`` prints warnings as they happen and, on a
terminal, a live status line.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleet.linklog import LinkLog, world_env
from fleet.rundir import RUN_FILE
from schemas.config import Scenario
from schemas.errors import FleetError
from transport.bus import StopFlag, free_port

log = logging.getLogger("fleet.up")
PR_SET_PDEATHSIG = 1
READY_FILE = ".world-ready"
START_TIMEOUT_S = 90.0
"""How long the world may take to listen (the arcos backend first connects every robot)."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM if the launcher dies, so a killed launcher leaves no orphans."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _spawn(name: str, args: list[str], logs: Path, append: bool = False,
           secret: tuple[Any, str] | None = None, link_log: list[LinkLog] | None = None) -> subprocess.Popen[bytes]:
    """Start ``fleet ARGS``; ``secret``: (the run's ``transport.handover.Handover``, the zenoh config) handed to
    this child alone, by its pid, once it asks. ``link_log``: the child's output reaches its log through a
    ``fleet.linklog.LinkLog`` (appended there), which counts the connections zenoh refused."""
    if secret is not None:
        args = [*args, "--zenoh-config-from", secret[0].name]
    cmd = [sys.executable, "-m", "fleet", *args]
    err = open(logs / f"{name}.log", "ab" if append else "wb")  # noqa: SIM115 - handed to the child, closed by the OS
    log.debug("start %s: %s", name, " ".join(cmd))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if link_log is not None:
        env = world_env(env)
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err if link_log is None else subprocess.PIPE,
                         stderr=err if link_log is None else subprocess.STDOUT, env=env,
                         preexec_fn=_die_with_parent if sys.platform == "linux" else None)
    if link_log is not None:
        link_log.append(LinkLog(p.stdout, err).start())
    if secret is not None:
        secret[0].register(p.pid, secret[1])
    return p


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


def _exit_text(rc: int | None) -> str:
    """'exited with 1' or 'was killed by SIGKILL'."""
    if rc is not None and rc < 0:
        with contextlib.suppress(ValueError):
            return f"was killed by {signal.Signals(-rc).name}"
    return f"exited with {rc}"


def _recover_log(lc: Launch, rc: int | None) -> dict[str, object]:
    """The recorder died: salvage ``run.mcap`` in place (the damaged file is kept beside it)."""
    from replay.recover import recover

    log_path = lc.out / "run.mcap"
    info: dict[str, object] = {"complete": False, "recorder": _exit_text(rc)}
    if not log_path.exists():
        return {**info, "recovered_messages": 0}
    broken = log_path.with_name("run.broken.mcap")
    log_path.replace(broken)
    try:
        with open(log_path, "wb") as f:
            s = recover(broken, f)
    except FleetError as exc:
        return {**info, "recovered_messages": 0, "error": str(exc)}
    return {**info, "recovered_messages": s.messages, "damaged_chunks": s.bad_chunks, "damaged_file": str(broken)}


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


def _observers(lc: Launch, endpoint: str) -> dict[str, subprocess.Popen[bytes]]:
    """The recorder (which also serves the live view) or, without recording, a ``fleet view``."""
    live = ["--foxglove", lc.foxglove] if lc.foxglove else []
    logs, common = lc.out / "logs", ["--ns", lc.ns]
    if lc.record:
        rec_args = ["record", "--out", str(lc.out / "run.mcap"), "--connect", endpoint, "--nice", "10", "--force",
                    *common, *live, *_config(lc, "recorder")]
        return {"recorder": _spawn("recorder", rec_args, logs, secret=_secret(lc, "recorder"))}
    if lc.foxglove:
        return {"view": _spawn("view", ["view", "--connect", endpoint, "--until-end", *common, *live,
                                        *_config(lc, "viewer")], logs, secret=_secret(lc, "viewer"))}
    return {}


def error_line(log_file: Path) -> str:
    """The line a process's log blames: its last ``fleet: error:`` line, else its last line."""
    try:
        lines = log_file.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no log)"
    errors = [ln.split("fleet: error: ", 1)[1] for ln in lines if "fleet: error: " in ln]
    if errors:
        return errors[-1]
    return lines[-1] if lines else "(empty log)"


@dataclass
class Launch:
    """What ``up`` needs beyond the scenario."""

    scn_path: str
    out: Path
    clock: str
    seed: int
    ns: str
    listen: str = ""
    connect: str = ""
    record: bool = True
    plot: bool = True
    extra_world: list[str] = field(default_factory=list)
    monitor: bool = True
    agent_args: dict[str, list[str]] = field(default_factory=dict)
    foxglove: str = ""
    """HOST:PORT: serve the run live over the Foxglove WebSocket protocol (from the recorder, or a
    ``fleet view`` process without recording)."""
    zenoh_config: str = ""  # one zenoh config file for every process
    secure: str = ""  # a fleet secure init directory: each process gets its role's config
    security: str = ""
    """per-run (credentials made for this run, the default), secure-dir (--secure DIR), zenoh-config or open."""
    credentials: Any = None
    """per-run: the run's ``fleet.secure.RunCredentials``, in memory; each process is handed its role's."""
    handover: Any = None
    """per-run: the ``transport.handover.Handover`` that hands them over (``up`` opens it)."""
    restart: str = "never"
    """never, on-failure (an agent that exits non-zero) or always (an agent that exits at all, before the world)."""
    restart_limit: int = 5
    """Restarts of one agent at most; the wait before the k-th is RESTART_FIRST_S * 2^(k-1), at most RESTART_MAX_S."""


RECORDER_FINISH_S = 300.0
"""How long a recorder still writing after the world ended is waited for (a loaded machine's final rewrite of a
long log), past the 15 s every process gets, before it is stopped and its log recovered."""
RESTART_POLICIES = ("never", "on-failure", "always")
RESTART_FIRST_S = 0.5
RESTART_MAX_S = 8.0


class Restarter:
    """The restart policy for the agents of a run: who exited, when each comes back, how often it did."""

    def __init__(self, lc: Launch, agents: dict[str, list[str]]) -> None:
        self.lc, self.agents = lc, agents  # robot id -> its agent's arguments (without test hooks)
        self.count: dict[str, int] = dict.fromkeys(agents, 0)
        self.due: dict[str, float] = {}

    def exited(self, name: str, rc: int, now: float) -> str:
        """Note that agent ``name`` exited with ``rc``; returns what the warning line should add."""
        wanted = self.lc.restart == "always" or (self.lc.restart == "on-failure" and rc != 0)
        if name not in self.agents or not wanted:
            return ""
        if self.count[name] >= self.lc.restart_limit:
            return f"; not restarted: {self.count[name]} restarts already (--restart-limit {self.lc.restart_limit})"
        wait = min(RESTART_MAX_S, RESTART_FIRST_S * 2 ** self.count[name])
        self.due[name] = now + wait
        return f"; restarting it in {wait:.1f} s (restart {self.count[name] + 1} of at most {self.lc.restart_limit})"

    def respawn(self, procs: dict[str, subprocess.Popen[bytes]], now: float) -> list[str]:
        """Start every agent whose wait is over; returns their names."""
        ready = [n for n, t in self.due.items() if t <= now]
        for name in ready:
            del self.due[name]
            self.count[name] += 1
            procs[name] = _spawn(name, self.agents[name], self.lc.out / "logs", append=True,
                                 secret=_secret(self.lc, f"agent-{name}"))
            print(f"fleet up: {name}'s agent restarted (restart {self.count[name]}); it asks the world for its "
                  f"config and rejoins", file=sys.stderr, flush=True)
        return ready


def _secret(lc: Launch, role: str) -> tuple[Any, str] | None:
    """Per-run credentials: the hand-over and the zenoh config a process of ``role`` is handed (else None)."""
    return (lc.handover, lc.credentials.config(role)) if lc.credentials is not None else None


def _config(lc: Launch, role: str) -> list[str]:
    """``--zenoh-config FILE`` for a process of ``role`` (world, recorder, agent-r1, viewer), or nothing."""
    if lc.secure:
        from fleet.secure import role_file

        return ["--zenoh-config", role_file(Path(lc.secure), role)]
    return ["--zenoh-config", lc.zenoh_config] if lc.zenoh_config else []


def _world_args(lc: Launch, endpoint: str) -> list[str]:
    args = ["world", lc.scn_path, "--clock", lc.clock, "--seed", str(lc.seed), "--summary",
            str(lc.out / "world.json"), "--ns", lc.ns, "--ready-file", str(lc.out / READY_FILE), *lc.extra_world]
    args += ["--connect", lc.connect, "--mode", "peer"] if lc.connect else ["--listen", endpoint]
    # secured: a world that listens is the fleet's router (it checks everyone); one that joins a router is a world
    args += _config(lc, "world" if lc.connect else "router")
    if lc.record:
        args += ["--wait-for", "recorder"]
    return args


def _wait_listening(world: subprocess.Popen[bytes], lc: Launch, stop: StopFlag) -> bool:
    """Block until the world listens (True) or a stop arrives (False).

    Raises:
        FleetError: the world exited first (its own error line is the message) or took too long.
    """
    ready = lc.out / READY_FILE
    deadline = time.monotonic() + START_TIMEOUT_S
    while not ready.exists():
        if world.poll() is not None:
            raise FleetError(f"world {_exit_text(world.returncode)} before the run started: "
                             f"{error_line(lc.out / 'logs' / 'world.log')}")
        if stop:
            return False
        if time.monotonic() > deadline:
            raise FleetError(f"world did not start listening within {START_TIMEOUT_S:.0f} s: "
                             f"see {lc.out / 'logs' / 'world.log'}")
        time.sleep(0.02)
    return True


def _watch(procs: dict[str, subprocess.Popen[bytes]], lc: Launch, stop: StopFlag, mon: object,
           restarter: Restarter) -> None:
    """Wait for the world to end, reporting processes that exit early (and restarting agents as the policy
    says); then give the rest 15 s."""
    reported: set[str] = set()
    while procs["world"].poll() is None and not stop:
        time.sleep(0.05)
        if mon is not None:
            mon.poll()  # type: ignore[attr-defined]
        for name, p in procs.items():
            rc = p.poll()
            if name != "world" and name not in reported and rc is not None and (rc != 0 or lc.restart == "always"):
                reported.add(name)
                line = error_line(lc.out / "logs" / f"{name}.log")
                print(f"fleet up: warning: {name} {_exit_text(rc)}: {line}"
                      + ("; the run goes on, the log will be recovered" if name == "recorder" else "")
                      + restarter.exited(name, rc, time.monotonic()), file=sys.stderr, flush=True)
        reported.difference_update(restarter.respawn(procs, time.monotonic()))
    grace = time.monotonic() + 15.0
    while any(p.poll() is None for p in procs.values()) and time.monotonic() < grace and not stop:
        time.sleep(0.05)
    rec = procs.get("recorder")
    if rec is not None and rec.poll() is None:  # still writing its log (the final rewrite): data, so wait for it
        print("fleet up: waiting for the recorder to finish its log", file=sys.stderr, flush=True)
        deadline = time.monotonic() + RECORDER_FINISH_S
        while rec.poll() is None and time.monotonic() < deadline and not stop:
            time.sleep(0.05)


def _start_monitor(endpoint: str, lc: Launch, scn: Scenario) -> object:
    if not lc.monitor:
        return None
    from fleet.monitor import Monitor

    try:
        cfg = _config(lc, "viewer")
        return Monitor(endpoint, lc.ns, scn, live=sys.stderr.isatty(), config_file=cfg[1] if cfg else "",
                       config_json=lc.credentials.config("viewer") if lc.credentials is not None else "")
    except FleetError as exc:
        print(f"fleet up: warning: no live monitor: {exc}", file=sys.stderr)
        return None


def _announce(scn: Scenario, endpoint: str, lc: Launch) -> None:
    run = {"endpoint": endpoint, "ns": lc.ns, "pid": os.getpid(), "scenario": scn.name, "clock": lc.clock}
    if lc.secure or lc.credentials is not None:  # fleet formation set --out DIR uses its operator config
        run["secure"] = str(Path(lc.secure or lc.credentials.dir).resolve())
    (lc.out / RUN_FILE).write_text(json.dumps(run, indent=1) + "\n")
    steer = f"fleet formation set NAME --out {lc.out}"
    print(f"fleet up: {scn.name} ({lc.clock}, seed {lc.seed}) on {endpoint}, namespace {lc.ns}, into {lc.out}/",
          file=sys.stderr, flush=True)
    print(f"fleet up: steer it with: {steer}", file=sys.stderr, flush=True)


AGENT_PSS_MB = 55.0
"""Memory of one agent process (proportional set size), measured: 60 agents, world and recorder
took 3.1 GB together (benchmarks/scale_realtime.py); about 50 MB an agent."""


def _available_mb() -> float | None:
    """MemAvailable of /proc/meminfo [MB], or None where there is none."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_capacity(n_robots: int, available_mb: float | None = None) -> None:
    """Refuse a fleet whose agent processes would not fit in this machine's memory.

    Raises:
        FleetError: ``n_robots`` agents of ``AGENT_PSS_MB`` each need more than 80 % of what is available.
    """
    avail = _available_mb() if available_mb is None else available_mb
    if avail is None:
        return
    need, fits = n_robots * AGENT_PSS_MB, int(0.8 * avail / AGENT_PSS_MB)
    if n_robots > fits:
        raise FleetError(f"{n_robots} robots: fleet up starts one agent process per robot, about "
                         f"{AGENT_PSS_MB:.0f} MB each ({need / 1024:.1f} GB), and this machine has "
                         f"{avail / 1024:.1f} GB available: room for {fits}. Run fewer robots, or the whole "
                         f"fleet in one process with fleet eval")


def up(scn: Scenario, lc: Launch, stop: StopFlag) -> dict[str, object]:
    """Run a whole fleet; returns the summary that is also written to ``lc.out/summary.json``.

    ``lc.foxglove`` (``HOST:PORT``) serves the run live over the Foxglove WebSocket protocol: from
    the recorder (which derives the ``/viz`` channels anyway), or from a ``fleet view`` process
    without recording.

    Raises:
        FleetError: a process failed to start or the world failed.
    """
    check_capacity(len(scn.robots))
    logs = lc.out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    tls = lc.secure or lc.credentials is not None
    endpoint = lc.connect or lc.listen or f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_port()}"
    if lc.foxglove:  # a live viewer needs its layout now; it is made again from the log at the end
        _write_layout(lc.out, scn, lc.ns, recorded=False)
    t0 = time.monotonic()
    if lc.credentials is not None:
        from transport.handover import Handover

        lc.handover = Handover()
    world_role = "world" if lc.connect else "router"  # a world that listens is the fleet's router
    links: list[LinkLog] = []
    procs: dict[str, subprocess.Popen[bytes]] = {
        "world": _spawn("world", _world_args(lc, endpoint), logs, secret=_secret(lc, world_role), link_log=links)}
    mon, restarter = None, Restarter(lc, {})
    try:
        if _wait_listening(procs["world"], lc, stop):
            if lc.credentials is not None:  # the world read it when its session opened; no one else may
                lc.credentials.forget_dictionary()
            _announce(scn, endpoint, lc)
            procs.update(_observers(lc, endpoint))
            agents = {r.id: ["agent", "--id", r.id, "--connect", endpoint, "--ns", lc.ns,
                             *_config(lc, f"agent-{r.id}")] for r in scn.robots}
            for rid, args in agents.items():
                procs[rid] = _spawn(rid, [*args, *lc.agent_args.get(rid, [])], logs, secret=_secret(lc, f"agent-{rid}"))
            restarter = Restarter(lc, agents)  # a restarted agent runs without the test hooks
            mon = _start_monitor(endpoint, lc, scn)
            _watch(procs, lc, stop, mon, restarter)
    finally:
        if mon is not None:
            mon.close()  # type: ignore[attr-defined]
        _stop_all(procs, 5.0)
        for link in links:
            link.join()  # the world's last lines are in its log before anything reads it
        if lc.handover is not None:
            lc.handover.close()
    return _finish(scn, lc, procs, endpoint, time.monotonic() - t0, stop, mon, restarter, links[0])


_AGENT_DROPS = re.compile(r"agent (\S+) dropped (\d+) bad, (\d+) out-of-window and (\d+) mislabelled messages")
_AGENT_AGAIN = re.compile(r"agent (\S+) answered (\d+) ticks again \((\d+) from a fresh start\) and went past (\d+) "
                          r"missing ticks")


def _drops(scn: Scenario, lc: Launch, summary: dict[str, object]) -> dict[str, object]:
    """What every process dropped: the world's bad messages (its summary) and each agent's, from the line its
    log ends with when it dropped any (an agent that restarted: the sum over its lives)."""
    agents: dict[str, dict[str, int]] = {}
    for r in scn.robots:
        path = lc.out / "logs" / f"{r.id}.log"
        text = path.read_text(encoding="utf-8", errors="replace") if path.exists() else ""
        for pattern, names in ((_AGENT_DROPS, ("bad", "out_of_window", "mislabelled")),
                               (_AGENT_AGAIN, ("answered_again", "fresh_starts", "gaps"))):
            for m in pattern.finditer(text):
                got = agents.setdefault(m.group(1), {"bad": 0, "out_of_window": 0, "mislabelled": 0})
                for k, v in zip(names, m.groups()[1:], strict=True):
                    got[k] = got.get(k, 0) + int(v)
    total = sum(d["bad"] + d["out_of_window"] + d["mislabelled"] for d in agents.values())
    world = summary.get("bad_messages") or 0
    return {"world_bad_messages": world, "agents": agents, "total": total + int(world)}  # type: ignore[arg-type]


def _finish(scn: Scenario, lc: Launch, procs: dict[str, subprocess.Popen[bytes]], endpoint: str, wall_s: float,
            stop: StopFlag, mon: object, restarter: Restarter, link_log: LinkLog) -> dict[str, object]:
    """Collect the world's summary, add the launcher's part, plot, write summary.json."""
    summary_file = lc.out / "world.json"
    if summary_file.exists():
        summary: dict[str, object] = json.loads(summary_file.read_text())
    elif stop:
        summary = {"scenario": scn.name, "success": False, "end_reason": "interrupted", "sim_s": 0.0, "ticks": 0,
                   "collisions": 0, "min_clearance_m": None, "formation_rms_m": None, "faults": 0}
    else:  # the world died: what is known still makes a summary, and the run fails (exit 3)
        last = error_line(lc.out / "logs" / "world.log")
        log.error("world %s and wrote no summary (last log line: %s)", _exit_text(procs["world"].returncode), last)
        summary = {"scenario": scn.name, "success": False, "end_reason": "world-died", "sim_s": None, "ticks": None,
                   "collisions": None, "min_clearance_m": None, "formation_rms_m": None, "faults": None,
                   "world": _exit_text(procs["world"].returncode), "world_last_log_line": last}
    summary["interrupted"] = bool(summary.get("interrupted")) or bool(stop)
    if summary["interrupted"]:
        summary["end_reason"] = "interrupted"
    summary.update({
        "world_pid": procs["world"].pid,
        "agent_pids": {r.id: procs[r.id].pid for r in scn.robots if r.id in procs},
        "recorder_pid": procs["recorder"].pid if "recorder" in procs else None,
        "exit_codes": {n: p.returncode for n, p in procs.items()},
        "wall_s": round(wall_s, 3),
        "endpoint": endpoint,
        "log": str(lc.out / "run.mcap") if "recorder" in procs else None,
        "security": lc.security or None,
    })
    summary["drops"] = _drops(scn, lc, summary)
    summary["connections"] = link_log.counts()  # zenoh's, at the world: links it accepted, attempts it turned away
    if lc.handover is not None:  # per-run credentials: handed to each process by its pid; refused to any other
        summary["credentials"] = {"handed": lc.handover.handed, "refused": lc.handover.refused}
    if lc.restart != "never":
        summary["restarts"] = {"policy": lc.restart, "limit": lc.restart_limit, "by_agent": restarter.count}
    if mon is not None:
        summary["warnings"] = mon.warnings  # type: ignore[attr-defined]
    if lc.security == "open":
        summary.setdefault("warnings", [])
        summary["warnings"].insert(0, "run with --open: no authentication or access control")  # type: ignore[union-attr]
    rec = procs.get("recorder")
    if rec is not None:
        summary["recording"] = {"complete": True} if rec.returncode == 0 else _recover_log(lc, rec.returncode)
    summary["layout"] = str(_write_layout(lc.out, scn, lc.ns, "recorder" in procs))
    if lc.plot and "recorder" in procs and (lc.out / "run.mcap").exists():
        from replay.plot import plot_run  # matplotlib only loads when a plot is asked for

        plot_run(lc.out / "run.mcap", lc.out / "trajectories.png")
        summary["plot"] = str(lc.out / "trajectories.png")
    (lc.out / READY_FILE).unlink(missing_ok=True)
    (lc.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
