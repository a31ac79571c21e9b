"""The ``fleet`` command: argparse subcommands dispatching to the world, agents, recorder and launcher."""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from fleet.argtypes import int_at_least, positive
from schemas.errors import EXIT_BROKEN_PIPE, EXIT_ERROR, EXIT_FAILED, EXIT_INTERRUPTED, FleetError
from transport.bus import DEFAULT_ENDPOINT, BusOptions, StopFlag

if TYPE_CHECKING:
    from schemas.config import Scenario

EPILOG = "Every process listens on or connects to loopback unless told otherwise."
LIVE_DEFAULT = "127.0.0.1:8765"


def _bus_args(p: argparse.ArgumentParser, mode: str, listen: bool) -> None:
    p.add_argument("--ns", default="fleet/default", help="key namespace of the fleet (default: %(default)s)")
    p.add_argument("--mode", default=mode, choices=("router", "peer", "client"),
                   help="zenoh mode (default: %(default)s)")
    if listen:
        p.add_argument("--listen", default="", help=f"endpoint to listen on (default: {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", default="",
                   help="endpoint to connect to" + ("" if listen else f" (default: {DEFAULT_ENDPOINT})"))
    p.add_argument("--zenoh-config", default="", metavar="FILE", help="zenoh JSON5 config file (TLS, auth, ...)")
    p.add_argument("--zenoh-config-from", default="", help=argparse.SUPPRESS)  # fleet up's hand-over (@NAME)


def _config_json(a: argparse.Namespace) -> str:
    """The config fleet up hands this process (``transport.handover``), or ''."""
    name = getattr(a, "zenoh_config_from", "")
    if not name:
        return ""
    from transport.handover import receive

    return receive(name)


def _bus(a: argparse.Namespace) -> BusOptions:
    listen = getattr(a, "listen", "")
    if hasattr(a, "listen"):  # a process that serves: listen by default, connect only if asked
        listens = (listen or ("" if a.connect else DEFAULT_ENDPOINT),)
        connects = (a.connect,) if a.connect else ()
    else:
        listens, connects = (), (a.connect or DEFAULT_ENDPOINT,)
    return BusOptions(mode=a.mode, listen=tuple(x for x in listens if x), connect=connects,
                      config_file=a.zenoh_config, ns=_ns(a.ns), config_json=_config_json(a))


def _ns(ns: str) -> str:
    from schemas.keys import check_ns

    try:
        return check_ns(ns)
    except ValueError as exc:
        raise FleetError(str(exc)) from None


def _kill_args(specs: list[str]) -> dict[str, list[str]]:
    """--kill-agent ID@TICK -> extra arguments per agent."""
    out = {}
    for spec in specs:
        rid, _, tick = spec.partition("@")
        if not tick.isdigit():
            raise FleetError(f"--kill-agent wants ID@TICK, not {spec!r}")
        out[rid] = ["--exit-at-tick", tick]
    return out


_positive = positive
_seed = int_at_least(0)


def _backend_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("sim", "arcos", "bridges"), default="sim",
                   help="sim: simulated Pioneers; arcos: P3-DX robots or MobileSim over ARCOS; bridges: one "
                        "`fleet bridge` per robot, each on its robot's host (default: %(default)s)")
    p.add_argument("--robot", action="append", default=[], metavar="ID=URL",
                   help="arcos: where robot ID is, once per robot: tcp://HOST:PORT or serial:///dev/DEVICE[?baud=N]")
    p.add_argument("--link-timeout", type=_positive, default=20.0, metavar="S",
                   help="arcos: wait this long for every robot's first ARCOS session (default: %(default)s)")


def _robot_specs(a: argparse.Namespace, scn: object) -> tuple[str, ...]:
    """The checked ``--robot`` specs (empty for the sim backend).

    Raises:
        FleetError: --robot without --backend arcos, or a bad, unknown, repeated or missing spec.
    """
    if a.backend != "arcos":
        if a.robot:
            raise FleetError("--robot needs --backend arcos")
        return ()
    from arcos.address import parse_robot_specs

    ids = tuple(r.id for r in scn.robots)  # type: ignore[attr-defined]
    parse_robot_specs(a.robot, ids, scn.name)  # type: ignore[attr-defined]
    return tuple(a.robot)


