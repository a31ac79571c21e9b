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

from websockets.exceptions import WebSocketException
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


def receive_topics(url: str, topics: Iterable[str], timeout_s: float = 60.0) -> dict[str, list]:
    """Subscribe to ``topics`` once advertised; return the first messages (decoded JSON) of each.

    Returns as soon as every topic has a message, or at ``timeout_s`` with what arrived; also the
    schema names seen, under the key ``"schemas"``.
    """
    want = set(topics)
    got: dict[str, list] = {t: [] for t in want}
    schemas: dict[str, str] = {}
    sub_topic: dict[int, str] = {}
    deadline = time.monotonic() + timeout_s
    with connect_retrying(url, timeout_s) as ws:
        while time.monotonic() < deadline and not all(got[t] for t in want):
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                if frame[0] == MESSAGE_DATA:
                    (sub,) = struct.unpack_from("<I", frame, 1)
                    topic = sub_topic.get(sub)
                    if topic is not None and len(got[topic]) < 5:
                        got[topic].append(json.loads(frame[13:]))
                continue
            msg = json.loads(frame)
            if msg.get("op") != "advertise":
                continue
            subs = []
            for ch in msg["channels"]:
                schemas[ch["topic"]] = ch.get("schemaName", "")
                if ch["topic"] in want and ch["topic"] not in sub_topic.values():
                    sub_topic[ch["id"]] = ch["topic"]
                    subs.append({"id": ch["id"], "channelId": ch["id"]})
            if subs:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return {**got, "schemas": [schemas]}
