"""``fleet replay ...``: info, check, resim, play, recover, validate, layout and plot of recorded logs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from schemas.errors import FleetError

DIVERGED = 2
LOSSY = 3


def cmd_info(a: argparse.Namespace) -> int:
    """Channels, message counts, duration, scenario, seed and versions of a log."""
    from replay.mcapio import read_metadata, read_summary

    summary = read_summary(a.log)
    meta = read_metadata(a.log)
    run = meta.get("run", {})
    st = summary.statistics
    counts = dict(st.channel_message_counts) if st else {}
    dur = (st.message_end_time - st.message_start_time) / 1e9 if st and st.message_count else 0.0
    print(f"log:       {a.log}")
    print(f"scenario:  {run.get('scenario_name', '?')}   seed: {run.get('seed', '?')}   clock: {run.get('clock', '?')}"
          f"   namespace: {run.get('ns', '?')}")
    print(f"messages:  {st.message_count if st else '?'}   duration: {dur:.1f} s sim   "
          f"channels: {len(summary.channels)}   chunks: {len(summary.chunk_indexes)}")
    if run.get("versions"):
        print("versions:  " + ", ".join(f"{k} {v}" for k, v in json.loads(run["versions"]).items()))
    for name, data in meta.items():
        if name != "run":
            print(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    for cid, ch in sorted(summary.channels.items(), key=lambda kv: kv[1].topic):
        schema = summary.schemas.get(ch.schema_id)
        print(f"  {counts.get(cid, 0):8d}  {ch.topic}  [{schema.name if schema else 'no schema'}]")
    return 0


def cmd_check(a: argparse.Namespace) -> int:
    """Replay every agent on the recorded inputs; one line; exit 0 identical, 2 diverged."""
    from replay.check import check_log
    from replay.mcapio import read_summary
    from replay.progress import bar
    from replay.spec import load_spec, parameter_drift

    summary = read_summary(a.log)
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    ticks = sum(counts.get(cid, 0) for cid, ch in summary.channels.items() if ch.topic.endswith("/world/tick"))
    with bar(ticks, "check") as advance:
        r = check_log(a.log, tuple(a.set), a.jobs, advance)
    if r.divergence is not None:
        drift = parameter_drift(load_spec(a.log, tuple(a.set), summary), tuple(a.set))
        hint = f" (parameters not as recorded, new defaults?: {', '.join(drift)})" if drift else ""
        print(f"check: {a.log}: {r.divergence.line()}{hint}")
        return DIVERGED
    print(f"check: {a.log}: identical: {r.ticks} ticks ({r.sim_s:.1f} s sim), {r.robots} agent(s), "
          f"{r.compared} outputs compared byte for byte")
    return 0


def cmd_resim(a: argparse.Namespace) -> int:
    """Rerun world and agents from the log's scenario and seed into a new log."""
    from replay.progress import bar
    from replay.resim import outside_inputs, resim
    from replay.spec import load_spec

    spec = load_spec(a.log, tuple(a.set))
    outside = outside_inputs(a.log, spec.ns, spec.scenario.dt_s)
    out = Path(a.output)
    if out.resolve() == Path(a.log).resolve():
        raise FleetError("resim: -o must name a new file, not the log itself")
    out.parent.mkdir(parents=True, exist_ok=True)
    total = round(spec.scenario.duration_s / spec.scenario.dt_s) + 1
    with open(out, "wb") as f, bar(total, "resim") as advance:
        stats = resim(spec, f, outside, lambda _tick: advance(1))
    same = out.read_bytes() == Path(a.log).read_bytes()
    print(f"resim: wrote {out}: {stats.ticks} ticks, {stats.messages} messages, end: {stats.end_reason}; "
          f"{'byte-identical to' if same else 'differs from'} {a.log}")
    if outside.faults or spec.clock != "lockstep":
        print(f"resim: note: {a.log} is a {spec.clock} run with {outside.faults} fault events; "
              "resim reproduces a fault-free lockstep run")
    return 0