def _clock(a: argparse.Namespace, scn: object) -> str:
    """The clock to run (``schemas.runinfo.clock_for``: the arcos and bridges backends are realtime by nature)."""
    from schemas.runinfo import clock_for

    return clock_for(a.backend, a.clock, scn.clock)  # type: ignore[attr-defined]


def _verdict(s: dict) -> str:
    """SUCCESS / FAILED (why) / INTERRUPTED, for the one-line result."""
    if s.get("interrupted"):
        return "INTERRUPTED"
    if s["success"] and s["collisions"] == 0:
        return "success"
    why = []
    if not s["success"]:
        gd = s.get("goal_distance_m")
        why.append(f"goal not reached ({s.get('end_reason')}; leader {gd} m from the goal)"
                   if s.get("end_reason") == "duration" else f"goal not reached ({s.get('end_reason')})")
    if s["collisions"]:
        why.append(f"{s['collisions']} collision(s)")
    return "FAILED: " + ", ".join(why)


def _scenario(path: str) -> object:
    """The scenario file, decoded and with every controller it names found and its parameters checked:
    a bad one is one line (FILE:LINE: field ...) before any process starts."""
    from pioneer_fleet.registry import check_scenario
    from schemas.config import load_scenario

    scn = load_scenario(path)
    check_scenario(scn, Path(path).read_text(encoding="utf-8"), path)
    return scn


def _check_security_args(a: argparse.Namespace) -> None:
    """The ways to run fleet up, one at a time: per-run credentials (the default), --secure DIR, --zenoh-config
    FILE or --open.

    Raises:
        FleetError: two of them given, or a default-secured run that could not be.
    """
    given = [name for name, on in (("--secure DIR", a.secure), ("--zenoh-config FILE", a.zenoh_config),
                                   ("--open", a.open)) if on]
    if len(given) > 1:
        raise FleetError(f"give one of --secure DIR, --zenoh-config FILE and --open, not {' and '.join(given)}")
    if given:
        return
    if a.connect:
        raise FleetError("fleet up --connect joins a router it did not start, so it cannot make that fleet's "
                         "credentials: give --secure DIR (fleet secure init) or --open")
    if a.listen and not a.listen.startswith("tls/"):
        raise FleetError(f"--listen {a.listen}: fleet up is secured by default (mutual TLS), so it listens on "
                         f"tls/HOST:PORT; or give --open")


def _security_name(a: argparse.Namespace) -> str:
    """How the run is secured, for summary.json."""
    if a.open:
        return "open"
    if a.zenoh_config:
        return "zenoh-config"
    return "secure-dir" if a.secure else "per-run"


def _security(a: argparse.Namespace, scn: Scenario, ns: str, out: Path) -> tuple[str, Any]:
    """The credentials directory the run uses (--secure DIR) or, by default, the credentials fleet up makes
    for this run alone (``fleet.secure.RunCredentials``: in memory, its directory removed after the run).
    ``--open``: none, and a warning."""
    if a.secure:
        return a.secure, None
    if a.zenoh_config:
        return "", None
    if a.open:
        print("fleet up: warning: --open: no authentication or access control; any process that reaches the "
              "endpoint can steer this fleet", file=sys.stderr, flush=True)
        return "", None
    from fleet.secure import issue
    from transport.handover import harden

    harden()  # this process holds every role's credentials: no other process of its user may read it
    return "", issue(scn, ns, out / "credentials")  # the CA's key is never written: nothing more is signed


def _truth_line(truth: dict) -> str:
    """summary.json's truth block (odometry that errs) in one line."""
    worst = max(truth["odometry_error_max_m"].values(), default=0.0)
    return (f"  (believed; in truth: goal {'reached' if truth['goal_reached'] else 'missed'} at "
            f"{truth['goal_distance_m']} m, min clearance {truth['min_clearance_m']} m, formation RMS "
            f"{truth['formation_rms_m']} m (whole run {truth['formation_rms_run_m']} m); odometry error at "
            f"worst {worst} m)")


