"""``replay recover``: salvage every complete chunk of a truncated or damaged MCAP log.

The indexed reader needs the summary at the end of the file, which a killed recorder never
wrote. This walks the records from the start instead (as mcap.stream_reader.StreamReader does),
keeps every complete, intact chunk, skips a damaged one and resynchronises after damage (the next
intact chunk record is searched for, since a damaged length cannot be trusted),
and writes what it kept through the canonical LogWriter (metadata first, original log times and
sequence numbers), so the result reads back with any MCAP reader.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import IO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from replay.mcapio import MAGIC, LogWriter
from schemas.errors import FleetError

_HEAD = struct.Struct("<BQ")


@dataclass
class Salvage:
    """What recover kept and what it had to give up."""

    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    discarded_bytes: int = 0
    complete: bool = False
    resyncs: int = 0
    """How often the walk lost the record boundaries to damage and found the next intact chunk."""

    @property
    def lost(self) -> bool:
        """True when messages may be missing: a damaged chunk, or the data section cut short."""
        return self.bad_chunks > 0 or self.resyncs > 0 or not self.complete


_KNOWN = {int(op) for op in Opcode}


def _chunk_contents(body: bytes) -> list:
    """Schemas, channels and messages of one chunk (CRC checked). Raises on a damaged chunk."""
    return breakup_chunk(Chunk.read(ReadDataStream(BytesIO(body))), validate_crc=True)


_DAMAGE = (McapError, ValueError, struct.error, zstandard.ZstdError, EOFError, OverflowError, MemoryError)
"""What a damaged record raises in mcap and zstandard (CRC errors are ValueErrors)."""


def _next_chunk(data: bytes, start: int) -> int | None:
    """Offset of the next intact chunk record at or after ``start`` in ``data`` (the file), or None.

    After damage (a broken record header, a chunk that fails its CRC) the records that follow
    cannot be found by their lengths: look for the next CHUNK opcode whose length fits and whose
    body parses and passes its CRC.
    """
    pos = data.find(bytes([Opcode.CHUNK]), start)
    while pos >= 0:
        if pos + _HEAD.size <= len(data):
            _op, length = _HEAD.unpack_from(data, pos)
            end = pos + _HEAD.size + length
            if end <= len(data):
                try:
                    _chunk_contents(data[pos + _HEAD.size:end])
                    return pos
                except _DAMAGE:
                    pass
        pos = data.find(bytes([Opcode.CHUNK]), pos + 1)
    return None


def _resync(data: bytes, pos: int, salvage: Salvage) -> int | None:
    nxt = _next_chunk(data, pos + 1)
    salvage.resyncs += 1
    salvage.discarded_bytes += (len(data) if nxt is None else nxt) - pos
    return nxt


def _take(opcode: int, body: bytes, on_chunk: Callable[[list], None], on_meta: Callable[[Metadata], None],
          salvage: Salvage) -> None:
    """Hand one intact record to its callback. Raises one of ``_DAMAGE`` for a damaged one."""
    if opcode == Opcode.METADATA:
        on_meta(Metadata.read(ReadDataStream(BytesIO(body))))
    elif opcode == Opcode.CHUNK:
        contents = _chunk_contents(body)
        salvage.chunks += 1
        on_chunk(contents)


def _scan(src: Path, on_chunk: Callable[[list], None], on_meta: Callable[[Metadata], None],
          salvage: Salvage, progress: Callable[[int], None] | None) -> None:
    data = src.read_bytes()
    if data[:len(MAGIC)] != MAGIC:
        raise FleetError(f"{src}: not an MCAP file (bad magic): nothing to recover")
    pos: int | None = len(MAGIC)
    while pos is not None and pos + _HEAD.size <= len(data):
        opcode, length = _HEAD.unpack_from(data, pos)
        end = pos + _HEAD.size + length
        if opcode not in _KNOWN or end > len(data):  # a broken header, or a record cut short
            pos = _resync(data, pos, salvage)
            continue
        if progress:
            progress(end - pos)
        if opcode == Opcode.DATA_END:
            salvage.complete = True
            return
        try:
            _take(opcode, data[pos + _HEAD.size:end], on_chunk, on_meta, salvage)
        except _DAMAGE:
            if opcode == Opcode.CHUNK:
                salvage.bad_chunks += 1
            pos = _resync(data, pos, salvage)  # its length may be the damage: do not trust it
            continue
        pos = end
    if pos is not None:
        salvage.discarded_bytes += len(data) - pos  # a tail too short for a record header


def integrity(src: str | Path) -> Salvage:
    """Walk every record of ``src`` as recover does, writing nothing: damaged chunks, resyncs, completeness."""
    salvage = Salvage()
    _scan(Path(src), lambda _c: None, lambda _m: None, salvage, None)
    return salvage


_CHUNK = struct.Struct("<QQQII")  # message start and end time, uncompressed size, crc, compression name length


def _chunk_intact(data: bytes, body: int, end: int) -> bool:
    """Whether the Chunk record whose body is ``data[body:end]`` decompresses to its size, passes its CRC
    and holds whole records."""
    _start, _end, size, crc, n = _CHUNK.unpack_from(data, body)
    at = body + _CHUNK.size
    compression = data[at:at + n]
    (length,) = struct.unpack_from("<Q", data, at + n)
    raw = data[at + n + 8:at + n + 8 + length]
    if at + n + 8 + length != end or compression not in (b"zstd", b""):
        return False
    records = zstandard.decompress(raw, size) if compression else raw
    if len(records) != size or (crc and zlib.crc32(records) != crc):
        return False
    pos = 0
    while pos + _HEAD.size <= size:
        pos += _HEAD.size + _HEAD.unpack_from(records, pos)[1]
    return pos == size


def intact(src: str | Path) -> bool:
    """Whether every record of ``src`` is whole and every chunk passes its CRC, through to the data end.

    The quick yes of :func:`integrity` (struct and zlib over the file, no record objects): a log
    :func:`integrity` would find neither damage nor resyncs in gives True; anything unusual (a damaged or
    unknown record, a compression this writer does not use) gives False, and :func:`integrity` says what.
    """
    data = Path(src).read_bytes()
    if data[:len(MAGIC)] != MAGIC:
        return False
    pos = len(MAGIC)
    try:
        while pos + _HEAD.size <= len(data):
            opcode, length = _HEAD.unpack_from(data, pos)
            end = pos + _HEAD.size + length
            if opcode not in _KNOWN or end > len(data):
                return False
            if opcode == Opcode.DATA_END:
                return True
            if opcode == Opcode.CHUNK and not _chunk_intact(data, pos + _HEAD.size, end):
                return False
            if opcode == Opcode.METADATA:  # a few records: parsed as integrity parses them
                Metadata.read(ReadDataStream(BytesIO(data[pos + _HEAD.size:end])))
            pos = end
    except _DAMAGE:
        return False
    return False


def _summary_records(src: Path) -> tuple[dict[int, Schema], dict[int, Channel]]:
    """Schemas and channels from the summary section, when the file still has a readable one."""
    from mcap.reader import make_reader

    try:
        with open(src, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:
        return {}, {}
    if summary is None:
        return {}, {}
    return dict(summary.schemas), dict(summary.channels)


def recover(src: str | Path, out: IO[bytes], progress: Callable[[int], None] | None = None) -> Salvage:
    """Write every message of ``src`` that survives, in file order, as a finished log on ``out``.

    Raises:
        FleetError: ``src`` cannot be read or is not MCAP at all.
    """
    src = Path(src)
    metas: list[Metadata] = []
    salvage = Salvage()
    try:
        _scan(src, lambda _c: None, metas.append, salvage, None)  # pass 1: metadata goes first
        salvage = Salvage()
        writer = LogWriter(out)
        for m in metas:
            writer.metadata(m.name, dict(m.metadata))
        schemas, channels = _summary_records(src)  # a damaged first chunk must not orphan the rest

        def write_chunk(records: list) -> None:
            for r in records:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message) and r.channel_id in channels:
                    ch = channels[r.channel_id]
                    sch = schemas.get(ch.schema_id)
                    writer.write(ch.topic, r.log_time, r.data, sch.name if sch else "", sch.data if sch else b"",
                                 r.sequence)
                    salvage.messages += 1

        _scan(src, write_chunk, lambda _m: None, salvage, progress)
        writer.finish()
    except OSError as exc:
        raise FleetError(f"{src}: cannot read: {exc.strerror or exc}") from None
    return salvage
