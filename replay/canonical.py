"""The canonical order of a log and the one writer of tick groups, shared by the recorder and resim.

Messages are grouped by tick. Within a tick they are written sorted by key, keeping each
key's own order (one publisher per key, and zenoh keeps a publisher's order), then the derived
Foxglove channels of that tick. So a run gives the same file whatever order its messages
crossed the network in, and whoever writes it.

Dates: log time (and every derived message's timestamp) is an epoch plus the message's sim time
``t_ns``, so a viewer shows a real calendar date. A lockstep run uses the fixed epoch
``LOCKSTEP_EPOCH_NS`` (2025-01-01T00:00:00Z): two runs with the same seed stay byte-identical and
resim reproduces them. A realtime run uses the wall-clock time of its start (as the recorder saw
its first message), to the millisecond. The epoch is stored in the log's ``time`` metadata
(``epoch_ns``, ``basis``); the messages' own ``t_ns`` stay sim time.
"""

from __future__ import annotations

import functools
import itertools

import msgspec

from replay import foxglove as fg
from replay.derive import DeriveState, derive_tick
from replay.mcapio import LogWriter, read_log, read_metadata, schema_bytes
from schemas.codec import decode_as, encode, json_schema
from schemas.keys import type_for_key
from schemas.messages import Stamped

LOCKSTEP_EPOCH_NS = 1_735_689_600_000_000_000
"""2025-01-01T00:00:00Z [ns since 1970]: log time of sim time 0 in a lockstep run."""
TIME_METADATA = "time"
END_GRACE_S = 0.5
"""A recorder or live view keeps taking messages this long after the world's end event [s]."""


def time_metadata(epoch_ns: int, basis: str) -> dict[str, str]:
    """The ``time`` metadata record: the epoch [ns] added to sim time, and where it came from."""
    return {"epoch_ns": str(epoch_ns), "basis": basis}


def lockstep_time() -> tuple[int, dict[str, str]]:
    """The epoch of a lockstep (or resimulated) run and its metadata record."""
    return LOCKSTEP_EPOCH_NS, time_metadata(LOCKSTEP_EPOCH_NS, "lockstep: fixed epoch 2025-01-01T00:00:00Z + sim time")


def run_epoch(info: dict[str, str], first: Stamped, wall_ns: int) -> tuple[int, dict[str, str]]:
    """The log's epoch and ``time`` metadata: fixed for lockstep, the wall-clock start for realtime.

    A realtime run's epoch is ``wall_ns`` (when its first message ``first`` arrived) less that
    message's sim time, rounded to the millisecond.
    """
    if info.get("clock") != "realtime":
        return lockstep_time()
    epoch = (wall_ns - max(first.t_ns, 0)) // 1_000_000 * 1_000_000
    return epoch, time_metadata(epoch, "realtime: wall-clock start of the run + sim time")


def log_epoch_ns(meta: dict[str, dict[str, str]]) -> int:
    """The epoch of a log from its metadata (0 for logs written before dates: log time = sim time)."""
    try:
        return int(meta.get(TIME_METADATA, {}).get("epoch_ns", "0"))
    except ValueError:
        return 0


Item = tuple[str, int, Stamped, bytes]
"""(key, log time [ns], decoded message, raw bytes) of one buffered message."""


OUT_OF_BAND_TICKS = 64
"""A message this many ticks away from the newest tick is out of band (see ``TickBuffer.add``)."""
MAX_LOG_TIME_NS = 2**63 - 1


class TickBuffer:
    """Holds messages until their tick can no longer receive more, then hands them out in order."""

    def __init__(self, lag: int = 2) -> None:
        self.lag = lag
        self.groups: dict[int, list[tuple[str, int, int, Stamped, bytes]]] = {}
        self.max_tick = 0
        self.max_t_ns = 0
        self._arrival = 0

    def add(self, key: str, msg: Stamped, data: bytes) -> None:
        """Buffer one message. Operators' messages (tick -1) join the newest tick and its time, and
        so does a message whose tick is far from the run's (``OUT_OF_BAND_TICKS``: forged or broken):
        it is kept as evidence, but it cannot move the timeline, hold memory or overflow a log time."""
        tick, t_ns = msg.tick, msg.t_ns
        if tick < 0 or t_ns < 0 or abs(tick - self.max_tick) > OUT_OF_BAND_TICKS or t_ns > MAX_LOG_TIME_NS:
            tick, t_ns = self.max_tick, self.max_t_ns
        self.max_tick = max(self.max_tick, tick)
        self.max_t_ns = max(self.max_t_ns, t_ns)
        self._arrival += 1
        self.groups.setdefault(tick, []).append((key, self._arrival, t_ns, msg, data))

    def ready(self, everything: bool = False) -> list[tuple[int, list[Item]]]:
        """Every complete tick (``lag`` ticks behind the newest, or all), as (tick, items) in order."""
        out = []
        for tick in sorted(t for t in self.groups if everything or t <= self.max_tick - self.lag):
            group = sorted(self.groups.pop(tick))  # by key, then arrival (unique: nothing further is compared)
            out.append((tick, [(key, t_ns, msg, data) for key, _, t_ns, msg, data in group]))
        return out


@functools.lru_cache(maxsize=32)
def _derived_schema(typ: type) -> tuple[str, bytes]:
    return fg.schema_name(typ), schema_bytes(json_schema(typ))


def _splice_path(head: bytes, poses: list[bytes]) -> bytes:
    """A PosesInFrame's JSON from its encoding without poses (``head``) and its poses' encodings."""
    return b"".join((head[:-2], b",".join(poses), b"]}"))