def _print_up(name: str, s: dict, out: Path) -> None:
    """A run's outcome in a line (and the truth's when odometry erred), then where its files are."""
    faults = s.get("faults_by_kind") or {}
    print(f"{name}: {_verdict(s)} in {s['sim_s']} s sim ({s['wall_s']} s wall, "
          f"{s['ticks']} ticks), collisions {s['collisions']}, min clearance {s['min_clearance_m']} m, "
          f"formation RMS {s['formation_rms_m']} m (last 10 s; whole run {s.get('formation_rms_run_m')} m), "
          f"faults {s['faults']}" + (f" ({', '.join(f'{k} {v}' for k, v in faults.items())})" if faults else ""))
    if truth := s.get("truth"):  # odometry that errs: the figures above are the fleet's belief
        print(_truth_line(truth))
    print(f"summary: {out / 'summary.json'}" + (f"  plot: {s['plot']}" if s.get("plot") else "")
          + (f"  log: {s['log']}" if s.get("log") else ""))


def cmd_up(a: argparse.Namespace) -> int:
    from fleet.launch import Launch, check_capacity, up
    from fleet.rundir import claim, default_out, point_latest

    scn = _scenario(a.scenario)
    check_capacity(len(scn.robots))  # before the run directory is claimed
    _check_security_args(a)
    if a.backend == "bridges":
        raise FleetError("fleet up does not start bridges: run fleet world SCENARIO --backend bridges, and on each "
                         "robot's host fleet bridge SCENARIO --robot ID=URL and fleet agent --id ID "
                         "(docs/HARDWARE.md, Deploying on real robots)")
    robots = _robot_specs(a, scn)
    clock, ns = _clock(a, scn), _ns(a.ns)
    from fleet.calibrate import up_scenario
    from replay.compare_sim import load_limits

    if a.limits:
        load_limits(a.limits)  # a bad file is one clear line, before the run directory is claimed
    out = Path(a.out) if a.out else default_out(scn.name)
    lock = claim(out, a.force)
    if not a.out:
        point_latest(out)
    a.scenario, scn = up_scenario(a.scenario, scn, a.limits, out)  # --limits: the scenario it runs, in out
    extra = ["--duration", str(a.duration)] if a.duration else []
    if robots:
        extra += ["--backend", "arcos", "--link-timeout", str(a.link_timeout),
                  *(x for spec in robots for x in ("--robot", spec))]
    if a.foxglove:
        from replay.live import describe, parse_address

        host, port = parse_address(a.foxglove)
        print(describe(f"ws://{host}:{port}"), flush=True)
    if a.secure:
        from fleet.secure import check_dir

        check_dir(Path(a.secure), scn, ns)
    secure, per_run = _security(a, scn, ns, out)
    lc = Launch(a.scenario, out, clock, scn.seed if a.seed is None else a.seed, ns, a.listen, a.connect,
                not a.no_record, not a.no_plot, extra, agent_args=_kill_args(a.kill_agent), foxglove=a.foxglove,
                zenoh_config=a.zenoh_config, secure=secure, restart=a.restart, restart_limit=a.restart_limit,
                security=_security_name(a), credentials=per_run)
    try:
        s = up(scn, lc, StopFlag())
    finally:
        if per_run is not None:
            shutil.rmtree(per_run.dir, ignore_errors=True)  # the run's credentials live as long as the run
        lock.release()
    _print_up(scn.name, s, out)
    rec = s.get("recording") or {}
    if rec.get("complete") is False:  # data lost: the run fails whatever the robots did
        print(f"recording incomplete: the recorder {rec.get('recorder')}; {rec.get('recovered_messages')} messages "
              f"recovered into {s.get('log')}", file=sys.stderr)
    if s.get("interrupted"):
        return EXIT_INTERRUPTED
    return 0 if s["success"] and s["collisions"] == 0 and rec.get("complete") is not False else EXIT_FAILED


def cmd_world(a: argparse.Namespace) -> int:
    from nodes.world import WorldOptions, run_world
    from replay.runinfo import run_meta

    scn = _scenario(a.scenario)
    robots = _robot_specs(a, scn)
    if a.duration:
        scn = msgspec.structs.replace(scn, duration_s=a.duration)
    seed = scn.seed if a.seed is None else a.seed
    clock = _clock(a, scn)
    info = run_meta(scn, Path(a.scenario).name, Path(a.scenario).read_text(), seed, clock, _ns(a.ns))
    if robots:
        info = msgspec.structs.replace(info, backend="arcos", robots=robots)
    elif a.backend == "bridges":
        info = msgspec.structs.replace(info, backend="bridges")
    opts = WorldOptions(clock=clock, seed=seed, wait_for=tuple(a.wait_for),
                        run_info=info.json(), startup_timeout_s=a.startup_timeout,
                        backend=a.backend, robots=robots, link_timeout_s=a.link_timeout, ready_file=a.ready_file)
    summary = run_world(scn, _bus(a), opts, StopFlag())
    text = json.dumps(summary, indent=2)
    if a.summary:
        Path(a.summary).write_text(text + "\n")
    else:
        print(text)
    return 0


