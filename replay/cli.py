"""``fleet replay ...`` subcommands: info and plot (more in replay/)."""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path


def cmd_info(a: argparse.Namespace) -> int:
    from replay.mcapio import read_log, read_metadata

    counts: Counter[str] = Counter()
    first = last = None
    for m in read_log(a.log):
        counts[m.topic] += 1
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
    meta = read_metadata(a.log).get("run", {})
    print(f"log:       {a.log}")
    print(f"scenario:  {meta.get('scenario_name', '?')}   seed: {meta.get('seed', '?')}   clock: {meta.get('clock', '?')}")
    dur = ((last or 0) - (first or 0)) / 1e9
    print(f"messages:  {sum(counts.values())}   duration: {dur:.1f} s sim   channels: {len(counts)}")
    for topic, n in sorted(counts.items()):
        print(f"  {n:8d}  {topic}")
    return 0


def cmd_plot(a: argparse.Namespace) -> int:
    from replay.plot import plot_run

    out = Path(a.output or Path(a.log).with_suffix(".png"))
    plot_run(Path(a.log), out)
    print(f"wrote {out}")
    return 0


def add_replay_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``replay`` and its subcommands to the ``fleet`` parser."""
    rp = sub.add_parser("replay", help="inspect, check and replay recorded logs")
    rsub = rp.add_subparsers(dest="action", required=True, metavar="ACTION")
    i = rsub.add_parser("info", help="channels, message counts, duration, scenario and seed of a log")
    i.add_argument("log", help="MCAP log")
    i.set_defaults(func=cmd_info)
    p = rsub.add_parser("plot", help="draw the trajectories of a log to PNG")
    p.add_argument("log", help="MCAP log")
    p.add_argument("-o", "--output", default="", help="PNG file (default: LOG with .png)")
    p.set_defaults(func=cmd_plot)
