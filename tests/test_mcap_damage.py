"""Damaged logs: validate fails on every damage recover finds, and recover resynchronises past a
broken record to keep every intact chunk."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from replay.golden import golden_path
from replay.mcapio import read_log
from replay.recover import integrity, recover
from replay.validate import validate_log
from schemas.errors import FleetError

GOLDEN = golden_path("diamond").read_bytes()


def _chunks() -> list[tuple[int, int]]:
    """(record offset, record length) of every chunk of the golden, from its index."""
    with open(golden_path("diamond"), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(ci.chunk_start_offset, ci.chunk_length) for ci in summary.chunk_indexes]


@pytest.mark.parametrize("k", [0, 5])  # 0: the chunk that defines every channel
def test_a_flipped_chunk_length_loses_that_chunk_only(tmp_path: Path, k: int) -> None:
    chunks = _chunks()
    total = sum(1 for _ in read_log(golden_path("diamond")))
    off, length = chunks[k]
    data = bytearray(GOLDEN)
    data[off + 1 + 2] ^= 0x40  # a byte of the chunk record's 8-byte length
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    s = recover(bad, io.BytesIO())
    assert s.bad_chunks + s.resyncs >= 1 and s.chunks == len(chunks) - 1
    kept = s.messages
    per_chunk = total / len(chunks)
    assert kept >= total - 2 * per_chunk  # the issue saw 6,273 of 9,553 kept (66 %) for one such byte
    rep = validate_log(bad)
    assert rep.problems and rep.truncated and "damaged" in rep.problems[0]
    assert length > 0


SMALL = golden_path("leader_alone").read_bytes()
"""The sweep's log: the smallest golden (one robot), so each of its 150 flips costs a quarter of the diamond's
validation; every record kind of a fleet log is in it."""


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(pos=st.integers(min_value=8, max_value=len(SMALL) - 9), bit=st.integers(0, 7))
def test_validate_never_passes_a_log_recover_finds_damaged(tmp_path: Path, pos: int, bit: int) -> None:
    data = bytearray(SMALL)
    data[pos] ^= 1 << bit
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(data))
    try:
        rep = validate_log(bad)
    except FleetError:
        return  # not readable at all: a clear error
    if not rep.problems:
        s = integrity(bad)
        assert not s.bad_chunks and not s.resyncs, f"validate passed a log with damage at byte {pos}"


@pytest.mark.parametrize(("k", "where"), [(1, "crc"), (5, "crc"), (5, "data")])
def test_replay_check_refuses_a_damaged_log_before_checking(tmp_path: Path, k: int, where: str) -> None:
    """A byte flipped in a chunk's CRC (its data still decompresses and decodes: check used to call the log
    identical) or inside its compressed data: check says damaged, never 'identical'."""
    from replay.check import check_log

    off, length = _chunks()[k]
    data = bytearray(GOLDEN)
    # a chunk record: opcode, length, start and end time, uncompressed size (8 bytes each), then the CRC
    data[off + 1 + 8 + 24 if where == "crc" else off + length // 2] ^= 0x10
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert integrity(bad).bad_chunks == 1
    with pytest.raises(FleetError, match="damaged: 1 chunk"):
        check_log(bad, jobs=1)
    assert check_log(golden_path("diamond"), jobs=1).divergence is None  # the intact one still checks


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(pos=st.integers(min_value=0, max_value=len(SMALL) - 1), bit=st.integers(0, 7), cut=st.booleans())
def test_the_quick_intact_walk_never_passes_what_integrity_finds_damaged(tmp_path: Path, pos: int, bit: int,
                                                                          cut: bool) -> None:
    """replay check's quick walk (struct and zlib, no record objects) says intact only of a log the full walk
    finds no damage in: a flipped bit or a log cut short anywhere."""
    from replay.recover import intact

    data = bytearray(SMALL)
    if cut:
        del data[pos:]
    else:
        data[pos] ^= 1 << bit
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(data))
    if intact(bad):
        s = integrity(bad)
        assert not s.bad_chunks and not s.resyncs and s.complete, f"intact() passed damage at byte {pos}"


def test_the_quick_intact_walk_passes_every_golden() -> None:
    from replay.golden import GOLDEN
    from replay.recover import intact

    assert all(intact(golden_path(name)) for name in GOLDEN)