def cmd_bridge(a: argparse.Namespace) -> int:
    from fleet.bridge import run_bridge
    from schemas.config import load_scenario

    scn = load_scenario(a.scenario)
    print(json.dumps(run_bridge(scn, a.robot, _bus(a), StopFlag(), a.hold, a.link_timeout)), flush=True)
    return 0


def cmd_agent(a: argparse.Namespace) -> int:
    from nodes.agent import run_agent

    run_agent(a.id, _bus(a), StopFlag(), config_timeout_s=a.config_timeout, exit_at_tick=a.exit_at_tick)
    return 0


def cmd_record(a: argparse.Namespace) -> int:
    from replay.recorder import run_recorder

    out = Path(a.out)
    if out.exists() and not a.force:
        raise FleetError(f"{out} exists: record into a new file, or --force to replace it")
    if a.nice:
        os.nice(a.nice)  # off the lockstep critical path: world and agents never wait for the recorder
    n = run_recorder(out, _bus(a), StopFlag(), foxglove=a.foxglove)
    print(f"recorded {n} messages to {a.out}")
    return 0


def cmd_view(a: argparse.Namespace) -> int:
    from replay.live import describe, parse_address, run_view

    host, port = parse_address(a.foxglove)
    n = run_view(_bus(a), host, port, StopFlag(), until_end=a.until_end,
                 ready=lambda url: print(describe(url), flush=True))
    print(f"view: sent {n} messages")
    return 0


def cmd_formation(a: argparse.Namespace) -> int:
    from fleet.operator import request_formation
    from fleet.rundir import find_run
    from fleetmath.formations import FORMATIONS

    if a.name not in FORMATIONS:
        raise FleetError(f"unknown formation {a.name!r}; expected one of {', '.join(sorted(FORMATIONS))}")
    if a.out:
        if a.connect:
            raise FleetError("give --out (a fleet up directory) or --connect, not both")
        run = find_run(Path(a.out))
        a.connect, a.ns = str(run["endpoint"]), str(run["ns"])
        if run.get("secure") and not a.zenoh_config:  # a secured run: steer it as its operator
            from fleet.secure import role_file

            a.zenoh_config = role_file(Path(str(run["secure"])), "operator")
    bus = _bus(a)
    accepted, text = request_formation(bus, a.name, a.timeout, a.squad)
    where = f"{bus.ns} at {bus.connect[0]}"
    what = f"formation {a.name}" + (f" for squad {a.squad}" if a.squad else "")
    if not accepted:
        print(f"fleet: {what} rejected by the world on {where}: {text}", file=sys.stderr)
        return EXIT_FAILED
    print(f"{what}: accepted by the world on {where} at {text}")
    return 0


def cmd_router(a: argparse.Namespace) -> int:
    import time

    from transport.bus import open_session

    stop = StopFlag()
    with open_session(_bus(a)):
        print(f"zenoh router listening on {a.listen or DEFAULT_ENDPOINT}; Ctrl-C to stop", flush=True)
        while not stop:
            time.sleep(0.2)
    return 0


class _Version(argparse.Action):
    """``--version``: looked up in the installed package's metadata only when asked (every fleet process
    builds this parser, and reading package metadata is most of what building it cost)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from replay.runinfo import versions

        print(f"{parser.prog} {versions()['pioneer-fleet']}")
        parser.exit()


CORE = ("up", "world", "agent", "record", "view", "formation", "router")
"""The fleet's own processes and operator commands: their parsers are here, and need no other module."""


