"""The arcos backend's link workers: driving, hold + PULSE, lost links and back-off, bad bytes, serial."""

from __future__ import annotations

import math
import os
import random
import socket
import threading
import time
import tty
from collections.abc import Callable, Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcos import packet as P
from arcos.address import RobotAddress, parse_robot_url
from arcos.bridge import ArcosRun
from arcos.client import ArcosLink
from arcos.links import Backoff, LinkPool, RobotLink
from arcos.packet import PacketReader, encode_packet
from arcos.server import ArcosServer
from arcos.session import ServerSession
from arcos.sip import Sip, encode_sip
from arcos.transport import FdTransport, SocketTransport
from schemas.config import decode_scenario
from schemas.errors import FleetError
from transport.bus import free_port

FAST = {"backoff": Backoff(0.05, 0.2), "link_options": {"sync_timeout_s": 0.3, "drain_s": 0.05}}
ONE_ROBOT = """
name = "one"
[goal]
x_m = 5.0
y_m = 0.0
[[robots]]
id = "r0"
role = "leader"
x_m = 1.0
y_m = 2.0
theta_deg = 90.0
"""


def _until(pred: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture
def links() -> Iterator[Callable[..., RobotLink]]:
    """Make started RobotLinks; all are stopped at teardown."""
    made: list[RobotLink] = []

    def make(url: str, **kw: object) -> RobotLink:
        link = RobotLink("r0", parse_robot_url(url), **{**FAST, **kw})  # type: ignore[arg-type]
        made.append(link)
        link.start()
        return link

    yield make
    for link in made:
        link.stop()


def test_backoff_doubles_and_caps() -> None:
    assert [Backoff(0.25, 4.0).delay(k) for k in (1, 2, 3, 5, 9)] == [0.25, 0.5, 1.0, 4.0, 4.0]


def test_drive_then_hold_with_pulses(links) -> None:
    with ArcosServer(cycle_s=0.02) as srv:
        link = links(f"tcp://127.0.0.1:{srv.start()}", hold_after_s=0.2)
        assert link.up_once.wait(3.0)
        link.command(0.3, math.radians(-15))
        assert _until(lambda: (srv.session.cmd_v, srv.session.cmd_w) == (0.3, math.radians(-15)))
        assert _until(lambda: link.stats()["sips"] > 0)  # the command went out at once, maybe before a SIP came
        report = link.take()
        assert report.up and report.samples and report.events[0][0] == "link-up"
        link.hold()
        assert _until(lambda: srv.session.cmd_v == 0.0, 0.3)
        link.command(0.25, 0.0)  # the first command after a hold goes out at once
        assert _until(lambda: srv.session.cmd_v == 0.25, 0.3)
        assert _until(lambda: srv.session.cmd_v == 0.0, 1.0)  # no fresh command for 0.2 s: held
        n = len(srv.session.received)
        time.sleep(1.1)
        after = srv.session.received[n:]
        assert after and set(after) == {P.PULSE}  # the watchdog is fed by PULSEs only
        assert srv.session.received[:6] == [0, 1, 2, P.OPEN, P.ENABLE, P.SONAR]


def test_a_command_goes_out_at_once_not_at_the_workers_next_poll(links) -> None:
    """The worker waits for SIPs up to poll_s (here 10 s, SIPs every 5 s); a command does not wait with it.
    (A poll's wait made a command miss the robot's next SIP cycle: a tick more delay, docs/CALIBRATION.md.)"""
    with ArcosServer(cycle_s=5.0) as srv:
        link = links(f"tcp://127.0.0.1:{srv.start()}", poll_s=10.0, sip_timeout_s=60.0)
        assert link.up_once.wait(3.0)
        link.command(0.2, 0.0)
        assert _until(lambda: srv.session.cmd_v == 0.2, 2.0)


def test_refused_then_up_then_dropped_and_reconnected(links) -> None:
    port = free_port()
    link = links(f"tcp://127.0.0.1:{port}")
    time.sleep(0.5)  # nothing listens: retried with back-off (0.05, 0.1, 0.2, 0.2 ...)
    failed = link.stats()["failed_connects"]
    assert 2 <= failed <= 8 and not link.up_once.is_set()  # type: ignore[operator]
    srv = ArcosServer(port=port, cycle_s=0.02)
    srv.start()
    assert link.up_once.wait(3.0)
    srv.stop()  # the server goes away: the session is lost
    assert _until(lambda: link.stats()["up"] is False)
    srv = ArcosServer(port=port, cycle_s=0.02)
    srv.start()
    try:
        assert _until(lambda: link.stats()["sessions"] == 2)
        kinds = [k for k, _ in link.take().events]
        assert kinds == ["link-up", "link-lost", "link-up"]
        assert link.stats()["reconnects"] == 1
    finally:
        srv.stop()


class SilentRobot:
    """A TCP robot that handshakes but never sends a SIP (a dead serial line is as quiet)."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.listener.settimeout(0.05)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except TimeoutError:
                continue
            with conn:
                self._serve(SocketTransport(conn))

    def _serve(self, t: SocketTransport) -> None:
        session, reader = ServerSession(), PacketReader()
        try:
            while not self.stop.is_set():
                for pid, payload in reader.feed(t.read(0.05)):
                    for reply in session.handle(pid, payload):
                        t.write(reply)
        except P.ArcosError:
            return

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.listener.close()


def test_no_sip_means_a_lost_link(links) -> None:
    robot = SilentRobot()
    try:
        link = links(f"tcp://127.0.0.1:{robot.port}", sip_timeout_s=0.3)
        assert _until(lambda: link.stats()["sessions"] >= 2)  # lost after 0.3 s, reconnected, lost again ...
        lost = [d for k, d in link.take().events if k == "link-lost"]
        assert lost and "no SIP for 0.3 s" in lost[0] and "held stopped" in lost[0]
    finally:
        robot.close()


class NoisyRobot:
    """An in-memory Transport: a ServerSession whose SIP stream is mixed with garbage and broken SIPs."""

    def __init__(self, seed: int) -> None:
        self.rng, self.session, self.reader = random.Random(seed), ServerSession(), PacketReader()
        self.out = bytearray()
        self.sip = encode_sip(Sip(x_raw=0, y_raw=0, th_raw=0, left_mm_s=100, right_mm_s=100, flags=1,
                                  sonar=((3, 1200),)))

    def write(self, data: bytes) -> None:
        for pid, payload in self.reader.feed(data):
            self.out += b"".join(self.session.handle(pid, payload))

    def read(self, timeout: float) -> bytes:
        time.sleep(min(timeout, 0.005))
        if self.session.streaming:
            junk = self.rng.randbytes(self.rng.randint(0, 40))
            broken = bytearray(self.sip)
            broken[self.rng.randrange(3, len(broken))] ^= 0x5A
            pieces = [junk, self.sip, bytes(broken), self.sip[: self.rng.randint(0, len(self.sip))],
                      encode_packet(0x32, b"\x01\x02"), self.sip]
            self.out += b"".join(pieces)
        data, self.out = bytes(self.out), bytearray()
        return data

    def close(self) -> None:
        pass


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_garbage_and_truncated_packets_never_crash_the_link(links, seed: int) -> None:
    link = links("tcp://127.0.0.1:1", opener=lambda _addr: NoisyRobot(seed))
    assert link.up_once.wait(3.0)
    time.sleep(0.3)
    stats, report = link.stats(), link.take()
    assert stats["up"] and stats["sessions"] == 1
    assert stats["bad_checksum"] > 0 and stats["bad_sips"] > 0  # type: ignore[operator]
    assert len(report.samples) > 10 and all(s.sip.sonar in ((), ((3, 1200),)) for s in report.samples)


class Chunks:
    """A Transport returning scripted chunks."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = chunks

    def read(self, timeout: float) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


GOOD = encode_sip(Sip(x_raw=10, y_raw=0, th_raw=0, left_mm_s=0, right_mm_s=0, sonar=((0, 700),)))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=120) | st.just(GOOD) | st.just(GOOD[:-3]), max_size=12))
def test_fuzz_the_bridge_read_path(chunks: list[bytes]) -> None:
    link = ArcosLink(Chunks(list(chunks)))
    got = []
    for _ in range(len(chunks) + 1):
        got += link.poll(0.0)
        assert len(link.poses) <= len(got)
    assert all(isinstance(s, Sip) for s in got)
    assert link.reader.packets >= len(got) + link.bad_sips


