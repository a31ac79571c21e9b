"""Recorder throughput with pose-sized messages, printed as JSON (no timed assertions).

Two measurements:

- ``logwriter``: in this process, the recorder's writing paths alone: LogWriter.write per message;
  a journal (decode to check, ``LogWriter.write_many``: what a recorder that fell behind does per
  message); the whole canonical pipeline (decode, TickBuffer, canonical TickWriter with the derived
  Foxglove channels: what a recorder that keeps up does), then the final canonical rewrite.
- ``zenoh``: a real recorder process (``replay.recorder.record``) connected over loopback zenoh to
  this process, which publishes ``--robots`` poses and a tick marker per tick as fast as it can,
  then an end event. The recorder reports how many it wrote (zero drops: all of them), its
  busy time from the first message until everything before the end event is written
  (``recorder_msgs_per_s``) and the CPU time it used meanwhile, every thread, zenoh's own included
  (``recorder_msgs_per_cpu_s``: the rate it would sustain on a core of its own; on a loaded
  machine the wall-clock rate says more about the other processes), the message from which its
  file was a journal (``journal_from``; -1: it kept up, deriving live) and the final rewrite's time
  (``rewrite_s``: for a journal, that is where the derived channels are made). The recorder cannot
  take messages faster than they are published: compare with ``publisher_msgs_per_s``.

Usage: python benchmarks/recorder.py [--robots 50] [--ticks 2000]
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from replay.canonical import TickBuffer, TickWriter  # noqa: E402
from replay.mcapio import LogWriter, copy_canonical  # noqa: E402
from schemas import keys  # noqa: E402
from schemas.codec import decode_as, encode  # noqa: E402
from schemas.keys import type_for_key  # noqa: E402
from schemas.messages import Event, Pose, Stamped, Tick  # noqa: E402
from transport.bus import BusOptions, Presence, Publishers, Server, free_port, open_session  # noqa: E402

NS = "fleet/bench"
BATCH = 500


def fleet_messages(robots: int, ticks: int) -> list[tuple[str, Stamped]]:
    """Per tick: one pose per robot, then the tick marker; an end event last."""
    ids = tuple(f"r{i}" for i in range(robots))
    out: list[tuple[str, Stamped]] = []
    for k in range(ticks):
        t = k * 100_000_000
        out += [(keys.pose_key(NS, r), Pose(tick=k, t_ns=t, robot_id=r, x_m=0.01 * k + i, y_m=0.5 * i,
                                            theta_rad=0.001 * k, v_mps=0.4, w_radps=0.01))
                for i, r in enumerate(ids)]
        out.append((keys.tick_key(NS), Tick(tick=k, t_ns=t, dt_s=0.1, robots=ids)))
    out.append((keys.event_key(NS), Event(tick=ticks - 1, t_ns=(ticks - 1) * 100_000_000, kind="end")))
    return out


def bench_logwriter(msgs: list[tuple[str, bytes]]) -> dict[str, float]:
    """Messages per second through LogWriter alone, and through the recorder's whole pipeline."""
    t0 = time.perf_counter()
    w = LogWriter(io.BytesIO(), NS)
    for i, (key, data) in enumerate(msgs):
        w.write(key, i, data)
    w.finish()
    raw_s = time.perf_counter() - t0
    types = {key: type_for_key(NS, key) for key in {k for k, _ in msgs}}
    t0 = time.perf_counter()
    w = LogWriter(io.BytesIO(), NS)
    for at in range(0, len(msgs), BATCH):  # a journal: decode (to check) and write as they come
        batch = msgs[at : at + BATCH]
        w.write_many([(key, decode_as(data, types[key]).t_ns, data) for key, data in batch])
    w.finish()
    journal_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        live = Path(tmp) / "live.mcap"
        t0 = time.perf_counter()
        with open(live, "wb") as f:
            w = LogWriter(f, NS)
            buf, tw = TickBuffer(), TickWriter(w)
            for i, (key, data) in enumerate(msgs):  # the recorder drains its queue in batches
                buf.add(key, decode_as(data, types[key]), data)  # the recorder keeps each key's type
                if i % BATCH == 0:
                    tw.write_ready(buf.ready())
            tw.write_ready(buf.ready(everything=True))
            w.finish()
        t1 = time.perf_counter()
        with open(Path(tmp) / "final.mcap", "wb") as f:
            copy_canonical(live, f, NS)
        t2 = time.perf_counter()
    n = len(msgs)
    return {"messages": n, "logwriter_msgs_per_s": round(n / raw_s), "journal_msgs_per_s": round(n / journal_s),
            "pipeline_msgs_per_s": round(n / (t1 - t0)),
            "pipeline_with_rewrite_msgs_per_s": round(n / (t2 - t0)), "rewrite_s": round(t2 - t1, 3)}


