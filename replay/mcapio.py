"""MCAP writing and reading for fleet logs: one channel per key, JSON messages, JSON Schemas.

The writer's library string is pinned and log times are sim time, so the same messages in the
same order always give the same file bytes.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from schemas.codec import json_schema
from schemas.errors import FleetError
from schemas.keys import type_for_key

LIBRARY = "pioneer-fleet"
PROFILE = ""
CHUNK_SIZE = 64 * 1024


class LogWriter:
    """Writes keyed messages to an MCAP stream, registering schemas and channels on first use."""

    def __init__(self, stream: IO[bytes], ns: str, chunk_size: int = CHUNK_SIZE) -> None:
        self.ns = ns
        self.stream = stream
        self._w = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0

    def schema_id(self, name: str, schema: dict[str, Any]) -> int:
        """Register (once) a JSON Schema under ``name``; returns its id."""
        if name not in self._schemas:
            data = json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()
            self._schemas[name] = self._w.register_schema(name=name, encoding="jsonschema", data=data)
        return self._schemas[name]

    def channel_id(self, topic: str, schema_name: str = "", schema: dict[str, Any] | None = None) -> int:
        """Register (once) a channel for ``topic``. Fleet keys get their message type's schema."""
        if topic not in self._channels:
            if schema is None:
                typ = type_for_key(self.ns, topic)
                if typ is None:
                    raise FleetError(f"no schema known for topic {topic!r}")
                schema_name, schema = f"fleet.{typ.__name__}", json_schema(typ)
            sid = self.schema_id(schema_name, schema)
            self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        return self._channels[topic]

    def write(self, topic: str, t_ns: int, data: bytes, schema_name: str = "", schema: dict[str, Any] | None = None) -> None:
        """Append one message; log and publish time are sim time ``t_ns``."""
        cid = self.channel_id(topic, schema_name, schema)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        self._w.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        self.count += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """Add a metadata record (string to string)."""
        self._w.add_metadata(name, data)

    def finish(self) -> None:
        """Write the summary and close the MCAP structure (the stream stays open)."""
        self._w.finish()


class Logged:
    """One message read back from a log."""

    __slots__ = ("data", "log_time_ns", "schema_name", "sequence", "topic")

    def __init__(self, topic: str, log_time_ns: int, sequence: int, data: bytes, schema_name: str) -> None:
        self.topic, self.log_time_ns, self.sequence, self.data, self.schema_name = (
            topic, log_time_ns, sequence, data, schema_name)


def read_log(path: str | Path) -> Iterator[Logged]:
    """Every message of an MCAP file in file order.

    Raises:
        FleetError: the file cannot be opened or is not a readable MCAP file.
    """
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                yield Logged(channel.topic, msg.log_time, msg.sequence, msg.data, schema.name if schema else "")
    except OSError as exc:
        raise FleetError(f"{path}: cannot read log: {exc.strerror}") from None
    except Exception as exc:  # mcap raises several unrelated types for a damaged file
        if isinstance(exc, FleetError):
            raise
        raise FleetError(f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})") from None


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Every metadata record of a log, by name."""
    try:
        with open(path, "rb") as f:
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    except OSError as exc:
        raise FleetError(f"{path}: cannot read log: {exc.strerror}") from None
