"""MCAP writing and reading for fleet logs: one channel per key, JSON messages, JSON Schemas.

The writer's library string is pinned, log times are sim time and chunks close only on size
(or when the caller asks), so the same calls always give the same file bytes.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.summary import Summary

from schemas import keys
from schemas.codec import json_schema
from schemas.errors import FleetError
from schemas.keys import type_for_key

LIBRARY = "pioneer-fleet"
PROFILE = ""
CHUNK_SIZE = 64 * 1024
RAW_SCHEMA_PREFIX = "fleet."
MAGIC = b"\x89MCAP0\r\n"


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """Canonical bytes of a JSON Schema: sorted keys, no spaces."""
    return json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()


@functools.lru_cache(maxsize=64)
def type_schema(typ: type) -> tuple[str, bytes]:
    """(schema name, schema bytes) of a message Struct type: ``fleet.<Type>``, self-contained."""
    return f"{RAW_SCHEMA_PREFIX}{typ.__name__}", schema_bytes(json_schema(typ))


_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQII4sQ")  # opcode, length, start, end, size, crc, "zstd", compressed length
_CI_HEAD = struct.Struct("<BQQQQQI")  # ChunkIndex: opcode, length, start, end, chunk offset, chunk length, map length
_CI_TAIL = struct.Struct("<QI4sQQ")  # ChunkIndex: message index length, "zstd", compressed size, uncompressed size


@functools.lru_cache(maxsize=1024)
def _index_head(n: int) -> struct.Struct:
    """A MessageIndex record of ``n`` / 2 entries: opcode, length, channel id, entries' length, entries."""
    return struct.Struct(f"<BQHI{n}Q")
_LEN = struct.Struct("<Q")


