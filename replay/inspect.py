"""``replay info``, ``cat`` and ``filter``: what a log holds, its messages as JSON lines, a cut of it.

Times are log times, which in a fleet log are sim time (tick 0 at 0 s). The run's outcome comes
from the world's ``end`` event, whose detail is the run summary (goal reached or duration,
collisions, faults, ...); a log without one (a killed run, a recovered file) says so.
"""

from __future__ import annotations

import fnmatch
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.summary import Summary

from replay.mcapio import LogWriter, read_log, read_metadata, read_summary
from schemas.errors import FleetError

NS_PER_S = 1_000_000_000
QUIET_EVENTS = ("start", "end", "formation")


def select_topics(available: Sequence[str], globs: Sequence[str], exclude: Sequence[str] = ()) -> list[str]:
    """The topics matching any glob (all when none is given) and no ``exclude`` glob, in the given order.

    Raises:
        FleetError: no topic is left.
    """
    chosen = [t for t in available if (not globs or any(fnmatch.fnmatchcase(t, g) for g in globs))
              and not any(fnmatch.fnmatchcase(t, g) for g in exclude)]
    if not chosen:
        example = f"; its topics are e.g. {available[0]}" if available else "; it has no channels"
        raise FleetError(f"no topic of the log is left by --topics {' '.join(globs) or '*'} "
                         f"--exclude {' '.join(exclude) or '(none)'}{example}")
    return chosen


def window_ns(start_s: float | None, end_s: float | None, epoch_ns: int = 0) -> tuple[int | None, int | None]:
    """``--start``/``--end`` [s of sim time] as log times [ns] (the log's epoch plus sim time);
    raises FleetError when end comes before start."""
    if start_s is not None and end_s is not None and end_s < start_s:
        raise FleetError(f"--end {end_s} comes before --start {start_s}")
    lo = None if start_s is None else epoch_ns + round(start_s * NS_PER_S)
    hi = None if end_s is None else epoch_ns + round(end_s * NS_PER_S)
    return lo, hi


def _epoch(log: str | Path) -> int:
    """The log's epoch [ns]: log time = epoch + sim time (0 for logs from before real dates)."""
    from replay.canonical import log_epoch_ns

    return log_epoch_ns(read_metadata(log))


def _iso(epoch_ns: int) -> str:
    """An epoch [ns] as an ISO 8601 UTC date."""
    import datetime

    return datetime.datetime.fromtimestamp(epoch_ns / NS_PER_S, tz=datetime.UTC).isoformat(timespec="milliseconds")


def _topics(summary: Summary) -> list[str]:
    return sorted(ch.topic for ch in summary.channels.values())


def _events(log: str | Path, summary: Summary) -> list[dict[str, Any]]:
    """Every recorded Event message of the log, decoded (only the chunks holding events are read)."""
    topics = [ch.topic for ch in summary.channels.values() if ch.topic.endswith("/event")]
    if not topics:
        return []
    out = []
    for m in read_log(log, topics, summary):
        try:
            out.append(msgspec.json.decode(m.data))
        except msgspec.DecodeError:
            continue  # validate reports bad messages; info only summarises good ones
    return out


