"""Recorder process: subscribes to every key of the namespace and writes it, byte for byte, to MCAP.

Messages are grouped by tick and a tick is written once the fleet is two ticks further on, in
a canonical order (key, then the publisher's own order), so two lockstep runs with the same
seed give byte-identical files whatever the arrival order across processes was.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from fleet.bus import BusOptions, Inbox, Publishers, StopFlag, fetch, open_session
from replay.mcapio import LogWriter
from schemas import keys
from schemas.messages import Event, Stamped

log = logging.getLogger("fleet.record")


class TickBuffer:
    """Holds messages until their tick can no longer receive more, then yields them in order."""

    def __init__(self, lag: int = 2) -> None:
        self.lag = lag
        self.groups: dict[int, list[tuple[str, int, int, bytes]]] = {}
        self.max_tick = 0
        self._arrival = 0

    def add(self, key: str, msg: Stamped, data: bytes) -> None:
        """Buffer one message (operators' tick -1 messages go to the newest tick)."""
        tick = msg.tick if msg.tick >= 0 else self.max_tick
        self.max_tick = max(self.max_tick, tick)
        self._arrival += 1
        self.groups.setdefault(tick, []).append((key, self._arrival, msg.t_ns, data))

    def ready(self, everything: bool = False) -> list[tuple[str, int, bytes]]:
        """Messages of every complete tick, canonical order: (tick, key, arrival within key)."""
        out = []
        for tick in sorted(t for t in self.groups if everything or t <= self.max_tick - self.lag):
            group = sorted(self.groups.pop(tick), key=lambda m: (m[0], m[1]))
            out += [(key, t_ns, data) for key, _, t_ns, data in group]
        return out


def run_info(session, ns: str, timeout_s: float) -> dict[str, str]:
    """The world's run description (scenario, seed, clock, versions), or {} if it does not answer."""
    data = fetch(session, keys.run_key(ns), timeout_s)
    if data is None:
        return {}
    try:
        return {k: str(v) for k, v in json.loads(data).items()}
    except (ValueError, AttributeError):
        return {}


def run_recorder(out: Path, bus: BusOptions, stop: StopFlag, flush_s: float = 1.0) -> int:
    """Record until the world's end event (plus a short grace) or a stop signal. Returns messages written."""
    ns = bus.ns
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as f, open_session(bus) as session:
        writer = LogWriter(f, ns)
        inbox = Inbox(session, ns, (keys.all_key(ns),))
        token = session.liveliness().declare_token(keys.alive_key(ns, "recorder", "recorder"))
        buf, info, end_at = TickBuffer(), {}, None
        last_flush = time.monotonic()
        try:
            while not stop and (end_at is None or time.monotonic() < end_at):
                item = inbox.recv(0.05)
                if item is not None:
                    key, msg, data = item
                    buf.add(key, msg, data)
                    if isinstance(msg, Event) and msg.kind == "end":
                        end_at = time.monotonic() + 0.5
                    if not info:
                        info = run_info(session, ns, 2.0) or {"unavailable": "world did not answer"}
                        writer.metadata("run", info)
                for key, t_ns, data in buf.ready():
                    writer.write(key, t_ns, data)
                if time.monotonic() - last_flush >= flush_s:
                    f.flush()
                    last_flush = time.monotonic()
            for key, t_ns, data in buf.ready(everything=True):
                writer.write(key, t_ns, data)
            if inbox.bad:
                writer.metadata("recorder", {"dropped_bad_messages": str(inbox.bad)})
            writer.finish()
        finally:
            token.undeclare()
            inbox.close()
    return writer.count