def cmd_play(a: argparse.Namespace) -> int:
    """Republish the log on Zenoh with its timing scaled (and to Foxglove with --foxglove)."""
    from fleet.bus import DEFAULT_ENDPOINT, BusOptions, StopFlag
    from replay.mcapio import log_ns, read_metadata, read_summary
    from replay.play import PlayOptions, play
    from schemas.keys import check_ns

    if a.rate < 0:
        raise FleetError(f"--rate must be >= 0 (0: as fast as possible), got {a.rate}")
    ns = a.ns or log_ns(read_summary(a.log), read_metadata(a.log).get("run", {}))
    try:
        check_ns(ns)
    except ValueError as exc:
        raise FleetError(str(exc)) from None
    if a.connect:
        bus = BusOptions(mode="client", connect=(a.connect,), ns=ns, config_file=a.zenoh_config)
    else:
        bus = BusOptions(mode="router", listen=(a.listen or DEFAULT_ENDPOINT,), connect=(), ns=ns,
                         config_file=a.zenoh_config)
    opts = PlayOptions(rate=a.rate, topics=tuple(a.topics), exclude=tuple(a.exclude), loop=a.loop,
                       wait_for=tuple(a.wait_for), foxglove=a.foxglove)
    n = play(a.log, bus, opts, StopFlag())
    print(f"play: published {n} messages of {a.log} on {ns}")
    return 0


def cmd_recover(a: argparse.Namespace) -> int:
    """Salvage every complete chunk; exit 0 nothing lost, 3 lossy, 1 nothing recovered."""
    from replay.progress import bar
    from replay.recover import recover

    src, out = Path(a.log), Path(a.output)
    if out.resolve() == src.resolve():
        raise FleetError("recover: -o must name a new file, not the broken one")
    try:
        size = src.stat().st_size
    except OSError as exc:
        raise FleetError(f"{src}: cannot read: {exc.strerror}") from None
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as f, bar(size, "recover", unit="B", scale=True) as advance:
        s = recover(src, f, advance)
    tmp.replace(out)
    if s.messages == 0:
        print(f"recover: nothing recovered from {src} (no complete chunk); wrote an empty log {out}")
        return 1
    lost = []
    if not s.complete:
        lost.append(f"the file was cut short: {s.discarded_bytes} trailing bytes of an incomplete record dropped")
    if s.bad_chunks:
        lost.append(f"{s.bad_chunks} damaged chunks skipped")
    print(f"recover: kept {s.messages} messages in {s.chunks} chunks from {src} into {out}; "
          + ("lost: " + "; ".join(lost) if lost else "nothing lost"))
    return LOSSY if s.lost else 0


def cmd_validate(a: argparse.Namespace) -> int:
    """Check logs read back with the indexed reader and fit their schemas; exit 1 on a problem."""
    from replay.validate import validate_log

    bad = 0
    for log in a.logs:
        rep = validate_log(log)
        status = "ok" if not rep.problems else f"{len(rep.problems)} problems"
        print(f"validate: {log}: {rep.messages} messages on {rep.channels} channels: {status}")
        for p in rep.problems:
            print(f"  {p}")
        bad += bool(rep.problems)
    return 1 if bad else 0


def cmd_layout(a: argparse.Namespace) -> int:
    """Write a Foxglove layout made for the log: its robots, namespace and extent."""
    from replay.layout import layout_for_log

    out = Path(a.output or Path(a.log).with_name("layout.json"))
    out.write_text(json.dumps(layout_for_log(a.log), indent=1) + "\n")
    print(f"wrote {out} (in Foxglove: Layouts > Import from file)")
    return 0


def cmd_plot(a: argparse.Namespace) -> int:
    """Draw the trajectories of a log to PNG."""
    from replay.plot import plot_run

    out = Path(a.output or Path(a.log).with_suffix(".png"))
    plot_run(Path(a.log), out)
    print(f"wrote {out}")
    return 0


