"""The recorder's MCAP writer: the same bytes as the mcap package's Writer, readable by its reader."""

from __future__ import annotations

import io
import random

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
