"""Recorder process: subscribes to every key of the namespace and writes it, byte for byte, to MCAP.

Messages are grouped by tick; a tick is written once the fleet is two ticks further on, in the
canonical order of replay.canonical (the same writer resim uses), followed by its derived
Foxglove channels.

Crash safety: while recording, the chunk in progress is closed and flushed at least every
``flush_s`` of wall time, so a killed recorder loses at most that much (``fleet replay
recover`` salvages the rest). Those flushes depend on wall time, so on a clean stop the file
is rewritten once into canonical form (chunks closed on size only, metadata first): two
lockstep runs with the same seed then give byte-identical files.

A flood (the recorder behind by thousands of messages, loop after loop) turns the file into a
journal for the rest of the run (``_Live``): messages written as they arrive, checked but not
derived, several times faster; the final rewrite derives what the live writer would have, so
the file is the same. A recorder killed during a flood leaves a salvage whose messages after
the switch are in arrival order, without their derived channels.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec

from replay.canonical import (
    END_GRACE_S,
    MAX_LOG_TIME_NS,
    TIME_METADATA,
    TickBuffer,
    TickWriter,
    rewrite_journal,
    run_epoch,
)
from replay.mcapio import LogWriter, Tee, copy_canonical
from schemas import keys
from schemas.codec import decoder
from schemas.messages import Event, Stamped
from transport.bus import KEY_CACHE, BulkInbox, BusOptions, Presence, StopFlag, connected, open_session, run_info

log = logging.getLogger("fleet.record")


@dataclass(frozen=True)
class RecordStats:
    """What a recording did: messages written (raw and derived), bad messages dropped, wall times.

    ``busy_s`` runs from the first message to the end event having been taken in and every
    message before it written (but the last ``TickBuffer.lag`` ticks): the sustained rate is
    ``raw / busy_s``; ``busy_cpu_s`` is the CPU time (every thread) the process
    used meanwhile (on a loaded machine ``raw / busy_cpu_s`` is the rate it could sustain).
    """

    raw: int
    written: int
    bad: int
    busy_s: float
    receive_s: float
    finish_s: float
    busy_cpu_s: float = 0.0
    journal_from: int = -1
    """The raw message from which the file was a journal (the recorder fell behind), -1 if it kept up."""


class _Live:
    """The recording in progress: what it writes as messages arrive, and the wall-clock flush.

    The canonical writer runs live (raw messages by tick, then their derived channels), so a
    killed recorder's salvaged file is the canonical log as far as it went. A recorder that falls
    behind (``JOURNAL_AFTER`` loops in a row found a full batch waiting: a flood), and has no live
    view, turns its file into a journal for the rest of the run: every message as it arrives,
    nothing derived, the points where the tick buffer would have handed out its ready ticks
    remembered (``points``). The final rewrite (``canonical.rewrite_journal``) copies the canonical
    part and takes the journal through the buffer and writer left as they were: the same bytes
    as a recorder that kept up. Deriving the Foxglove channels is most of a recorder's work, so a
    journal takes messages several times faster; what it costs is a salvage (of a recorder killed
    during the flood) of every message after the switch in arrival order, without derived channels.
    """

    def __init__(self, writer: LogWriter, flush_s: float, view=None, journal_after: int | None = None) -> None:
        self.writer = writer
        self.ticks = TickWriter(Tee(writer, view) if view is not None else writer)
        self.buf = TickBuffer()
        self.journal = False
        self.journal_after = None if view is not None else JOURNAL_AFTER if journal_after is None else journal_after
        self._full = 0
        self.prefix = 0
        """Messages (derived ones included) the file held when it became a journal."""
        self.journal_start = 0
        """Raw messages taken before the file became a journal."""
        self.epoch_ns = 0
        self.points: list[int] = []
        """Journal messages taken when the loop wrote (the buffer's hand-out points)."""
        self._max_t_ns = 0
        self.flush_s = flush_s
        self.last_flush = time.monotonic()
        self.raw = 0
        self.first = self.end = 0.0
        self.first_cpu = self.end_cpu = 0.0

    def ended(self) -> None:
        """The run's end (event or the world gone) was seen (the first time counts)."""
        self.end = self.end or time.monotonic()

    def pace(self, full: bool) -> None:
        """After a loop: ``full`` if it found a full batch waiting. Falling behind, the file becomes a journal."""
        if self.journal or self.journal_after is None:
            return
        self._full = self._full + 1 if full else 0
        if self._full >= self.journal_after:
            self.journal = True
            self.prefix, self.journal_start = self.writer.count, self.raw
            self._max_t_ns = self.buf.max_t_ns
            log.info("recorder behind (a flood): journal from message %d on, canonical at the end", self.raw)

    def take(self, batch: list) -> None:
        """Take every (key, message, bytes) of ``batch``: into the tick buffer, or the journal."""
        if not batch:
            return
        if not self.raw:
            self.first, self.first_cpu = time.monotonic(), time.process_time()
        self.raw += len(batch)
        if not self.journal:
            for key, msg, data in batch:
                self.buf.add(key, msg, data)
            return
        self.writer.write_many(self._stamped(batch))

    def _stamped(self, batch: list):
        """(key, log time, bytes) of every message: a journal's log time only places a message for a salvage
        (``fleet replay recover``): sim time, a forged or broken one replaced by the latest seen (no overflow)."""
        epoch, top = self.epoch_ns, self._max_t_ns
        for key, msg, data in batch:
            t_ns = msg.t_ns
            if t_ns > top:
                if t_ns > MAX_LOG_TIME_NS:
                    t_ns = top
                else:
                    top = self._max_t_ns = t_ns
            elif t_ns < 0:
                t_ns = top
            yield key, epoch + t_ns, data

    def write(self, everything: bool = False) -> None:
        if not self.journal:
            self.ticks.write_ready(self.buf.ready(everything))
        elif self.raw > self.journal_start and (not self.points or self.points[-1] != self.raw - self.journal_start):
            self.points.append(self.raw - self.journal_start)  # the buffer would have handed out ready ticks here
        if self.end and not self.end_cpu:  # what came before the end is written: the busy period stops
            self.end, self.end_cpu = time.monotonic(), time.process_time()
        if time.monotonic() - self.last_flush >= self.flush_s:
            self.writer.flush()
            self.last_flush = time.monotonic()

    def rewrite(self, src: Path, dst, ns: str) -> int:
        """The final, canonical file of this recording (``src``, finished) into ``dst``; messages written."""
        if not self.journal:
            return copy_canonical(src, dst, ns)
        return rewrite_journal(src, dst, ns, self.points, self.prefix, self.buf, self.ticks)


JOURNAL_AFTER = 4
"""Loops in a row with a full batch waiting (``DRAIN_MAX``: the recorder is behind) that make the file a journal."""


DRAIN_MAX = 2048
"""Messages a loop of the recorder takes at most: a flood is written in batches, not held whole in memory
(where the garbage collector would go over it again and again)."""


class _Inbox(BulkInbox):
    """A BulkInbox whose ``drain`` decodes with each key's decoder directly (the recorder's hot path).

    The first message of a key, and any message that does not decode, goes through the Inbox's own
    decoding (which checks the key, counts and logs bad messages): the same messages come out.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        self._decoders: dict[str, msgspec.json.Decoder] = {}

    def drain(self, limit: int = DRAIN_MAX) -> list[tuple[str, Stamped, bytes]]:
        """The messages already waiting (``limit`` at most), decoded, without blocking."""
        out: list[tuple[str, Stamped, bytes]] = []
        append, take, decoders, slow = out.append, self._try, self._decoders, self._decode
        while len(out) < limit and (sample := take()) is not None:
            key = str(sample.key_expr)
            dec = decoders.get(key)
            if dec is not None:
                data = sample.payload.to_bytes()
                try:
                    append((key, dec.decode(data), data))
                    continue
                except (msgspec.ValidationError, msgspec.DecodeError):
                    pass
            got = slow(sample)
            if got is not None:
                append(got)
                if len(decoders) < KEY_CACHE:  # bounded: forged keys cannot grow it without end
                    decoders[key] = decoder(type(got[1]))
        return out


def _start(live: _Live, info: dict[str, str], first: Stamped) -> None:
    """On the first message: the run description and the log's dates go first into the file."""
    live.writer.metadata("run", info)
    epoch, meta = run_epoch(info, first, time.time_ns())
    live.writer.metadata(TIME_METADATA, meta)
    live.ticks.set_epoch(epoch)
    live.epoch_ns = epoch


LOST_END_GRACE_S = 3.0
"""How long the recorder waits for the end event when the world's liveliness token went before it
arrived: zenoh keeps no order across keys, and on a loaded machine the world's last event came later
than the usual grace (a fresh-clone CI run recorded a run without it). A world that died sends none,
so its recording ends this much later."""


LAST_TAKE_S = 5.0
"""After its grace, the recorder takes what is still waiting for this long at most: a process that keeps
publishing after the world has gone cannot keep it running."""


def _receive(session, bus: BusOptions, live: _Live, stop: StopFlag) -> int:
    """Record until the world has ended the run (plus a short grace) or a stop signal; returns bad messages.

    The run is over when the world's liveliness token has gone (the world leaves after its end
    event, or died), not on an end event alone: anyone on the bus could forge one. The recorder
    leaves only once the grace is over and no message is waiting: it runs niced, and on a loaded
    machine it could get the CPU back after its grace had run out, with the world's last messages
    (the end event) received but not yet taken (a run so recorded lacked its end event).
    """
    ns = bus.ns
    inbox = _Inbox(session, ns, (keys.all_key(ns),))
    world = Presence(session, keys.alive_key(ns, "world", "*"))
    token = session.liveliness().declare_token(keys.alive_key(ns, "recorder", "recorder"))
    end_at: float | None = None
    saw_end = False
    next_check = 0.0
    try:
        while not stop:
            item = inbox.recv(0.05)
            late = time.monotonic() - end_at if end_at is not None else -1.0
            if late >= 0.0 and (item is None or late >= LAST_TAKE_S):
                break  # the grace is over and nothing is waiting (or someone keeps sending after the end)
            batch = [item, *inbox.drain()] if item is not None else []
            if batch and not live.raw:
                _start(live, run_info(session, ns, 2.0) or {"unavailable": "world did not answer"}, batch[0][1])
            live.take(batch)
            if any(isinstance(msg, Event) and msg.kind == "end" for _, msg, _ in batch):
                live.ended()
                saw_end = True
                if end_at is not None:  # the world left first; its end event has come: the usual grace
                    end_at = min(end_at, time.monotonic() + END_GRACE_S)
            if end_at is None and time.monotonic() >= next_check:
                next_check = time.monotonic() + 0.1
                world.poll()
                if world.seen and (not world.alive or not connected(session, bus)):
                    live.ended()
                    end_at = time.monotonic() + (END_GRACE_S if saw_end else LOST_END_GRACE_S)
            live.write()
            live.pace(len(batch) > DRAIN_MAX)
    finally:
        token.undeclare()
        world.close()
        inbox.close()
    return inbox.bad


def record(out: Path, bus: BusOptions, stop: StopFlag, flush_s: float = 0.5, view=None) -> RecordStats:
    """Record the fleet of ``bus.ns`` into ``out``; on a clean stop rewrite it canonically.

    ``view`` (a ``replay.live.LiveSink``) also gets every message written, as it is written.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(out, "wb") as f, open_session(bus) as session:
        live = _Live(LogWriter(f, bus.ns), flush_s, view)
        bad = _receive(session, bus, live, stop)
        live.write(everything=True)
        if bad:
            live.writer.metadata("recorder", {"dropped_bad_messages": str(bad)})
        live.writer.finish()
    t1 = time.monotonic()
    tmp = out.with_name(out.name + ".tmp")
    with open(tmp, "wb") as f:
        written = live.rewrite(out, f, bus.ns)
    os.replace(tmp, out)
    busy = (live.end or t1) - live.first if live.raw else 0.0
    busy_cpu = (live.end_cpu or time.process_time()) - live.first_cpu if live.raw else 0.0
    return RecordStats(raw=live.raw, written=written, bad=bad, busy_s=busy, receive_s=t1 - t0,
                       finish_s=time.monotonic() - t1, busy_cpu_s=busy_cpu,
                       journal_from=live.journal_start if live.journal else -1)


def run_recorder(out: Path, bus: BusOptions, stop: StopFlag, flush_s: float = 0.5, foxglove: str = "") -> int:
    """Record until the run ends or a stop signal; returns the number of messages written.

    ``foxglove`` (``HOST:PORT``): also serve every message live over the Foxglove WebSocket protocol.
    """
    view = None
    if foxglove:
        from replay.live import LiveSink, describe, parse_address

        view = LiveSink(bus.ns, *parse_address(foxglove))
        print(describe(view.url()), flush=True)
    try:
        stats = record(out, bus, stop, flush_s, view)
    finally:
        if view is not None:
            view.close()
    log.info("recorded %d fleet messages (%d with derived channels), %d bad dropped, %.2f s + %.2f s rewrite%s",
             stats.raw, stats.written, stats.bad, stats.receive_s, stats.finish_s,
             f" (a journal from message {stats.journal_from} on)" if stats.journal_from >= 0 else "")
    return stats.written
