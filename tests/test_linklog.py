"""fleet.linklog: the world's output on its way to its log, zenoh's refused connections counted and bounded.

The lines are zenoh 1.10's own, as its log writes them (colours included); the real processes are in
tests/test_hostile.py (a default ``fleet up`` and its forgers) and tests/test_secure.py (a router and
wrong credentials of every kind).
"""

from __future__ import annotations

import io
import os

from fleet.linklog import VERBATIM, LinkLog, world_env

TLS_WARN = (b"\x1b[2m2026-12-25T07:00:38.163193Z\x1b[0m \x1b[33m WARN\x1b[0m acc-0 ThreadId(05) "
            b"\x1b[2mzenoh_link_tls::unicast\x1b[0m\x1b[2m:\x1b[0m received corrupt message of type "
            b"InvalidContentType. Hint: increase the system open file limit.\n")
BAD_PASSWORD = (b"2026-12-25T07:00:41.376421Z DEBUG acc-0 ThreadId(05) "
                b"zenoh_transport::unicast::establishment::accept: "
                b"UsrPwd extension - Recv OpenSyn. Invalid password. at /root/.cargo/git/checkouts/zenoh/io/"
                + b"x" * 400 + b"usrpwd.rs:424.\n")
ACCEPTED = (b"2026-12-25T07:00:42.682048Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::establishment::accept: "
            b"New transport link accepted from 3af9d1f0 to 72935a74: TransportLinkUnicast { ... }\n")
PYTHON = b"2026-12-25 07:02:04,699 fleet.world INFO all 5 up: running\n"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_refusals_are_counted_the_first_written_then_one_line_a_period() -> None:
    clock = Clock()
    links = LinkLog(None, io.BytesIO(), period_s=1.0, clock=clock)
    out = [links.feed(TLS_WARN if k % 2 else BAD_PASSWORD) for k in range(10)]
    assert links.refused == 10 and links.accepted == 0
    assert all(o.startswith(b"zenoh refused a connection: ") for o in out[:VERBATIM])
    assert b"\x1b[" not in out[0] and len(out[0]) < 400  # no colour codes; zenoh's long source path is cut
    assert out[VERBATIM:] == [b""] * (10 - VERBATIM)  # the same second: counted, not written
    clock.t = 1.5
    line = links.feed(TLS_WARN)
    assert line.endswith(f"({10 - VERBATIM} more refused connections not written since the last such line)\n".encode())
    assert links.refused == 11


def test_accepted_links_are_counted_and_other_lines_pass_as_they_came() -> None:
    links = LinkLog(None, io.BytesIO())
    assert links.feed(ACCEPTED) == b"" and links.accepted == 1 and links.refused == 0
    assert links.feed(PYTHON) == PYTHON
    odd = b"Traceback (most recent call last): zenoh_link_tls::unicast: not a log line of zenoh's\n"
    assert links.feed(odd) == odd and links.refused == 0


def test_run_copies_a_pipe_to_the_end_and_sums_what_it_left_out() -> None:
    r, w = os.pipe()
    dest = io.BytesIO()
    with os.fdopen(w, "wb") as writer:
        writer.write(PYTHON + TLS_WARN * 50 + ACCEPTED + PYTHON)
    links = LinkLog(os.fdopen(r, "rb"), dest, clock=Clock()).start()
    links.join()
    assert links.counts() == {"refused": 50, "accepted": 1}
    text = dest.getvalue().splitlines()
    assert text[0] == PYTHON.rstrip() and text[-2] == PYTHON.rstrip()
    assert text[-1] == f"zenoh refused {50 - VERBATIM} more connections not written above".encode()
    assert len(text) == 2 + VERBATIM + 1
    assert links.src is not None and links.src.closed


def test_the_world_gets_the_filter_after_the_persons_own_directives() -> None:
    assert world_env({})["RUST_LOG"].startswith("error,zenoh_link_tls::unicast=warn,")
    mine = world_env({"RUST_LOG": "zenoh=debug", "HOME": "/h"})
    assert mine["RUST_LOG"].startswith("zenoh=debug,zenoh_link_tls::unicast=warn") and mine["HOME"] == "/h"