def _splice_holds() -> bool:
    """Whether a PosesInFrame spliced from its parts is what msgspec encodes (poses its last field, compact JSON)."""
    path = tuple(fg.pose(0.5 * i, -0.25, 0.0, 0.1 * i) for i in range(3))
    whole = fg.PosesInFrame(timestamp=fg.Time(sec=1, nsec=2), frame_id="world", poses=path)
    empty = msgspec.structs.replace(whole, poses=())
    return encode(whole) == _splice_path(encode(empty), [encode(p) for p in path])


_SPLICE = _splice_holds()


class TickWriter:
    """Writes tick groups to a LogWriter: raw messages byte for byte, then their derived channels.

    A trajectory (``/viz/path/<id>``, PosesInFrame) is mostly the poses of the one before on its
    topic: their encodings are kept and spliced, only new poses are encoded (the same bytes).
    """

    def __init__(self, writer: LogWriter, derive: bool = True, epoch_ns: int = 0) -> None:
        self.writer = writer
        self.derive = derive
        self.epoch_ns = epoch_ns
        self.state = DeriveState(epoch_ns=epoch_ns)
        self.ticks = 0
        self._paths: dict[str, tuple[tuple[fg.Pose, ...], list[bytes]]] = {}

    def set_epoch(self, epoch_ns: int) -> None:
        """Date the log: from now on log times and timestamps are ``epoch_ns`` + sim time (before any tick)."""
        self.epoch_ns = epoch_ns
        self.state = msgspec.structs.replace(self.state, epoch_ns=epoch_ns)

    def _encode_path(self, topic: str, msg: fg.PosesInFrame) -> bytes:
        """``encode(msg)``, reusing the encoded poses of the last trajectory on ``topic`` it continues."""
        poses = msg.poses
        old, parts = self._paths.get(topic, ((), []))
        keep = 0
        if poses and old:
            first = poses[0]
            k = next((i for i, p in enumerate(old) if p is first), -1)  # where the new path starts in the old
            if k >= 0 and len(old) - k <= len(poses) and all(a is b for a, b in zip(old[k:], poses, strict=False)):
                keep = len(old) - k
                parts = parts[k:]
        encoded = parts[:keep] + [encode(p) for p in poses[keep:]]
        self._paths[topic] = (poses, encoded)
        return _splice_path(encode(msgspec.structs.replace(msg, poses=())), encoded)

    def write_group(self, items: list[Item]) -> None:
        """Write one tick's messages (already in canonical order) and what derives from them."""
        w = self.writer
        epoch = self.epoch_ns
        write_many = getattr(w, "write_many", None)
        if write_many is not None:
            write_many([(key, epoch + t_ns, data) for key, t_ns, _msg, data in items])
        else:
            for key, t_ns, _msg, data in items:
                w.write(key, epoch + t_ns, data)
        self.ticks += 1
        if not self.derive or not items:
            return
        t_ns = max(t for _, t, _, _ in items)
        self.state, derived = derive_tick(self.state, t_ns, [m for _, _, m, _ in items])
        for topic, struct in derived:
            name, schema = _derived_schema(type(struct))
            path = _SPLICE and type(struct) is fg.PosesInFrame
            data = self._encode_path(topic, struct) if path else encode(struct)  # type: ignore[arg-type]
            w.write(topic, epoch + t_ns, data, name, schema)

    def write_ready(self, groups: list[tuple[int, list[Item]]]) -> None:
        """Write every group ``TickBuffer.ready`` handed out."""
        for _tick, items in groups:
            self.write_group(items)


def rewrite_journal(src, dst, ns: str, points: list[int], prefix: int = 0, buf: TickBuffer | None = None,
                    ticks: TickWriter | None = None) -> int:
    """Write the canonical log of a recorder's file ``src`` that became a journal to ``dst``.

    ``src`` holds ``prefix`` messages written canonically, then the journal: messages as they
    arrived. Metadata goes first, then the canonical part as it is, then the journal through
    ``buf`` and ``ticks`` (the recorder's tick buffer and canonical writer, as they were when the
    file became a journal; the writer's derivation state and epoch carry on, its sink is ``dst``
    now), the buffer handing out its ready ticks after the journal message counts ``points``
    (where the recorder's loop wrote), everything at the end. That gives the bytes of a recorder
    that kept up, rewritten by ``copy_canonical``. Returns the number of messages written.
    """
    w = LogWriter(dst, ns)
    for name, data in read_metadata(src).items():
        w.metadata(name, data)
    buf = buf or TickBuffer()
    tw = TickWriter(w, derive=ticks.derive, epoch_ns=ticks.epoch_ns) if ticks is not None else TickWriter(w)
    if ticks is not None:
        tw.state = ticks.state
    messages = read_log(src)
    for m in itertools.islice(messages, prefix):
        w.write(m.topic, m.log_time_ns, m.data, m.schema_name, m.schema, m.sequence)
    types: dict[str, type] = {}
    marks = iter(points)
    mark = next(marks, -1)
    for n, m in enumerate(messages, 1):
        key = m.topic
        typ = types.get(key)
        if typ is None:
            typ = types[key] = type_for_key(ns, key)
        data = m.data
        buf.add(key, decode_as(data, typ), data)
        if n == mark:
            tw.write_ready(buf.ready())
            mark = next(marks, -1)
    tw.write_ready(buf.ready(everything=True))
    w.finish()
    return w.count