def test_unreachable_robot_is_one_clear_error() -> None:
    port = free_port()
    pool = LinkPool({"r0": RobotAddress("tcp", f"tcp://127.0.0.1:{port}", "127.0.0.1", port)}, **FAST)
    with pytest.raises(FleetError, match=rf"cannot reach robot r0 at tcp://127.0.0.1:{port}: cannot connect"):
        pool.start(0.3)


def test_bridge_over_a_serial_pty() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    srv = ArcosServer(cycle_s=0.05, drop_on_close=False)
    srv.serve_in_thread(FdTransport(master, master))
    pool = LinkPool({"r0": parse_robot_url(f"serial://{os.ttyname(slave)}?baud=115200")}, **FAST)
    try:
        pool.start(5.0)
        run = ArcosRun(decode_scenario(ONE_ROBOT), 0, "fleet/default", pool)
        for _ in range(12):
            run.outputs()
            run.advance({"r0": (0.3, 0.0)})
            time.sleep(0.05)
        time.sleep(0.1)
        run.outputs()
        r = run.state.robots[0]
        # start pose (1, 2) facing +y: forward odometry moves the robot along +y in the world
        assert r.y_m > 2.05 and r.x_m == pytest.approx(1.0, abs=0.01) and r.v_mps > 0.1
        run.close()  # E-STOP then CLOSE went out; the server reads them within a cycle
        assert _until(lambda: srv.session.received[-2:] == [P.ESTOP, P.CLOSE], 1.0)
    finally:
        pool.close()
        srv.stop()
        os.close(slave)


