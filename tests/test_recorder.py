"""The recorder's MCAP writer: the same bytes as the mcap package's Writer, readable by its reader."""

from __future__ import annotations

import io
import json
import random
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from replay.mcapio import LIBRARY, PROFILE, ChunkWriter, LogWriter, read_log


class Reference:
    """The mcap package's Writer behind ChunkWriter's interface."""

    def __init__(self, stream, chunk_size: int) -> None:
        self.w = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.start(profile=PROFILE, library=LIBRARY)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        return self.w.register_schema(name=name, encoding=encoding, data=data)

    def register_channel(self, topic: str, encoding: str, schema_id: int) -> int:
        return self.w.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id)

    def add_message(self, cid: int, seq: int, t: int, data: bytes) -> None:
        self.w.add_message(channel_id=cid, log_time=t, data=data, publish_time=t, sequence=seq)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.w.add_metadata(name, data)

    def flush(self) -> None:
        self.w.flush()

    def finish(self) -> None:
        self.w.finish()


def script(seed: int) -> list[tuple]:
    """A random mix of registrations, messages (times not always rising), metadata and flushes."""
    rng = random.Random(seed)
    ops: list[tuple] = [("schema", "fleet.A", b'{"type":"object"}')]
    channels = 0
    t = 1_000
    for i in range(rng.randint(0, 1500)):
        r = rng.random()
        if r < 0.02 or channels == 0:
            ops.append(("channel", f"/topic/{channels}", 1))
            channels += 1
        elif r < 0.025:
            ops.append(("metadata", f"m{i}", {"k": str(i), "seed": str(seed)}))
        elif r < 0.03:
            ops.append(("flush",))
        elif r < 0.032:
            ops.append(("schema", f"fleet.S{i}", b'{"type":"object","i":%d}' % i))
        else:
            t += rng.choice((0, 1, 100, 100_000_000, -50))
            ops.append(("message", rng.randint(1, channels), rng.randint(0, 2**32 - 1), max(t, 0),
                        rng.randbytes(rng.choice((0, 5, 128, 900, 5000)))))
    return ops


def play(writer_cls, ops: list[tuple], chunk_size: int) -> bytes:
    out = io.BytesIO()
    w = writer_cls(out, chunk_size) if writer_cls is Reference else writer_cls(out, chunk_size, PROFILE, LIBRARY)
    for op in ops:
        if op[0] == "schema":
            w.register_schema(op[1], "jsonschema", op[2])
        elif op[0] == "channel":
            w.register_channel(op[1], "json", op[2])
        elif op[0] == "metadata":
            w.add_metadata(op[1], op[2])
        elif op[0] == "flush":
            w.flush()
        else:
            w.add_message(*op[1:])
    w.finish()
    return out.getvalue()


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("chunk_size", [1, 700, 64 * 1024])
def test_chunk_writer_gives_the_mcap_writers_bytes(seed: int, chunk_size: int) -> None:
    ops = script(seed)
    ours = play(ChunkWriter, ops, chunk_size)
    assert ours == play(Reference, ops, chunk_size)
    messages = [op for op in ops if op[0] == "message"]
    back = [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
            for _, _, m in make_reader(io.BytesIO(ours)).iter_messages(log_time_order=False)]
    assert back == [(c, s, t, t, d) for _, c, s, t, d in messages]
    summary = make_reader(io.BytesIO(ours)).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(messages)


