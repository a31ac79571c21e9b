"""The only zenoh import: session configuration, typed publish/receive helpers, stop signals.

Topology by default: the world opens its session in router mode and listens on one loopback
endpoint; every other process (agents, recorder, operators) opens a client session that
connects to it. Multicast scouting is always off, so nothing is discovered or listened on
beyond the endpoints given. A user can instead give ``--mode peer`` and their own endpoints,
or a zenoh config file (TLS, authentication, access control) for multi-host use.
"""

from __future__ import annotations

import json
import logging
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from queue import Empty, SimpleQueue
from typing import Any, NamedTuple

import zenoh

from schemas import keys
from schemas.codec import decode_as, encode
from schemas.errors import FleetError, SchemaMismatch
from schemas.keys import type_for_key
from schemas.messages import Stamped
from transport.ratelog import RateLimitedLog

log = logging.getLogger("transport.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
CONNECT_TIMEOUT_MS = 2000
"""How long a client or peer tries to reach its endpoints before it gives up [ms]."""
KEY_CACHE = 4096
"""How many keys' message types an Inbox remembers."""
MAX_MESSAGE_BYTES = 256 * 1024
"""An Inbox drops a message larger than this as it arrives, before it waits in the queue (counted as
bad): a flood of huge forgeries cannot pile up in memory. The fleet's own messages stay far below it
(a 60-robot frame is some 15 kB); the world's map (``world/map``) may be as large as MAX_MAP_BYTES."""
MAX_MAP_BYTES = 64 * 1024 * 1024
_RUST_PATH = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


@dataclass(frozen=True)
class BusOptions:
    """How a process joins the fleet's zenoh network."""

    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    config_file: str = ""
    ns: str = "fleet/default"
    config_json: str = ""
    """A config's text instead of a file (what ``fleet up`` hands a process: ``transport.handover``)."""



def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_config(opts: BusOptions) -> zenoh.Config:
    """A zenoh Config for ``opts``: multicast scouting and shared memory off, explicit endpoints only.

    Raises:
        FleetError: the config file cannot be read or an option is rejected by zenoh.
    """
    try:
        if opts.config_json:
            conf = zenoh.Config.from_json5(opts.config_json)
        else:
            conf = zenoh.Config.from_file(opts.config_file) if opts.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(opts.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Processes share nothing but the network: zenoh's shared-memory transport (on by default, it puts
        # every payload of 3 kB or more on the same host into a 16 MB /dev/shm pool that each peer maps) is
        # off. A pool costs each process 16 MB of resident memory per peer pool it maps, and its segments are
        # files any process of the same user can read.
        conf.insert_json5("transport/shared_memory/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
        if opts.mode != "router" and conf.get_json("connect/timeout_ms") == "null":
            # A client or peer that cannot reach its endpoint fails fast (2 s) instead of waiting;
            # a config file may give its own (a lossy radio link needs longer to connect).
            conf.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise FleetError(f"bad zenoh configuration: {exc}") from None
    return conf


def describe_open_error(opts: BusOptions, exc: Exception) -> str:
    """One line for a session that zenoh refused to open, naming the endpoint, without Rust paths."""
    text = _RUST_PATH.sub("", str(exc)).strip()
    if opts.listen and ("address already in use" in text.lower() or "can not create a new" in text.lower()
                        or "bind" in text.lower()):
        return f"cannot listen on {', '.join(opts.listen)}: the port is in use (another fleet?): {text}"
    if opts.connect and not opts.listen:
        return (f"cannot reach {', '.join(opts.connect)} within {CONNECT_TIMEOUT_MS / 1000:.0f} s: is a world "
                f"(fleet up, fleet world) or a router running there? ({text})")
    return f"cannot open zenoh session ({opts.mode} on {', '.join(opts.listen or opts.connect)}): {text}"


@contextmanager
def open_session(opts: BusOptions) -> Iterator[zenoh.Session]:
    """Open a zenoh session with ``opts`` and close it on exit.

    Raises:
        FleetError: zenoh refuses to open (port in use, unreachable endpoint, bad config).
    """
    zenoh.try_init_log_from_env()  # RUST_LOG set: zenoh's own log on stdout (fleet up sets it for the world)
    try:
        session = zenoh.open(make_config(opts))
    except zenoh.ZError as exc:
        raise FleetError(describe_open_error(opts, exc)) from None
    try:
        yield session
    finally:
        try:
            session.close()
        except zenoh.ZError as exc:  # e.g. a lossy link timing out the last flush: the work is done
            log.warning("zenoh session did not close cleanly: %s", _RUST_PATH.sub("", str(exc)).strip())


class _Oversize(NamedTuple):
    """What an Inbox queues instead of a message too large to take."""

    key: str
    size: int


@dataclass
class Inbox:
    """A FIFO subscriber whose messages are decoded by key; bad messages are counted and dropped."""

    session: zenoh.Session
    ns: str
    key_exprs: tuple[str, ...]
    bad: int = 0
    subs: list[Any] = field(init=False)
    queue: SimpleQueue[zenoh.Sample] = field(init=False)
    _types: dict[str, type[Stamped]] = field(init=False, default_factory=dict)
    _log: RateLimitedLog = field(init=False, default_factory=lambda: RateLimitedLog(log))

    def __post_init__(self) -> None:
        # The callback only hands the sample to a C queue (no decoding, no zenoh call, never
        # blocks): zenoh-python's channels have no receive-with-timeout, which the lockstep
        # barrier needs. All key expressions share one queue, so arrival order is kept.
        self.queue = SimpleQueue()
        put, map_key = self.queue.put, keys.map_key(self.ns)

        def take(sample: zenoh.Sample) -> None:
            n = len(sample.payload)
            if n > MAX_MESSAGE_BYTES and (n > MAX_MAP_BYTES or str(sample.key_expr) != map_key):
                put(_Oversize(str(sample.key_expr), n))  # a marker, without the payload
            else:
                put(sample)
        self.subs = [self.session.declare_subscriber(k, take) for k in self.key_exprs]

    def _type(self, key: str) -> type[Stamped]:
        """The message type of ``key`` (known keys are remembered: matching patterns costs more than decoding).

        Raises:
            SchemaMismatch: a key of no known type.
        """
        typ = type_for_key(self.ns, key)
        if typ is None:
            raise SchemaMismatch(f"no message type is known for key {key!r}")
        if len(self._types) < KEY_CACHE:  # bounded: forged keys cannot grow it without end
            self._types[key] = typ
        return typ

    def _decode(self, sample: zenoh.Sample | _Oversize) -> tuple[str, Stamped, bytes] | None:
        if isinstance(sample, _Oversize):
            self.bad += 1
            self._log.warning("oversize", "dropped bad message #%d on %s: %d bytes, over the %d a message may have",
                              self.bad, sample.key, sample.size, MAX_MESSAGE_BYTES)
            return None
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        try:
            typ = self._types.get(key) or self._type(key)
            return key, decode_as(data, typ), data
        except SchemaMismatch as exc:
            self.bad += 1
            self._log.warning("bad", "dropped bad message #%d on %s: %s", self.bad, key, exc)
            return None

    def recv(self, timeout_s: float) -> tuple[str, Stamped, bytes] | None:
        """Next well-formed message, or None when ``timeout_s`` passes with none."""
        while True:
            try:
                sample = self.queue.get(timeout=timeout_s)
            except Empty:
                return None
            got = self._decode(sample)
            if got is not None:
                return got

    def drain(self) -> list[tuple[str, Stamped, bytes]]:
        """Every message already waiting, decoded, without blocking."""
        out = []
        while True:
            try:
                sample = self.queue.get_nowait()
            except Empty:
                return out
            got = self._decode(sample)
            if got is not None:
                out.append(got)

    def close(self) -> None:
        """Undeclare the subscribers."""
        for sub in reversed(self.subs):
            sub.undeclare()


class BulkInbox(Inbox):
    """An Inbox for one key expression whose samples wait in zenoh's own FIFO channel, polled.

    No Python callback runs per sample (the Inbox's callback takes the GIL for every sample,
    contending with the loop that consumes them): a recorder taking tens of thousands of
    messages a second spends its time decoding and writing instead. The channel holds
    ``capacity`` samples; when it is full zenoh blocks the sender rather than dropping
    anything. ``recv`` polls every ``POLL_S`` while the channel is empty.
    """

    capacity: int = 65536

    def __post_init__(self) -> None:
        if len(self.key_exprs) != 1:
            raise ValueError("BulkInbox takes one key expression (a channel per subscriber would not keep order)")
        self.queue = SimpleQueue()  # unused: kept so the fields stay those of Inbox
        handler = zenoh.handlers.FifoChannel(self.capacity)
        self.subs = [self.session.declare_subscriber(self.key_exprs[0], handler)]
        self._try = self.subs[0].handler.try_recv

    def recv(self, timeout_s: float) -> tuple[str, Stamped, bytes] | None:
        """Next well-formed message, or None when ``timeout_s`` passes with none."""
        deadline = time.monotonic() + timeout_s
        while True:
            sample = self._try()
            if sample is None:
                if time.monotonic() >= deadline:
                    return None
                time.sleep(POLL_S)
                continue
            got = self._decode(sample)
            if got is not None:
                return got

    def drain(self) -> list[tuple[str, Stamped, bytes]]:
        """Every message already waiting, decoded, without blocking."""
        out = []
        take, decode_one = self._try, self._decode
        while (sample := take()) is not None:
            got = decode_one(sample)
            if got is not None:
                out.append(got)
        return out


POLL_S = 0.002
"""How often a BulkInbox looks at its empty channel [s]."""


class Publishers:
    """Declared publishers by key, created on first use, undeclared together."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._pubs: dict[str, Any] = {}

    def put(self, key: str, msg: Stamped) -> bytes:
        """Encode and publish ``msg`` on ``key``; returns the bytes sent."""
        data = encode(msg)
        self.put_bytes(key, data)
        return data

    def put_bytes(self, key: str, data: bytes) -> None:
        """Publish raw bytes on ``key``."""
        pub = self._pubs.get(key)
        if pub is None:
            self.declare(key)
            pub = self._pubs[key]
        pub.put(data)

    def declare(self, *keys: str) -> None:
        """Declare the publishers of ``keys`` now (``put`` declares on first use): a process that says
        it is ready (its liveliness token) has no declarations left to make on its first tick, when
        every process of the fleet would make theirs at once."""
        for key in keys:
            if key not in self._pubs:
                self._pubs[key] = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK, express=False
                )

    def close(self) -> None:
        """Undeclare every publisher."""
        for pub in reversed(list(self._pubs.values())):
            pub.undeclare()
        self._pubs.clear()


class StopFlag:
    """Set by SIGINT or SIGTERM; shells poll it and leave their ``with`` blocks cleanly."""

    def __init__(self) -> None:
        self._event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        self._event.set()

    def set(self) -> None:
        """Ask the loop to stop."""
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


class Presence:
    """Watches liveliness tokens under a key expression: who is alive right now."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._queue: SimpleQueue[zenoh.Sample] = SimpleQueue()
        self._sub = session.liveliness().declare_subscriber(key_expr, self._queue.put, history=True)
        self.alive: set[str] = set()
        self.seen: set[str] = set()  # every key that was alive at some point

    def poll(self) -> tuple[set[str], set[str]]:
        """Apply pending changes; returns (keys that appeared, keys that vanished).

        A token withdrawn and declared again since the last poll (a bridge's link lost and back
        within one tick) is in both: handle ``went`` before ``came``. One that appeared and went is
        in ``went`` only."""
        came: set[str] = set()
        went: set[str] = set()
        while True:
            try:
                sample = self._queue.get_nowait()
            except Empty:
                return came, went
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(key)
                self.seen.add(key)
                came.add(key)
            else:
                self.alive.discard(key)
                went.add(key)
                came.discard(key)

    def close(self) -> None:
        """Undeclare the liveliness subscriber."""
        self._sub.undeclare()


class Server:
    """A queryable answered from the owner's loop (never inside zenoh's callback)."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._queue: SimpleQueue[zenoh.Query] = SimpleQueue()
        self._q = session.declare_queryable(key_expr, self._queue.put)

    def serve(self, answer: Any) -> int:
        """Answer every pending query with ``answer(key) -> bytes | str | None``; returns how many.

        Bytes are the reply; a string is an error reply with that text; None an error saying
        nothing is known for the key.
        """
        n = 0
        while True:
            try:
                query = self._queue.get_nowait()
            except Empty:
                return n
            key = str(query.key_expr)
            data = answer(key)
            if data is None or isinstance(data, str):
                query.reply_err(data or f"nothing known for {key}")
            else:
                query.reply(key, data)
            query.drop()
            n += 1

    def close(self) -> None:
        """Undeclare the queryable."""
        self._q.undeclare()


def connected(session: zenoh.Session, opts: BusOptions) -> bool:
    """Whether a client session still has its router (peers and routers: always True).

    A killed world that was the fleet's router cannot undeclare its liveliness token; its
    clients see it as the router going away instead.
    """
    if opts.mode != "client":
        return True
    return any(True for _ in session.info.routers_zid())


def fetch(session: zenoh.Session, key: str, timeout_s: float) -> bytes | None:
    """Ask a queryable for ``key``; the first good answer's bytes, or None.

    Raises:
        FleetError: the queryable answered with an error (its text is the message).
    """
    error = None
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        if reply.err is not None:
            error = reply.err.payload.to_string()
    if error is not None:
        raise FleetError(error)
    return None


def run_info(session, ns: str, timeout_s: float) -> dict[str, str]:
    """The world's run description (scenario, seed, clock, versions), or {} if it does not answer."""
    data = fetch(session, keys.run_key(ns), timeout_s)
    if data is None:
        return {}
    try:
        return {k: str(v) for k, v in json.loads(data).items()}
    except (ValueError, AttributeError):
        return {}