RECORDER = """
import json, resource, sys
from pathlib import Path
from transport.bus import BusOptions, StopFlag
from replay.recorder import record
s = record(Path(sys.argv[1]), BusOptions(mode="client", connect=(sys.argv[2],), ns=sys.argv[3]), StopFlag())
cpu = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"raw": s.raw, "written": s.written, "bad": s.bad, "busy_s": s.busy_s, "finish_s": s.finish_s,
                  "cpu_s": cpu.ru_utime + cpu.ru_stime, "busy_cpu_s": s.busy_cpu_s, "journal_from": s.journal_from}))
"""


def bench_zenoh(msgs: list[tuple[str, bytes]]) -> dict[str, float]:
    """A real recorder process fed over loopback zenoh as fast as this process publishes."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp, open_session(BusOptions(mode="router", listen=(endpoint,),
                                                                       connect=(), ns=NS)) as session:
        server = Server(session, f"{NS}/world/**")
        rec = subprocess.Popen([sys.executable, "-c", RECORDER, str(Path(tmp) / "bench.mcap"), endpoint, NS],
                               cwd=ROOT, stdout=subprocess.PIPE, text=True)
        pubs = Publishers(session)
        # the recorder stops when the world token goes
        world = session.liveliness().declare_token(keys.alive_key(NS, "world", "world"))
        alive = Presence(session, keys.alive_key(NS, "recorder", "recorder"))
        while not alive.poll()[0]:  # wait for the recorder's subscriber and token
            time.sleep(0.05)
        pubs.put_bytes(*msgs[0])
        deadline = time.monotonic() + 3.0  # answer the recorder's run-description query
        while time.monotonic() < deadline and not server.serve(lambda _k: b'{"scenario_name": "bench"}'):
            time.sleep(0.01)
        t0 = time.perf_counter()
        for key, data in msgs[1:]:
            pubs.put_bytes(key, data)
        publish_s = time.perf_counter() - t0
        world.undeclare()
        out, _ = rec.communicate(timeout=600)
        alive.close()
        pubs.close()
        server.close()
    stats = json.loads(out)
    return {"published": len(msgs), "recorded": stats["raw"], "dropped": len(msgs) - stats["raw"],
            "bad": stats["bad"], "publisher_msgs_per_s": round((len(msgs) - 1) / publish_s),
            "recorder_msgs_per_s": round(stats["raw"] / stats["busy_s"]), "rewrite_s": round(stats["finish_s"], 3),
            "recorder_cpu_s": round(stats["cpu_s"], 3),
            "recorder_msgs_per_cpu_s": round(stats["raw"] / stats["busy_cpu_s"]), "journal_from": stats["journal_from"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=50)
    ap.add_argument("--ticks", type=int, default=2000)
    a = ap.parse_args()
    msgs = [(k, encode(m)) for k, m in fleet_messages(a.robots, a.ticks)]
    pose_bytes = len(msgs[0][1])
    result = {"robots": a.robots, "ticks": a.ticks, "pose_bytes": pose_bytes,
              "logwriter": bench_logwriter(msgs), "zenoh": bench_zenoh(msgs)}
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