def test_log_writer_round_trip_through_the_lean_reader(tmp_path) -> None:
    path = tmp_path / "log.mcap"
    with open(path, "wb") as f:
        w = LogWriter(f, chunk_size=300)
        for i in range(500):
            w.write(f"/t/{i % 3}", 10 * i, b'{"i":%d}' % i, "fleet.T", b'{"type":"object"}')
            if i % 97 == 0:
                w.flush()
        w.finish()
    got = [(m.topic, m.log_time_ns, m.sequence, m.data) for m in read_log(path)]
    assert got == [(f"/t/{i % 3}", 10 * i, i // 3, b'{"i":%d}' % i) for i in range(500)]


RECORDER = """
import json, sys
from pathlib import Path
from transport.bus import BusOptions, StopFlag
from replay.recorder import record
s = record(Path(sys.argv[1]), BusOptions(mode="client", connect=(sys.argv[2],), ns=sys.argv[3]), StopFlag())
print(json.dumps({"raw": s.raw, "bad": s.bad}))
"""


def test_recorder_process_takes_every_message_in_bulk_and_counts_bad_ones(tmp_path) -> None:
    """A real recorder process fed over loopback zenoh as fast as this process publishes: all kept, in order."""
    from schemas import keys
    from schemas.codec import encode
    from schemas.messages import Event, Pose, Tick
    from tests.conftest import ROOT, wait_listening
    from transport.bus import BusOptions, Presence, Publishers, free_port, open_session

    ns = "fleet/rectest"
    ids = ("r0", "r1", "r2")
    msgs = []
    for k in range(400):
        t = k * 100_000_000
        msgs += [(keys.pose_key(ns, r), encode(Pose(tick=k, t_ns=t, robot_id=r, x_m=0.01 * k + i, y_m=0.0,
                                                    theta_rad=0.0, v_mps=0.1, w_radps=0.0)))
                 for i, r in enumerate(ids)]
        msgs.append((keys.tick_key(ns), encode(Tick(tick=k, t_ns=t, dt_s=0.1, robots=ids))))
    msgs.append((keys.event_key(ns), encode(Event(tick=399, t_ns=399 * 100_000_000, kind="end"))))
    bad = [(keys.pose_key(ns, "r0"), b"{not json"), (keys.tick_key(ns), b'{"tick": "x"}')]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "rec.mcap"
    with open_session(BusOptions(mode="router", listen=(endpoint,), connect=(), ns=ns)) as session:
        wait_listening(endpoint)
        world = session.liveliness().declare_token(keys.alive_key(ns, "world", "world"))
        rec = subprocess.Popen([sys.executable, "-c", RECORDER, str(out), endpoint, ns], cwd=ROOT,
                               stdout=subprocess.PIPE, text=True)
        alive = Presence(session, keys.alive_key(ns, "recorder", "recorder"))
        while not alive.poll()[0]:
            time.sleep(0.05)
        pubs = Publishers(session)
        for i, (key, data) in enumerate(msgs):
            pubs.put_bytes(key, data)
            if i in (10, 700):
                pubs.put_bytes(*bad[i > 10])
        world.undeclare()  # the world leaves: the recording ends
        stdout, _ = rec.communicate(timeout=300)
        alive.close()
        pubs.close()
    stats = json.loads(stdout)
    assert stats == {"raw": len(msgs), "bad": 2}
    fleet = [(m.topic, m.data) for m in read_log(out) if not m.topic.startswith("/viz")]
    ticks = [min(i // 4, 399) for i in range(len(msgs))]  # the end event is of the last tick
    canonical = [m for _, _, m in sorted(zip(ticks, [k for k, _ in msgs], msgs, strict=True),
                                          key=lambda x: (x[0], x[1]))]  # per tick, by key (stable)
    assert fleet == canonical


def _stream(seed: int, ns: str) -> list[tuple]:
    """(key, message) of a messy run: ticks out of order within a window, late and far-off messages,
    operators' (tick -1) events, negative and huge times, commands, events with details."""
    from schemas import keys
    from schemas.messages import Command, Event, Pose, Tick

    rng = random.Random(seed)
    ids = ("r0", "r1", "r2")
    out = []
    for k in range(rng.randint(1, 80)):
        t = k * 100_000_000
        group = [(keys.pose_key(ns, r), Pose(tick=k, t_ns=t, robot_id=r, x_m=0.1 * k + i, y_m=0.3 * i,
                                             theta_rad=0.05 * k - i, v_mps=0.2, w_radps=0.01))
                 for i, r in enumerate(ids)]
        group += [(keys.cmd_key(ns, r), Command(tick=k, t_ns=t, robot_id=r, v_mps=0.1, w_radps=0.0)) for r in ids]
        group.append((keys.tick_key(ns), Tick(tick=k, t_ns=t, dt_s=0.1, robots=ids, final=False)))
        r = rng.random()
        if r < 0.05:
            group.append((keys.event_key(ns), Event(tick=-1, t_ns=-1, kind="formation", detail="operator")))
        elif r < 0.08:
            group.append((keys.event_key(ns), Event(tick=k + 500, t_ns=2**63 + 5, kind="agent-lost", robot_id="r1")))
        elif r < 0.12:
            group.append((keys.pose_key(ns, "r0"), Pose(tick=max(k - 5, 0), t_ns=max(k - 5, 0) * 100_000_000,
                                                        robot_id="r0", x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0,
                                                        w_radps=0.0)))
        rng.shuffle(group)
        out += group
    out.append((keys.event_key(ns), Event(tick=len(out), t_ns=len(out) * 100_000_000, kind="end", detail="{}")))
    return out


@pytest.mark.parametrize("seed", range(10))
def test_a_recording_that_became_a_journal_gives_the_bytes_of_one_that_kept_up(tmp_path, seed: int) -> None:
    """A recorder that fell behind and journaled (from its first loop, a later one, or never), then
    rewrote its file, and one with the canonical writer live all along (then ``copy_canonical``),
    fed the same messages in the same batches: the same file."""
    from replay.canonical import TickBuffer, TickWriter, lockstep_time
    from replay.mcapio import copy_canonical
    from replay.recorder import _Live
    from schemas.codec import encode

    ns = "fleet/journal"
    rng = random.Random(1000 + seed)
    msgs = [(key, m, encode(m)) for key, m in _stream(seed, ns)]
    batches, at = [], 0
    while at < len(msgs):
        n = rng.choice((0, 1, 3, 7, 40))
        batches.append(msgs[at : at + n])
        at += n
    flushes = [rng.random() < 0.2 for _ in batches]
    switch = (0, len(batches) + 1, rng.randrange(len(batches) + 1))[seed % 3]
    epoch, meta = lockstep_time()

    live_path = tmp_path / "live.mcap"
    with open(live_path, "wb") as f:
        w = LogWriter(f, ns)
        w.metadata("time", meta)
        buf, tw = TickBuffer(), TickWriter(w, epoch_ns=epoch)
        for batch, flush in zip(batches, flushes, strict=True):
            for key, m, data in batch:
                buf.add(key, m, data)
            tw.write_ready(buf.ready())
            if flush:
                w.flush()
        tw.write_ready(buf.ready(everything=True))
        w.metadata("recorder", {"dropped_bad_messages": "3"})
        w.finish()
    expected = io.BytesIO()
    copy_canonical(live_path, expected, ns)

    journal_path = tmp_path / "journal.mcap"
    with open(journal_path, "wb") as f:
        live = _Live(LogWriter(f, ns), flush_s=1e9, journal_after=1)
        live.writer.metadata("time", meta)
        live.ticks.set_epoch(epoch)
        live.epoch_ns = epoch
        for i, (batch, flush) in enumerate(zip(batches, flushes, strict=True)):
            live.take(batch)
            live.write()
            if flush:
                live.writer.flush()
            live.pace(i + 1 >= switch)
        live.write(everything=True)
        live.writer.metadata("recorder", {"dropped_bad_messages": "3"})
        live.writer.finish()
    assert live.journal == (switch <= len(batches))
    got = io.BytesIO()
    n = live.rewrite(journal_path, got, ns)
    assert got.getvalue() == expected.getvalue()
    assert n > len(msgs)  # the derived channels are in