def _sets(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario parameter, e.g. follower.k1_ps=1.2 (repeatable)")


def _add_replays(rsub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """check, resim and play: the commands that rerun or republish a log."""
    c = rsub.add_parser("check", help="recompute every agent's outputs from the recorded inputs and compare bytes")
    c.add_argument("log", help="MCAP log")
    _sets(c)
    c.add_argument("--jobs", type=int, default=0, metavar="N", help="worker processes (default: one per CPU "
                   "for logs of 5 min or more)")
    c.set_defaults(func=cmd_check)
    r = rsub.add_parser("resim", help="rerun world and agents from the log's scenario and seed into a new log")
    r.add_argument("log", help="MCAP log")
    r.add_argument("-o", "--output", required=True, metavar="NEW", help="MCAP file to write")
    _sets(r)
    r.set_defaults(func=cmd_resim)
    p = rsub.add_parser("play", help="republish a log's messages on Zenoh with their timing scaled")
    p.add_argument("log", help="MCAP log")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="speed factor (default 1; 0: no pacing)")
    p.add_argument("--topics", action="append", default=[], metavar="GLOB", help="only topics matching (repeatable)")
    p.add_argument("--exclude", action="append", default=[], metavar="GLOB", help="not topics matching (repeatable), "
                   "e.g. '*/r1/cmd' to let a live agent r1 answer instead")
    p.add_argument("--loop", action="store_true", help="play again from the start until Ctrl-C")
    p.add_argument("--connect", default="", metavar="EP", help="connect to this zenoh endpoint (a router)")
    p.add_argument("--listen", default="", metavar="EP", help="without --connect, listen here as a router "
                   "(default: tcp/127.0.0.1:7447)")
    p.add_argument("--ns", default="", help="publish under this namespace (default: the log's)")
    p.add_argument("--wait-for", action="append", default=[], metavar="ROLE", help="first wait for this process: "
                   "recorder, or ROLE/NAME such as agent/r1 (repeatable)")
    p.add_argument("--zenoh-config", default="", metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default="", metavar="HOST:PORT",
                   help="also serve every channel, /viz included, to Foxglove over WebSocket (default 127.0.0.1:8765)")
    p.set_defaults(func=cmd_play)


def add_replay_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``replay`` and its subcommands to the ``fleet`` parser."""
    rp = sub.add_parser("replay", help="inspect, check, resimulate, play and recover recorded logs")
    rsub = rp.add_subparsers(dest="action", required=True, metavar="ACTION")
    i = rsub.add_parser("info", help="channels, message counts, duration, scenario, seed and versions of a log")
    i.add_argument("log", help="MCAP log")
    i.set_defaults(func=cmd_info)
    _add_replays(rsub)
    v = rsub.add_parser("recover", help="salvage every complete chunk of a truncated log")
    v.add_argument("log", metavar="BROKEN", help="truncated or damaged MCAP log")
    v.add_argument("-o", "--output", required=True, metavar="FIXED", help="MCAP file to write")
    v.set_defaults(func=cmd_recover)
    va = rsub.add_parser("validate", help="check logs read back, have a summary and fit their schemas")
    va.add_argument("logs", nargs="+", metavar="LOG", help="MCAP logs")
    va.set_defaults(func=cmd_validate)
    la = rsub.add_parser("layout", help="write a Foxglove layout made for a log (its robots, namespace, extent)")
    la.add_argument("log", help="MCAP log")
    la.add_argument("-o", "--output", default="", metavar="FILE", help="layout JSON (default: layout.json beside LOG)")
    la.set_defaults(func=cmd_layout)
    pl = rsub.add_parser("plot", help="draw the trajectories of a log to PNG")
    pl.add_argument("log", help="MCAP log")
    pl.add_argument("-o", "--output", default="", help="PNG file (default: LOG with .png)")
    pl.set_defaults(func=cmd_plot)