def build_parser(core_only: bool = False) -> argparse.ArgumentParser:
    """The whole command line, as a static table of subcommands (``core_only``: only the CORE ones)."""
    p = argparse.ArgumentParser(prog="fleet", description="Run, record and replay a Pioneer 3 formation fleet.",
                                epilog=EPILOG)
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    p.add_argument("--version", action=_Version, nargs=0, help="show program's version number and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    up = sub.add_parser("up", help="run a scenario: world, recorder and one process per robot", epilog=EPILOG)
    up.add_argument("scenario", help="scenario TOML file")
    up.add_argument("--out", default="", metavar="DIR",
                    help="run directory (default: a new runs/<scenario>/<YYYYmmdd-HHMMSS>, linked as "
                         "runs/<scenario>/latest); an existing one is refused without --force")
    up.add_argument("--clock", choices=("lockstep", "realtime"), default="", help="override the scenario's clock")
    up.add_argument("--seed", type=_seed, default=None, help="override the scenario's seed (>= 0)")
    up.add_argument("--listen", default="", help="endpoint the world listens on (default: a free loopback port)")
    up.add_argument("--connect", default="", help="join an existing zenoh router instead of listening")
    up.add_argument("--ns", default="fleet/default", help="key namespace (default: %(default)s)")
    up.add_argument("--duration", type=_positive, default=0.0, metavar="S",
                    help="override the scenario's duration [s sim] (> 0)")
    up.add_argument("--no-record", action="store_true", help="do not write run.mcap")
    up.add_argument("--no-plot", action="store_true", help="do not write trajectories.png")
    up.add_argument("--force", action="store_true", help="replace the run already in --out DIR")
    up.add_argument("--restart", choices=("never", "on-failure", "always"), default="never",
                    help="restart an agent process that exits before the world ends: never, on-failure (it exited "
                         "non-zero or was killed) or always; it rejoins its slot (default: never)")
    up.add_argument("--restart-limit", type=int_at_least(0), default=5, metavar="N",
                    help="restarts of one agent at most, waiting 0.5 s, 1 s, 2 s ... (at most 8 s) before each "
                         "(default: 5)")
    up.add_argument("--kill-agent", action="append", default=[], metavar="ID@TICK",
                    help=argparse.SUPPRESS)  # test hook: agent ID dies at TICK, as a killed process
    up.add_argument("--foxglove", nargs="?", const=LIVE_DEFAULT, default="", metavar="HOST:PORT",
                    help=f"serve the run live to Foxglove over its WebSocket protocol (default {LIVE_DEFAULT})")
    up.add_argument("--zenoh-config", default="", metavar="FILE",
                    help="zenoh JSON5 config file for every process of the run (TLS, auth, ...)")
    up.add_argument("--secure", default="", metavar="DIR",
                    help="run secured with the configs of fleet secure init (mutual TLS, passwords, access control) "
                         "instead of credentials made for this run alone (the default)")
    up.add_argument("--open", action="store_true",
                    help="run without authentication or access control (any process that reaches the endpoint can "
                         "steer the fleet): for interoperating and debugging; logged, and noted in summary.json")
    up.add_argument("--limits", default="", metavar="FILE",
                    help="run with this [limits] table (the response model, e.g. from fleet calibrate) instead of "
                         "the scenario's; the run directory gets the scenario it ran")
    _backend_args(up)
    up.set_defaults(func=cmd_up)

    w = sub.add_parser("world", help="start the world process alone", epilog=EPILOG)
    w.add_argument("scenario", help="scenario TOML file")
    w.add_argument("--clock", choices=("lockstep", "realtime"), default="", help="override the scenario's clock")
    w.add_argument("--seed", type=_seed, default=None, help="override the scenario's seed (>= 0)")
    w.add_argument("--duration", type=_positive, default=0.0, metavar="S",
                   help="override the scenario's duration [s sim] (> 0)")
    w.add_argument("--summary", default="", metavar="FILE", help="write the run summary here (default: stdout)")
    w.add_argument("--wait-for", action="append", default=[], metavar="ROLE",
                   help="also wait for this process (recorder)")
    w.add_argument("--startup-timeout", type=_positive, default=60.0, metavar="S", help="wait this long for agents")
    w.add_argument("--ready-file", default="", help=argparse.SUPPRESS)  # fleet up: written once listening
    _backend_args(w)
    _bus_args(w, "router", listen=True)
    w.set_defaults(func=cmd_world)

    ag = sub.add_parser("agent", help="start one robot's agent process", epilog=EPILOG)
    ag.add_argument("--id", required=True, help="robot id, as in the scenario (e.g. r1)")
    ag.add_argument("--config-timeout", type=_positive, default=60.0, metavar="S",
                    help="wait this long for the world to answer (default: %(default)s)")
    ag.add_argument("--exit-at-tick", type=int, default=-1, help=argparse.SUPPRESS)  # test hook: die there
    _bus_args(ag, "client", listen=False)
    ag.set_defaults(func=cmd_agent)

    rec = sub.add_parser("record", help="record every message of the fleet to MCAP", epilog=EPILOG)
    rec.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write (a new file)")
    rec.add_argument("--force", action="store_true", help="replace FILE if it exists")
    rec.add_argument("--foxglove", default="", metavar="HOST:PORT", help="also serve every message live to Foxglove")
    rec.add_argument("--nice", type=int, default=0, metavar="N",
                     help="lower the recorder's CPU priority by N (fleet up uses 10: nobody waits for it)")
    _bus_args(rec, "client", listen=False)
    rec.set_defaults(func=cmd_record)

    vw = sub.add_parser("view", help="watch a running fleet in Foxglove: serve its channels over WebSocket",
                        epilog=EPILOG)
    vw.add_argument("--foxglove", default=LIVE_DEFAULT, metavar="HOST:PORT",
                    help="address to serve on (default: %(default)s; loopback only)")
    vw.add_argument("--until-end", action="store_true", help="exit after the run's end event")
    _bus_args(vw, "client", listen=False)
    vw.set_defaults(func=cmd_view)

    fm = sub.add_parser("formation", help="operator commands on the formation", epilog=EPILOG)
    fsub = fm.add_subparsers(dest="action", required=True, metavar="ACTION")
    fs = fsub.add_parser("set", help="request a formation switch while the fleet runs")
    fs.add_argument("name", help="formation name (line, abreast, triangle, diamond, trapezoid, wedge)")
    fs.add_argument("--out", default="", metavar="DIR", help="the run to steer: its fleet up directory")
    fs.add_argument("--squad", default="", metavar="S",
                    help="the squad to switch, in a scenario with [[squads]] (default: the only formation)")
    fs.add_argument("--timeout", type=_positive, default=5.0, metavar="S",
                    help="wait this long for the world's answer (default: %(default)s)")
    _bus_args(fs, "client", listen=False)
    fs.set_defaults(func=cmd_formation)

    rt = sub.add_parser("router", help="open a zenoh router for multi-host fleets", epilog=EPILOG)
    _bus_args(rt, "router", listen=True)
    rt.set_defaults(func=cmd_router)
    if core_only:
        return p

    from arcos.cli import add_pioneer_sim_parser
    from evaluate.cli import add_parser as add_eval_parser
    from fleet.bridge import add_bridge_parser
    from fleet.calibrate import add_calibrate_parser
    from fleet.controller_cli import add_controller_parser
    from fleet.scenario_cli import add_scenario_parser
    from fleet.secure_cli import add_secure_parser
    from replay.cli import add_replay_parser

    add_pioneer_sim_parser(sub, EPILOG)
    add_bridge_parser(sub, EPILOG, _bus_args, _positive, cmd_bridge)
    add_secure_parser(sub, EPILOG)
    add_scenario_parser(sub, EPILOG)
    add_replay_parser(sub)
    add_eval_parser(sub)
    add_controller_parser(sub, EPILOG)
    add_calibrate_parser(sub, EPILOG)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fleet`` console script.

    A command of CORE (an agent, the world, the recorder: a 4-robot fleet starts 7 processes) builds only
    their parsers: the other commands' modules (evaluation, calibration, replay tools) cost each process
    about 80 ms of CPU to import. Its own usage and errors are the same either way.
    """
    given = sys.argv[1:] if argv is None else argv
    command = next((x for x in given if not x.startswith("-")), None)
    args = build_parser(core_only=command in CORE).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except FleetError as exc:
        print(f"fleet: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("fleet: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader went away (`fleet replay info LOG | head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except OSError as exc:  # unwritable --out, a full disk, a missing file: one line, no traceback
        where = f": {exc.filename}" if exc.filename else ""
        print(f"fleet: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return EXIT_ERROR
