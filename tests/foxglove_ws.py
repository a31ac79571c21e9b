"""A minimal Foxglove WebSocket protocol client for the live-view tests (python ``websockets``).

It connects with the ``foxglove.sdk.v1`` subprotocol (foxglove-sdk's name for the Foxglove
WebSocket protocol, formerly ``foxglove.websocket.v1``), collects the server's channel
advertisements, subscribes to the topics asked for and decodes their JSON messages.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterable

from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


def connect_retrying(url: str, timeout_s: float) -> ClientConnection:
    """Connect to ``url``, retrying until the server listens or ``timeout_s`` [s] passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(url, subprotocols=[SUBPROTOCOL], open_timeout=2.0, max_size=None)  # type: ignore[list-item]
        except (OSError, WebSocketException, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class _Subscriber:
    """What one connection has seen: advertised schemas, subscriptions, messages per topic."""

    def __init__(self, want: set[str]) -> None:
        self.want = want
        self.got: dict[str, list] = {t: [] for t in want}
        self.schemas: dict[str, str] = {}
        self.sub_topic: dict[int, str] = {}
        self.asked: dict[int, float] = {}

    def retry(self, quiet_s: float = 2.0) -> list[dict]:
        """Subscriptions to send again: wanted channels still silent ``quiet_s`` after asking.

        foxglove-sdk can answer "subscribe to unknown channel" to a subscription sent right after
        the advertisement (seen once in a few runs); a client then asks again.
        """
        now = time.monotonic()
        again = [cid for cid, topic in self.sub_topic.items()
                 if not self.got[topic] and now - self.asked[cid] > quiet_s]
        for cid in again:
            self.asked[cid] = now
        return [{"id": cid, "channelId": cid} for cid in again]

    def done(self) -> bool:
        return all(self.got[t] for t in self.want)

    def on_data(self, frame: bytes) -> None:
        if frame[0] != MESSAGE_DATA:
            return
        (sub,) = struct.unpack_from("<I", frame, 1)
        topic = self.sub_topic.get(sub)
        if topic is not None and len(self.got[topic]) < 5:
            self.got[topic].append(json.loads(frame[13:]))

    def on_text(self, frame: str) -> list[dict]:
        """The subscriptions to send for an ``advertise`` (none for other operations)."""
        msg = json.loads(frame)
        if msg.get("op") != "advertise":
            return []
        subs = []
        for ch in msg["channels"]:
            self.schemas[ch["topic"]] = ch.get("schemaName", "")
            if ch["topic"] in self.want and ch["topic"] not in self.sub_topic.values():
                self.sub_topic[ch["id"]] = ch["topic"]
                self.asked[ch["id"]] = time.monotonic()
                subs.append({"id": ch["id"], "channelId": ch["id"]})
        return subs


def receive_topics(url: str, topics: Iterable[str], timeout_s: float = 60.0) -> dict[str, list]:
    """Subscribe to ``topics`` once advertised; return the first messages (decoded JSON) of each.

    Returns as soon as every topic has a message, when the server closes, or at ``timeout_s``,
    with what arrived; also the schema names seen, under the key ``"schemas"``.
    """
    sub = _Subscriber(set(topics))
    deadline = time.monotonic() + timeout_s
    with connect_retrying(url, timeout_s) as ws:
        while time.monotonic() < deadline and not sub.done():
            if again := sub.retry():
                ws.send(json.dumps({"op": "subscribe", "subscriptions": again}))
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:  # the run ended: report what arrived
                break
            if isinstance(frame, bytes):
                sub.on_data(frame)
            elif subs := sub.on_text(frame):
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return {**sub.got, "schemas": [sub.schemas]}