def _outcome(events: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The run summary carried by the last ``end`` event, or None when the run never ended in the log."""
    for ev in reversed(events):
        if ev.get("kind") == "end":
            try:
                detail = json.loads(ev.get("detail") or "{}")
            except ValueError:
                detail = {}
            return detail if isinstance(detail, dict) else {}
    return None


def log_info(log: str | Path) -> dict[str, Any]:
    """Everything ``replay info`` shows, as a JSON-ready dict.

    Raises:
        FleetError: the log cannot be read or has no summary.
    """
    summary = read_summary(log)
    meta = read_metadata(log)
    run = meta.get("run", {})
    st = summary.statistics
    counts = dict(st.channel_message_counts) if st else {}
    from replay.canonical import log_epoch_ns

    epoch = log_epoch_ns(meta)
    start_ns = st.message_start_time - epoch if st and st.message_count else 0
    end_ns = st.message_end_time - epoch if st and st.message_count else 0
    dur = (end_ns - start_ns) / NS_PER_S
    channels = []
    for cid, ch in sorted(summary.channels.items(), key=lambda kv: kv[1].topic):
        n = counts.get(cid, 0)
        schema = summary.schemas.get(ch.schema_id)
        channels.append({"topic": ch.topic, "schema": schema.name if schema else "", "encoding": ch.message_encoding,
                         "count": n, "rate_hz": round((n - 1) / dur, 3) if n > 1 and dur > 0 else 0.0})
    events = _events(log, summary)
    kinds: dict[str, int] = {}
    for ev in events:
        kinds[str(ev.get("kind", "?"))] = kinds.get(str(ev.get("kind", "?")), 0) + 1
    return {
        "log": str(log), "size_bytes": os.stat(log).st_size,
        "scenario": run.get("scenario_name", ""), "seed": run.get("seed", ""), "clock": run.get("clock", ""),
        "namespace": run.get("ns", ""), "messages": st.message_count if st else 0,
        "chunks": len(summary.chunk_indexes), "start_s": start_ns / NS_PER_S, "end_s": end_ns / NS_PER_S,
        "epoch_ns": epoch,
        "duration_s": dur, "outcome": _outcome(events), "events": kinds,
        "switches": [{"t_s": ev.get("t_ns", 0) / NS_PER_S, "formation": ev.get("detail", "")}
                     for ev in events if ev.get("kind") == "formation"],
        "versions": json.loads(run["versions"]) if run.get("versions") else {},
        "metadata": {name: data for name, data in meta.items() if name != "run"},
        "channels": channels,
    }


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000  # type: ignore[assignment]
    return f"{n} B"  # pragma: no cover


def outcome_line(out: dict[str, Any] | None, end_s: float) -> str:
    """One line on how the run ended, from the end event's summary."""
    if out is None:
        return f"no end event: the run did not finish in this log (it stops at {end_s:.1f} s sim)"
    verdict = "goal reached" if out.get("success") else "goal not reached"
    parts = [f"{verdict} (end: {out.get('end_reason', '?')}) at {out.get('sim_s', '?')} s sim"]
    for key, label, unit in (("goal_distance_m", "goal distance", " m"), ("collisions", "collisions", ""),
                             ("faults", "faults", ""), ("min_clearance_m", "min clearance", " m"),
                             ("formation_rms_m", "formation RMS", " m")):
        if key in out:
            parts.append(f"{label} {out[key]}{unit}")
    return ", ".join(parts)


def info_lines(info: dict[str, Any]) -> list[str]:
    """The text of ``replay info``."""
    lines = [
        f"log:       {info['log']}   size: {_size(info['size_bytes'])}",
        f"scenario:  {info['scenario'] or '?'}   seed: {info['seed'] or '?'}   clock: {info['clock'] or '?'}"
        f"   namespace: {info['namespace'] or '?'}",
        f"messages:  {info['messages']}   duration: {info['duration_s']:.1f} s sim   "
        f"channels: {len(info['channels'])}   chunks: {info['chunks']}",
        f"time:      {info['start_s']:.3f} s .. {info['end_s']:.3f} s sim"
        + (f" (log time = {_iso(info['epoch_ns'])} + sim time)" if info["epoch_ns"] else " (log time = sim time)"),
        f"outcome:   {outcome_line(info['outcome'], info['end_s'])}",
    ]
    if info["events"]:
        lines.append("events:    " + ", ".join(f"{k} {n}" for k, n in sorted(info["events"].items())))
    if info["switches"]:
        lines.append("switches:  " + ", ".join(f"{s['formation']} at {s['t_s']:.1f} s" for s in info["switches"]))
    if info["versions"]:
        lines.append("versions:  " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    for name, data in info["metadata"].items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in data.items()))
    lines.append(f"  {'count':>8}  {'rate':>9}  topic  [schema]")
    for ch in info["channels"]:
        lines.append(f"  {ch['count']:8d}  {ch['rate_hz']:6.2f} Hz  {ch['topic']}  [{ch['schema'] or 'no schema'}]")
    return lines


