"""``replay recover``: salvage every complete chunk of a truncated or damaged MCAP log.

The indexed reader needs the summary at the end of the file, which a killed recorder never
wrote. This walks the records from the start instead (as mcap.stream_reader.StreamReader does),
keeps every complete, intact chunk, skips a damaged one, stops at the first incomplete record,
and writes what it kept through the canonical LogWriter (metadata first, original log times and
sequence numbers), so the result reads back with any MCAP reader.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterator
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

    @property
    def lost(self) -> bool:
        """True when messages may be missing: a damaged chunk, or the data section cut short."""
        return self.bad_chunks > 0 or not self.complete


def _records(f: IO[bytes], size: int, salvage: Salvage) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of every complete record after the magic, up to the first incomplete one."""
    pos = len(MAGIC)
    while pos + _HEAD.size <= size:
        f.seek(pos)
        opcode, length = _HEAD.unpack(f.read(_HEAD.size))
        if pos + _HEAD.size + length > size:
            break
        yield opcode, f.read(length)
        pos += _HEAD.size + length
        if opcode == Opcode.DATA_END:
            salvage.complete = True
            return
    salvage.discarded_bytes = size - pos


def _chunk_contents(body: bytes) -> list:
    """Schemas, channels and messages of one chunk (CRC checked). Raises on a damaged chunk."""
    return breakup_chunk(Chunk.read(ReadDataStream(BytesIO(body))), validate_crc=True)


def _scan(src: Path, on_chunk: Callable[[list], None], on_meta: Callable[[Metadata], None],
          salvage: Salvage, progress: Callable[[int], None] | None) -> None:
    size = src.stat().st_size
    with open(src, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise FleetError(f"{src}: not an MCAP file (bad magic): nothing to recover")
        for opcode, body in _records(f, size, salvage):
            if progress:
                progress(len(body) + _HEAD.size)
            if opcode == Opcode.METADATA:
                on_meta(Metadata.read(ReadDataStream(BytesIO(body))))
            elif opcode == Opcode.CHUNK:
                try:
                    contents = _chunk_contents(body)
                except (McapError, ValueError, struct.error, zstandard.ZstdError):  # CRC errors are ValueErrors
                    salvage.bad_chunks += 1
                    continue
                salvage.chunks += 1
                on_chunk(contents)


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
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}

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
