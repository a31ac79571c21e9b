"""A lossy, delaying link between two namespaces: ``linkrelay.py TUN_A TUN_B [options]``.

Opens two TUN devices (IP packets, no header), prints ``ready`` (the caller then moves TUN_B
into the other namespace and gives both an address) and forwards every packet from one to the
other after ``--delay-ms`` +- ``--jitter-ms`` (uniform; per direction in order, as one radio
link keeps order), dropping packets: independently with ``--loss``, and all of them during
bursts (one every ``--burst-every-s`` on average, Poisson, each lasting ``--burst-ms`` MIN-MAX).
The kernels' TCP on both sides sees real loss and retransmits. On SIGTERM it prints its counts
as one JSON line.
"""

from __future__ import annotations

import argparse
import collections
import fcntl
import json
import os
import random
import select
import signal
import struct
import sys
import time

TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000


def open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


class Link:
    def __init__(self, a: argparse.Namespace) -> None:
        self.rng = random.Random(a.seed)
        self.delay, self.jitter, self.loss = a.delay_ms / 1e3, a.jitter_ms / 1e3, a.loss
        self.every = a.burst_every_s
        lo, hi = (float(x) / 1e3 for x in a.burst_ms.split("-"))
        self.burst = (lo, hi)
        self.burst_until = 0.0
        self.next_burst = time.monotonic() + self._gap()
        self.counts = {"packets": 0, "forwarded": 0, "dropped_random": 0, "dropped_burst": 0, "bursts": 0,
                       "burst_s": 0.0}

    def _gap(self) -> float:
        return self.rng.expovariate(1.0 / self.every) if self.every > 0 else float("inf")

    def drop(self, now: float) -> bool:
        if now >= self.next_burst:
            length = self.rng.uniform(*self.burst)
            self.burst_until = now + length
            self.next_burst = self.burst_until + self._gap()
            self.counts["bursts"] += 1
            self.counts["burst_s"] = round(self.counts["burst_s"] + length, 3)
        self.counts["packets"] += 1
        if now < self.burst_until:
            self.counts["dropped_burst"] += 1
            return True
        if self.rng.random() < self.loss:
            self.counts["dropped_random"] += 1
            return True
        return False

    def due(self, now: float, last: float) -> float:
        return max(last, now + max(0.0, self.delay + self.rng.uniform(-self.jitter, self.jitter)))


def serve(fds: tuple[int, int], link: Link, stop: list[bool]) -> None:
    queues: dict[int, collections.deque] = {fds[0]: collections.deque(), fds[1]: collections.deque()}
    last = {fds[0]: 0.0, fds[1]: 0.0}
    other = {fds[0]: fds[1], fds[1]: fds[0]}
    while not stop:
        now = time.monotonic()
        for q in queues.values():  # release what is due, in order
            while q and q[0][0] <= now:
                _, dst, pkt = q.popleft()
                try:
                    os.write(dst, pkt)
                    link.counts["forwarded"] += 1
                except OSError:  # the other side is not up yet
                    pass
        waits = [q[0][0] - now for q in queues.values() if q]
        try:
            ready, _, _ = select.select(list(fds), [], [], max(0.0, min(waits, default=0.05)))
        except InterruptedError:
            continue
        for fd in ready:
            pkt = os.read(fd, 65535)
            now = time.monotonic()
            if link.drop(now):
                continue
            dst = other[fd]
            last[dst] = link.due(now, last[dst])
            queues[dst].append((last[dst], dst, pkt))


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("tun_a")
    p.add_argument("tun_b")
    p.add_argument("--delay-ms", type=float, default=20.0)
    p.add_argument("--jitter-ms", type=float, default=5.0)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--burst-every-s", type=float, default=0.0)
    p.add_argument("--burst-ms", default="100-300")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    fds = (open_tun(a.tun_a), open_tun(a.tun_b))
    link = Link(a)
    stop: list[bool] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    print("ready", flush=True)
    serve(fds, link, stop)
    print(json.dumps(link.counts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
