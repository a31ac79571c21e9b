"""transport.bus: liveliness presence over real zenoh sessions on loopback (a router here, a client process)."""

from __future__ import annotations

import subprocess
import sys
import time

from schemas import keys
from tests.conftest import ROOT, wait_listening, wait_until
from transport.bus import BusOptions, Presence, free_port, open_session

NS = "fleet/presence"
KEY = keys.alive_key(NS, "bridge", "r1")
CHILD = """
import sys
from transport.bus import BusOptions, open_session
from schemas import keys
with open_session(BusOptions(mode="client", connect=(sys.argv[1],))) as s:
    key = keys.alive_key(sys.argv[2], "bridge", "r1")
    token = s.liveliness().declare_token(key)
    print("up", flush=True)
    for line in sys.stdin:  # each line: withdraw the token and declare it again at once
        token.undeclare()
        token = s.liveliness().declare_token(key)
        print("blipped", flush=True)
    token.undeclare()
"""


def _poll_until(p: Presence, cond, timeout_s: float = 30.0) -> tuple[set[str], set[str]]:
    """Poll ``p`` until ``cond(came, went)`` holds for what the polls reported in all."""
    came: set[str] = set()
    went: set[str] = set()

    def polled() -> bool:
        c, w = p.poll()
        came.update(c)
        went.update(w)
        return cond(came, went)

    wait_until(polled, timeout_s, lambda: f"came {sorted(came)}, went {sorted(went)}")
    return came, went


def test_a_token_withdrawn_and_declared_again_between_polls_is_in_both_sets() -> None:
    """A bridge's link lost and back within one tick must not vanish from the world's view."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusOptions(mode="router", listen=(endpoint,), connect=(), ns=NS)) as session:
        wait_listening(endpoint)
        pres = Presence(session, keys.alive_key(NS, "bridge", "*"))
        child = subprocess.Popen([sys.executable, "-c", CHILD, endpoint, NS], cwd=ROOT, stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().strip() == "up"  # type: ignore[union-attr]
            came, went = _poll_until(pres, lambda c, w: bool(c))
            assert came == {KEY} and not went
            child.stdin.write("blip\n")  # type: ignore[union-attr]
            child.stdin.flush()  # type: ignore[union-attr]
            assert child.stdout.readline().strip() == "blipped"  # type: ignore[union-attr]
            time.sleep(1.0)  # both changes have arrived before the next poll
            came, went = pres.poll()
            assert went == {KEY} and came == {KEY} and KEY in pres.alive
            child.stdin.close()  # type: ignore[union-attr]
            assert child.wait(timeout=30) == 0
            came, went = _poll_until(pres, lambda c, w: bool(w))
            assert went == {KEY} and not came and KEY not in pres.alive
        finally:
            if child.poll() is None:
                child.kill()
            for pipe in (child.stdin, child.stdout):
                if pipe is not None and not pipe.closed:
                    pipe.close()
            child.wait(timeout=30)
            pres.close()


def test_processes_share_no_memory_even_for_large_payloads() -> None:
    """Zenoh's shared-memory transport (on by default: payloads of 3 kB or more on one host go through a pool in
    /dev/shm) is off: a 200 kB payload between two sessions arrives over the socket, and no zenoh segment is
    mapped into this process."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    got: list[bytes] = []
    with open_session(BusOptions(mode="router", listen=(ep,))) as a, \
            open_session(BusOptions(mode="client", connect=(ep,))) as b:
        sub = a.declare_subscriber("shm/probe", lambda s: got.append(s.payload.to_bytes()))
        payload = bytes(range(256)) * 800
        wait_until(lambda: (b.put("shm/probe", payload), got)[1], 10.0, "nothing arrived")
        sub.undeclare()
    assert got[0] == payload
    with open("/proc/self/maps") as maps:
        assert not [line for line in maps if ".zenoh" in line or "/dev/shm" in line]