def _record(rec: McapRecord) -> bytes:
    """The bytes of one (rare) record, serialised by the mcap package."""
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class ChunkWriter:
    """A lean MCAP writer giving the same bytes as ``mcap.writer.Writer`` with zstd chunks and every index.

    The mcap package's writer spends most of a recording's time in per-message Python calls; here
    a message is one struct pack appended to the chunk in progress, and its index entry one tuple.
    Schemas, channels, metadata and the summary are still serialised by the package's record
    classes, in the package's order, so files stay byte-identical to those it writes (and to
    logs recorded before this writer).
    """

    def __init__(self, stream: IO[bytes], chunk_size: int, profile: str, library: str) -> None:
        self.stream = stream
        self.chunk_size = chunk_size
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel id -> log time, offset, log time, ... in this chunk
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = {}  # messages per channel, in order of first message
        self._chunk_indexes: list[bytes] = []  # ChunkIndex records
        self._metadata_indexes: list[MetadataIndex] = []
        self._zstd = zstandard.ZstdCompressor(level=3)
        self.message_count = 0
        self._start_time = self._end_time = 0
        stream.write(MAGIC)
        stream.write(_record(Header(profile, library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        schema = self._schemas[sid] = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._chunk += _record(schema)
        self._maybe_close()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        channel = self._channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                                schema_id=schema_id, metadata={})
        self._chunk += _record(channel)
        self._maybe_close()
        return cid

    def add_message(self, cid: int, seq: int, log_time: int, data: bytes) -> None:
        """Append one Message record (publish time = log time) to the chunk in progress."""
        chunk = self._chunk
        entries = self._index.get(cid)
        if entries is None:
            entries = self._index[cid] = []
        entries += (log_time, len(chunk))
        chunk += _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(data), cid, seq, log_time, log_time)
        chunk += data
        if len(chunk) > self.chunk_size:
            self.close_chunk()

    def _maybe_close(self) -> None:
        if len(self._chunk) > self.chunk_size:
            self.close_chunk()

    def _chunk_times(self) -> tuple[int, int]:
        lo = min(min(e[0::2]) for e in self._index.values())
        hi = max(max(e[0::2]) for e in self._index.values())
        return lo, hi

    def close_chunk(self) -> None:
        """Write the chunk in progress (if it holds a message) and its message indexes."""
        if not self._index:
            return
        data = self._chunk
        packed = self._zstd.compress(data)  # what zstandard.compress(data) does, without a new context each time
        lo, hi = self._chunk_times()
        self._start_time = lo if not self.message_count else min(lo, self._start_time)
        self._end_time = max(hi, self._end_time)
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, 44 + len(packed), lo, hi, len(data), zlib.crc32(data), 4, b"zstd",
                                len(packed))
        start = self.stream.tell()
        self.stream.write(head)
        self.stream.write(packed)
        at = start + len(head) + len(packed)
        offsets = []
        parts = []
        for cid, flat in self._index.items():
            n = len(flat)
            self.message_count += n // 2
            self._counts[cid] = self._counts.get(cid, 0) + n // 2
            offsets += (cid, at)
            part = _index_head(n).pack(Opcode.MESSAGE_INDEX, 6 + 8 * n, cid, 8 * n, *flat)
            parts.append(part)
            at += len(part)
        index_bytes = b"".join(parts)
        self.stream.write(index_bytes)
        n = len(offsets) // 2
        self._chunk_indexes.append(b"".join((
            _CI_HEAD.pack(Opcode.CHUNK_INDEX, 68 + 10 * n, lo, hi, start, len(head) + len(packed), 10 * n),
            struct.pack("<" + "HQ" * n, *offsets),
            _CI_TAIL.pack(len(index_bytes), 4, b"zstd", len(packed), len(data)))))
        self._chunk = bytearray()
        self._index = {}

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        record = _record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=self.stream.tell(), length=len(record), name=name))
        self.stream.write(record)

    def flush(self) -> None:
        self.close_chunk()
        self.stream.flush()

    def _statistics(self) -> Statistics:
        return Statistics(attachment_count=0, channel_count=len(self._channels), channel_message_counts=self._counts,
                          chunk_count=len(self._chunk_indexes), message_count=self.message_count,
                          metadata_count=len(self._metadata_indexes), message_start_time=self._start_time,
                          message_end_time=self._end_time, schema_count=len(self._schemas))

    def finish(self) -> None:
        """The last chunk, the data end, the summary (with offsets) and the footer."""
        self.close_chunk()
        self.stream.write(_record(DataEnd(0)))
        summary_start = self.stream.tell()
        groups = ((Opcode.SCHEMA, list(self._schemas.values())), (Opcode.CHANNEL, list(self._channels.values())),
                  (Opcode.STATISTICS, [self._statistics()]), (Opcode.CHUNK_INDEX, []),
                  (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, self._metadata_indexes))
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            group = b"".join(self._chunk_indexes) if opcode == Opcode.CHUNK_INDEX else b"".join(map(_record, records))
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                         group_length=len(group)))
            summary += group
        offset_start = summary_start + len(summary)
        for o in offsets:
            summary += _record(o)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start),
                         zlib.crc32(summary))
        self.stream.write(summary)
        self.stream.write(_record(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                                         summary_crc=crc)))
        self.stream.write(MAGIC)