def cat(log: str | Path, out: IO[bytes], globs: Sequence[str] = (), start_s: float | None = None,
        end_s: float | None = None) -> int:
    """Write the chosen messages of ``log`` to ``out`` as JSON lines, in file order; returns how many.

    Each line is ``{"topic", "log_time_ns", "sim_s", "message"}``; ``message`` is the recorded JSON
    itself (checked to decode), or ``message_base64`` for a channel that is not JSON.

    Raises:
        FleetError: unreadable log, a glob that matches nothing, or end before start.
    """
    import base64

    summary = read_summary(log)
    epoch = _epoch(log)
    lo, hi = window_ns(start_s, end_s, epoch)
    topics = select_topics(_topics(summary), globs)
    json_topics = {ch.topic for ch in summary.channels.values() if ch.message_encoding == "json"}
    heads = {t: b'{"topic":' + msgspec.json.encode(t) + b',"log_time_ns":' for t in topics}
    check = msgspec.json.Decoder()
    n = 0
    for m in read_log(log, topics, summary, lo, hi):
        body = m.data
        if m.topic in json_topics:
            try:
                check.decode(body)
                tail = b',"message":' + body + b"}\n"
            except msgspec.DecodeError:
                tail = b',"message_base64":"' + base64.b64encode(body) + b'","error":"not JSON"}\n'
        else:
            tail = b',"message_base64":"' + base64.b64encode(body) + b'"}\n'
        out.write(heads[m.topic] + str(m.log_time_ns).encode() + b',"sim_s":'
                  + repr((m.log_time_ns - epoch) / NS_PER_S).encode() + tail)
        n += 1
    return n


def filter_log(log: str | Path, output: str | Path, globs: Sequence[str] = (), exclude: Sequence[str] = (),
               start_s: float | None = None, end_s: float | None = None) -> tuple[int, int]:
    """Write the chosen messages of ``log`` (schemas, sequences and metadata kept) to a new MCAP file.

    A ``filter`` metadata record says where the cut came from. Returns (messages, channels) written.

    Raises:
        FleetError: unreadable log, an output that is the log itself or cannot be written, nothing chosen.
    """
    src, out = Path(log), Path(output)
    if out.resolve() == src.resolve():
        raise FleetError("filter: -o must name a new file, not the log itself")
    summary = read_summary(src)
    lo, hi = window_ns(start_s, end_s, _epoch(src))
    topics = select_topics(_topics(summary), globs, exclude)
    meta = read_metadata(src)
    tmp = out.with_name(out.name + ".tmp")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            w = LogWriter(f)
            for name, data in meta.items():
                w.metadata(name, data)
            w.metadata("filter", {"source": src.name, "topics": " ".join(globs) or "*",
                                  "exclude": " ".join(exclude), "start_s": "" if start_s is None else repr(start_s),
                                  "end_s": "" if end_s is None else repr(end_s)})
            written: set[str] = set()
            for m in read_log(src, topics, summary, lo, hi):
                w.write(m.topic, m.log_time_ns, m.data, m.schema_name, m.schema, m.sequence)
                written.add(m.topic)
            w.finish()
        if w.count == 0:
            tmp.unlink()
            st = summary.statistics
            e = _epoch(src)
            span = f" (the log spans {(st.message_start_time - e) / NS_PER_S:.1f} .. " \
                   f"{(st.message_end_time - e) / NS_PER_S:.1f} s)"
            window = f"{'start' if start_s is None else f'{start_s} s'} .. {'end' if end_s is None else f'{end_s} s'}"
            raise FleetError(f"filter: no message of {src} is left in {window}" + (span if st else ""))
        tmp.replace(out)
    except OSError as exc:
        raise FleetError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return w.count, len(written)