MOBILESIM_PLACED = """
name = "placed"
[goal]
x_m = 5.0
y_m = 0.0
[[robots]]
id = "r1"
role = "leader"
x_m = 0.0
y_m = -1.0
"""


def _serve_sim(sim: object, port: int = 0) -> tuple[object, threading.Event, threading.Thread, list[int]]:
    from arcos.sim_server import SimServer

    server = SimServer(sim, port)  # type: ignore[arg-type]
    ports = server.open()
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    thread.start()
    return server, stop, thread, ports


def _stop_sim(served: tuple[object, threading.Event, threading.Thread, list[int]]) -> None:
    server, stop, thread, _ = served
    stop.set()
    thread.join(2.0)
    server.close()  # type: ignore[attr-defined]


def test_a_mobilesim_peer_is_placed_at_the_start_pose_and_its_true_pose_read_after_a_reconnect(links) -> None:
    """``fleet pioneer-sim`` identifies as MobileSim and answers SIM_SET_POSE / SIM_STAT as MobileSim does.
    Its robot stands where MobileSim puts r1 (1 m in -y from the home); the scenario wants r1 at
    (-1.2, 0): the link places it there at the first session. Then the simulator is restarted
    (its robots back at home) while the bridge goes on: after the reconnect the track is anchored
    at the true pose SIMSTAT reports, not at the pose the bridge last believed. Every SIP comes
    with its true pose (SIM_STAT 2), the run's ground truth."""
    from arcos.pioneer_sim import PioneerSim
    from arcos.track import fold, initial_track

    scn = decode_scenario(MOBILESIM_PLACED)
    served = _serve_sim(PioneerSim(scn, 0))
    port = served[3][0]
    try:
        start = (-1.2, 0.0, 0.0)
        link = links(f"tcp://127.0.0.1:{port}", start_pose=start)
        track = initial_track(*start, scn.sonar.max_range_m)
        assert _until(lambda: link.true_pose is not None)
        assert link.true_pose == pytest.approx(start, abs=1e-3)
        sim = served[0].sim  # type: ignore[attr-defined]
        assert (sim.state.robots[0].x_m, sim.state.robots[0].y_m) == pytest.approx((-1.2, 0.0))  # placed
        time.sleep(0.5)
        report = link.take()
        assert report.samples and all(smp.truth == pytest.approx(start, abs=1e-3) for smp in report.samples)
        track = fold(track, report, scn.sonar)  # SIM_STAT 2: a true pose with every SIP, kept beside the odometry
        assert (track.x_m, track.y_m) == pytest.approx((-1.2, 0.0), abs=1e-3)
        assert track.truth == pytest.approx(start, abs=1e-3)
        _stop_sim(served)  # the simulator exits ...
        served = _serve_sim(PioneerSim(scn, 0), port)  # ... and comes back on its port, r1 at home (0, -1)
        assert _until(lambda: link.stats()["sessions"] == 2 and link.stats()["up"], 10.0)
        time.sleep(0.5)
        report = link.take()
        assert ("true-pose", "MobileSim SIMSTAT: x 0.000 m, y -1.000 m, th 0 deg") in report.events
        track = fold(track, report, scn.sonar)
        assert (track.x_m, track.y_m) == pytest.approx((0.0, -1.0), abs=1e-3)  # not (-1.2, 0): the truth
    finally:
        _stop_sim(served)