class LogWriter:
    """Writes keyed messages to an MCAP stream, registering schemas and channels on first use."""

    def __init__(self, stream: IO[bytes], ns: str = "", chunk_size: int = CHUNK_SIZE) -> None:
        self.ns = ns
        self.stream = stream
        self._w = ChunkWriter(stream, chunk_size, PROFILE, LIBRARY)
        self._schemas: dict[tuple[str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0

    def channel_id(self, topic: str, schema_name: str = "", schema: bytes = b"") -> int:
        """Register (once) a channel for ``topic``; fleet keys get their message type's schema.

        Raises:
            FleetError: no schema is given and ``topic`` is not a key of the namespace.
        """
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if not schema:
            typ = type_for_key(self.ns, topic)
            if typ is None:
                raise FleetError(f"no schema known for topic {topic!r}")
            schema_name, schema = type_schema(typ)
        sid = self._schemas.get((schema_name, schema))
        if sid is None:
            sid = self._schemas[(schema_name, schema)] = self._w.register_schema(schema_name, "jsonschema", schema)
        cid = self._channels[topic] = self._w.register_channel(topic, "json", sid)
        return cid

    def write(self, topic: str, t_ns: int, data: bytes, schema_name: str = "", schema: bytes = b"",
              sequence: int = -1) -> None:
        """Append one message; log and publish time are sim time ``t_ns`` [ns].

        ``sequence`` defaults to a per-topic counter from 0.
        """
        cid = self._channels.get(topic)
        if cid is None:
            cid = self.channel_id(topic, schema_name, schema)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._w.add_message(cid, seq if sequence < 0 else sequence, t_ns, data)
        self.count += 1

    def write_many(self, messages: Iterable[tuple[str, int, bytes]]) -> None:
        """``write(topic, t_ns, data)`` for every (topic, t_ns, data) of ``messages``, in one loop.

        The same bytes as those calls (fleet keys' schemas, per-topic sequence numbers from 0); a
        recorder's hot path, so ChunkWriter.add_message is inlined here.
        """
        w = self._w
        channels, seqs = self._channels, self._seq
        pack, opcode, limit = _MSG_HEAD.pack, Opcode.MESSAGE, w.chunk_size
        chunk, index = w._chunk, w._index
        n = 0
        for topic, t_ns, data in messages:
            cid = channels.get(topic)
            if cid is None:
                cid = self.channel_id(topic)
                chunk, index = w._chunk, w._index  # a registration may have closed the chunk
            seq = seqs.get(cid, 0)
            seqs[cid] = seq + 1
            entries = index.get(cid)
            if entries is None:
                entries = index[cid] = []
            entries += (t_ns, len(chunk))
            chunk += pack(opcode, 22 + len(data), cid, seq, t_ns, t_ns)
            chunk += data
            n += 1
            if len(chunk) > limit:
                w.close_chunk()
                chunk, index = w._chunk, w._index
        self.count += n

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (string to string)."""
        self._w.add_metadata(name, data)

    def flush(self) -> None:
        """Close the chunk in progress and flush the stream, so a crash cannot lose it."""
        self._w.flush()

    def finish(self) -> None:
        """Write the summary and close the MCAP structure (the stream stays open)."""
        self._w.finish()


class Logged:
    """One message read back from a log."""

    __slots__ = ("data", "log_time_ns", "schema", "schema_name", "sequence", "topic")

    def __init__(self, topic: str, log_time_ns: int, sequence: int, data: bytes, schema_name: str,
                 schema: bytes = b"") -> None:
        self.topic, self.log_time_ns, self.sequence, self.data = topic, log_time_ns, sequence, data
        self.schema_name, self.schema = schema_name, schema


def _fail(path: str | Path, exc: Exception) -> FleetError:
    if isinstance(exc, FleetError):
        return exc
    if isinstance(exc, OSError):
        return FleetError(f"{path}: cannot read log: {exc.strerror or exc}")
    return FleetError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc}); "
                      "if it was cut short, try `fleet replay recover`")


def read_summary(path: str | Path) -> Summary:
    """The summary section (schemas, channels, statistics, chunk indexes) of a finished log.

    Parsed once per content: a second call for a file whose summary section and footer hold the same
    bytes (compared by a 128-bit BLAKE2 digest, so a long log's megabytes are not kept) returns the same
    Summary object (replay check asks four times, and parsing a 10-minute log's 2,000 chunk indexes costs
    0.1 s; reading the bytes to compare costs 0.1 ms). Treat it as read-only.

    Raises:
        FleetError: unreadable file, not MCAP, or no summary (an unfinished recording).
    """
    tail = _summary_bytes(path)
    if tail is None:
        return _read_summary(path)
    key = (os.path.abspath(path), hashlib.blake2b(tail, digest_size=16).digest())
    if (hit := _SUMMARIES.get(key)) is not None:
        return hit
    summary = _read_summary(path)
    if len(_SUMMARIES) >= 8:
        _SUMMARIES.pop(next(iter(_SUMMARIES)))
    _SUMMARIES[key] = summary
    return summary


_SUMMARIES: dict[tuple[str, bytes], Summary] = {}
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary crc


def _summary_bytes(path: str | Path) -> bytes | None:
    """The file from its summary section's start to its end (footer and magic included), or None when it
    has no footer that says where (then nothing is remembered)."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, 2)
            if size < len(MAGIC) + _FOOTER.size:
                return None
            f.seek(size - len(MAGIC) - _FOOTER.size)
            op, _length, start, _offsets, _crc = _FOOTER.unpack(f.read(_FOOTER.size))
            if op != Opcode.FOOTER or not len(MAGIC) <= start < size:
                return None
            f.seek(start)
            return f.read(size - start)
    except OSError:
        return None


def _read_summary(path: str | Path) -> Summary:
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(0, f.seek(0, 2) - len(MAGIC)))
            tail = f.read(len(MAGIC))
            if head != MAGIC:
                raise FleetError(f"{path}: not an MCAP file")
            if tail != MAGIC:
                raise FleetError(f"{path}: MCAP log is cut short (no footer; a recording that did not finish); "
                                 f"salvage it with `fleet replay recover {path} -o FIXED`")
            f.seek(0)
            summary = make_reader(f).get_summary()
    except Exception as exc:  # mcap raises several unrelated types for a damaged file
        raise _fail(path, exc) from None
    if summary is None:
        raise FleetError(f"{path}: MCAP log has no summary (unfinished recording?); try `fleet replay recover`")
    return summary


_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression name length
OP_MESSAGE = 0x05


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.decompress(data, size)
    if compression == "lz4":
        import lz4.frame  # only for logs written by other tools

        return lz4.frame.decompress(data)
    if compression:
        raise FleetError(f"unsupported chunk compression {compression!r}")
    return data


def _chunk_records(raw: bytes) -> bytes:
    """The uncompressed records of one Chunk record (opcode and length included in ``raw``)."""
    _start, _end, size, _crc, n = _CHUNK.unpack_from(raw, 9)
    at = 9 + _CHUNK.size
    compression = raw[at : at + n].decode()
    (length,) = _LEN.unpack_from(raw, at + n)
    return _decompress(compression, raw[at + n + 8 : at + n + 8 + length], size)


def _messages(records: bytes, wanted: set[int] | None) -> Iterator[tuple[int, int, int, bytes]]:
    """(channel id, sequence, log time, data) of every Message record among ``records``."""
    pos, end = 0, len(records)
    while pos < end:
        (length,) = _LEN.unpack_from(records, pos + 1)
        body = pos + 9
        if records[pos] == OP_MESSAGE:
            cid, seq, log_time, _pub = _MSG.unpack_from(records, body)
            if wanted is None or cid in wanted:
                yield cid, seq, log_time, records[body + _MSG.size : body + length]
        pos = body + length


def read_log(path: str | Path, topics: Iterable[str] | None = None, summary: Summary | None = None,
             start_ns: int | None = None, end_ns: int | None = None) -> Iterator[Logged]:
    """Every message of a finished MCAP log (or only those of ``topics``) in file order.

    Reads the chunks the summary indexes directly (a lean parser: replay check reads every
    message of long logs); the mcap package reads everything else. With ``start_ns`` or
    ``end_ns`` only messages with ``start_ns <= log time <= end_ns`` [ns] come out, and chunks
    wholly outside that window are not read at all.

    Raises:
        FleetError: the file cannot be opened or is not a readable, finished MCAP log.
    """
    summary = summary or read_summary(path)
    channels = summary.channels
    chosen = None if topics is None else set(topics)
    wanted = None if chosen is None else {cid for cid, ch in channels.items() if ch.topic in chosen}
    names = {cid: summary.schemas.get(ch.schema_id) for cid, ch in channels.items()}
    lo, hi = start_ns, end_ns
    try:
        with open(path, "rb") as f:
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if wanted is not None and not wanted.intersection(ci.message_index_offsets):
                    continue
                if (lo is not None and ci.message_end_time < lo) or (hi is not None and ci.message_start_time > hi):
                    continue
                f.seek(ci.chunk_start_offset)
                for cid, seq, log_time, data in _messages(_chunk_records(f.read(ci.chunk_length)), wanted):
                    if (lo is not None and log_time < lo) or (hi is not None and log_time > hi):
                        continue
                    sch = names[cid]
                    yield Logged(channels[cid].topic, log_time, seq, data, sch.name if sch else "",
                                 sch.data if sch else b"")
    except Exception as exc:  # a damaged chunk raises struct, zstd or index errors
        raise _fail(path, exc) from None


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Every metadata record of a log, by name, in file order.

    A finished log's records are read where its summary's metadata index says; others (no index) by the
    mcap package's walk.

    Raises:
        FleetError: the file cannot be read as an MCAP log.
    """
    try:
        indexes = read_summary(path).metadata_indexes
    except FleetError:
        indexes = []
    try:
        with open(path, "rb") as f:
            if not indexes:
                return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
            out = {}
            for ix in sorted(indexes, key=lambda i: i.offset):
                f.seek(ix.offset)
                rec = f.read(ix.length)
                if len(rec) != ix.length or rec[0] != Opcode.METADATA:
                    raise FleetError(f"{path}: a metadata index points at no metadata record")
                m = Metadata.read(ReadDataStream(io.BytesIO(rec[9:])))
                out[m.name] = dict(m.metadata)
            return out
    except Exception as exc:  # mcap raises several unrelated types for a damaged file
        raise _fail(path, exc) from None


def raw_topics(summary: Summary, ns: str) -> list[str]:
    """Topics of the recorded fleet messages (keys of ``ns``, not derived channels), in channel order."""
    return [ch.topic for ch in summary.channels.values() if type_for_key(ns, ch.topic) is not None]


def log_ns(summary: Summary, meta: dict[str, str]) -> str:
    """The fleet namespace of a log: from its run metadata, else from its tick channel's key.

    Raises:
        FleetError: neither is there.
    """
    if meta.get("ns"):
        return meta["ns"]
    for ch in summary.channels.values():
        if keys.is_tick_key(ch.topic):
            return keys.ns_of_tick_key(ch.topic)
    raise FleetError("log has no world/tick channel: cannot tell its namespace")


def copy_canonical(src: str | Path, dst: IO[bytes], ns: str = "") -> int:
    """Rewrite a finished log into canonical form: metadata first, then its messages in file order.

    Chunk boundaries then depend only on the messages, not on when the recorder flushed, so
    identical runs give identical files. Returns the number of messages written.
    """
    w = LogWriter(dst, ns)
    for name, data in read_metadata(src).items():
        w.metadata(name, data)
    for m in read_log(src):
        w.write(m.topic, m.log_time_ns, m.data, m.schema_name, m.schema, m.sequence)
    w.finish()
    return w.count


class Tee:
    """Writes to several LogWriter-like sinks at once (the MCAP file and the live view)."""

    def __init__(self, *sinks: Any) -> None:
        self.sinks = sinks

    def write(self, topic: str, t_ns: int, data: bytes, schema_name: str = "", schema: bytes = b"",
              sequence: int = -1) -> None:
        """Write one message to every sink."""
        for s in self.sinks:
            s.write(topic, t_ns, data, schema_name, schema, sequence)
