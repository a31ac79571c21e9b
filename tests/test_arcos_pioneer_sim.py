"""``fleet pioneer-sim``: the sim backend's robots as ARCOS sessions (pure core) and on loopback ports."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcos import packet as P
from arcos.client import ArcosLink, RobotId, parse_simstat_pose
from arcos.packet import ArcosError, PacketReader, encode_int_arg
from arcos.pioneer_sim import PioneerSim
from arcos.sim_server import SimServer, parse_drops
from arcos.sip import ANGLE_CONV_RAD, DIST_CONV_MM, decode_sip
from arcos.transport import SocketTransport
from schemas.config import decode_scenario, load_scenario
from schemas.errors import FleetError
from tests.conftest import SCENARIOS

WALL = """
name = "wall"
[goal]
x_m = 5.0
y_m = 0.0
[[robots]]
id = "r0"
role = "leader"
x_m = 0.0
y_m = 0.0
[[robots]]
id = "r1"
role = "follower"
x_m = 0.0
y_m = 3.0
[[obstacles.boxes]]
x_min_m = 0.45
y_min_m = -1.0
x_max_m = 1.0
y_max_m = 1.0
"""


def _open(sim: PioneerSim, i: int) -> None:
    for pid in (P.SYNC0, P.SYNC1, P.SYNC2):
        sim.handle(i, pid, b"")
    sim.handle(i, P.OPEN, encode_int_arg(1))


def _sip(data: bytes):
    [(pid, payload)] = [p for p in PacketReader().feed(data) if p[0] in P.SIP_IDS]
    return decode_sip(payload, pid)


def test_handshake_identity_and_a_sip_per_step_for_open_sessions_only() -> None:
    sim = PioneerSim(load_scenario(SCENARIOS / "two_robot_line.toml"), 0)
    assert sim.handle(0, P.SYNC0, b"") == [P.encode_packet(0)]
    sim.handle(0, P.SYNC1, b"")
    [reply] = sim.handle(0, P.SYNC2, b"")
    assert reply[4:-2] == b"MobileSim\0Pioneer\0p3dx\0"
    sim.handle(0, P.OPEN, encode_int_arg(1))
    out = sim.step()
    assert out[1] == b""  # r1 has no client: no SIP
    sip = _sip(out[0])
    assert sip.motors_enabled and sip.sonar_on and (sip.x_raw, sip.y_raw, sip.th_raw) == (0, 0, 0)
    assert [i for i, _ in sip.sonar] == list(range(16))
    assert sip.sonar[11][1] == pytest.approx(764, abs=1) and sip.sonar[0][1] == 5000  # r1 behind; no echo = 5000


def test_drive_into_a_wall_stalls_estop_and_disconnect() -> None:
    sim = PioneerSim(decode_scenario(WALL), 0)
    _open(sim, 0)
    sim.handle(0, P.VEL, encode_int_arg(300))
    sips = [_sip(sim.step()[0]) for _ in range(20)]
    assert sips[3].vel_mm_s > 0 and not sips[3].left_stall
    stalled = [s for s in sips if s.stall]
    assert stalled and stalled[0].stall == 0x0101 and stalled[0].vel_mm_s == 0  # both bits, velocity zeroed
    assert sim.state.robots[0].x_m <= 0.2 + 1e-9  # never inside the wall
    sim.handle(0, P.VEL, encode_int_arg(-200))
    assert [_sip(sim.step()[0]).vel_mm_s < 0 for _ in range(4)] == [False] * 3 + [True]  # 0.3 s delay
    sim.handle(0, P.ESTOP, b"")
    assert _sip(sim.step()[0]).vel_mm_s == 0  # E-stop: stopped at once
    x_true = sim.state.robots[0].x_m
    sim.disconnect(0)  # motors off, sonar off, odometry reset; the true pose stays
    _open(sim, 0)
    sim.handle(0, P.VEL, encode_int_arg(300))  # dropped: motors disabled
    sip = _sip(sim.step()[0])
    assert not sip.motors_enabled and sip.vel_mm_s == 0 and (sip.x_raw, sip.y_raw) == (0, 0)
    assert sim.state.robots[0].x_m == pytest.approx(x_true)
    sim.handle(0, P.ENABLE, encode_int_arg(1))
    sim.handle(0, P.VEL, encode_int_arg(-300))
    assert [_sip(sim.step()[0]).vel_mm_s < 0 for _ in range(4)] == [False] * 3 + [True]


def test_heading_in_whole_degrees_and_rotation_in_whole_deg_per_s() -> None:
    sim = PioneerSim(load_scenario(SCENARIOS / "two_robot_line.toml"), 0)
    _open(sim, 0)
    sim.handle(0, P.RVEL, encode_int_arg(7))
    for _ in range(15):
        sip = _sip(sim.step()[0])
        th_deg = round(math.degrees(sim.state.robots[0].theta_rad))
        assert sip.th_raw == int(math.radians(th_deg) / ANGLE_CONV_RAD)
        assert sip.rot_vel_x10 is not None and sip.rot_vel_x10 % 10 == 0


def _simstat(data: bytes) -> tuple[tuple[float, float, float], tuple[int, int, int]]:
    """The true pose and the three odometry error words of the SIMSTAT packet in ``data``."""
    [payload] = [p for pid, p in PacketReader().feed(data) if pid == P.SIMSTAT_PACKET]
    pose = parse_simstat_pose(payload)
    assert pose is not None
    return pose, struct.unpack_from("<3i", payload, len(payload) - 12)


def test_odometry_error_model_errs_in_the_sip_while_simstat_tells_the_truth() -> None:
    """A scenario's [odometry] runs in pioneer-sim as in the sim backend: the SIP's odometry is the
    erring one (5 % long on every metre), SIMSTAT the true pose and the errors as MobileSim scales
    them; SIM_SET_POSE moves the truth and leaves the odometry where it was."""
    far = WALL.replace("x_min_m = 0.45", "x_min_m = 4.45").replace("x_max_m = 1.0", "x_max_m = 5.0")  # out of reach
    erring = far.replace("[goal]", '[odometry]\nmode = "constant"\nx_error = 0.05\ntheta_error = 0.02\n[goal]')
    sim, exact = PioneerSim(decode_scenario(erring), 0), PioneerSim(decode_scenario(far), 0)
    for s in (sim, exact):
        _open(s, 0)
        s.handle(0, P.SIM_STAT, encode_int_arg(2))
        s.handle(0, P.VEL, encode_int_arg(300))
    for _ in range(30):
        data, data_exact = sim.step()[0], exact.step()[0]
    sip, true = _sip(data), sim.state.robots[0]
    assert true.x_m > 0.5 and sim.state.robots[0] == exact.state.robots[0]  # the same true motion
    assert sip.x_raw * DIST_CONV_MM / 1000.0 == pytest.approx(1.05 * true.x_m, abs=0.002)
    assert _sip(data_exact).x_raw * DIST_CONV_MM / 1000.0 == pytest.approx(true.x_m, abs=0.002)
    assert sip.vel_mm_s == pytest.approx(1.05 * true.v_mps * 1000.0, abs=1.5)
    (x, y, _), errs = _simstat(data)
    assert (x, y) == pytest.approx((true.x_m, true.y_m), abs=0.001)
    assert errs == (500000000, 75000000, int(math.degrees(0.02) * 1e7))  # y: the default bound
    assert _simstat(data_exact)[1] == (0, 0, 0)
    sim.handle(0, P.VEL, encode_int_arg(0))
    for _ in range(10):
        sim.step()
    odo_x = _sip(sim.step()[0]).x_raw
    sim.handle(0, P.SIM_SET_POSE, b"\x00" + struct.pack("<3i", -2000, 500, 0))
    data = sim.step()[0]
    assert _sip(data).x_raw == odo_x  # the odometry did not see the move
    assert _simstat(data)[0][:2] == pytest.approx((-2.0, 0.5), abs=0.001)


def test_config_packet_has_the_fields_in_order() -> None:
    sim = PioneerSim(load_scenario(SCENARIOS / "two_robot_line.toml"), 0)
    _open(sim, 0)
    [(pid, payload)] = PacketReader().feed(sim.handle(0, P.CONFIG, encode_int_arg(1))[0])
    assert pid == P.CONFIG_PACKET
    cls, sub, serial, rest = payload.split(b"\0", 3)
    assert (cls, sub, serial) == (b"Pioneer", b"p3dx", b"SIM")
    name, tail = rest[11:].split(b"\0", 1)
    assert name == b"MobileSim" and tail[0] == 100  # SIP cycle ms
    assert b"S.0\0" in tail


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.integers(0, 255), st.binary(max_size=12)), max_size=40))
def test_fuzz_any_client_packets_never_break_the_sim(packets: list[tuple[int, int, bytes]]) -> None:
    sim = PioneerSim(decode_scenario(WALL), 0)
    for i, pid, payload in packets:
        if pid == P.SIM_EXIT:
            continue
        for reply in sim.handle(i, pid, payload):
            assert PacketReader().feed(reply)
        if sim.sessions[i].closed:
            sim.disconnect(i)
    for data in sim.step():
        assert data == b"" or PacketReader().feed(data)


@pytest.fixture
def serving() -> Iterator[callable]:
    """Start SimServers in threads; every one is stopped and closed at teardown."""
    started: list[tuple[SimServer, threading.Event, threading.Thread]] = []

    def start(server: SimServer) -> list[int]:
        ports = server.open()
        stop = threading.Event()
        t = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
        t.start()
        started.append((server, stop, t))
        return ports

    yield start
    for server, stop, t in started:
        stop.set()
        t.join(2.0)
        server.close()


def _link(port: int) -> ArcosLink:
    return ArcosLink(SocketTransport.tcp("127.0.0.1", port), sync_timeout_s=0.5)


def test_one_port_per_robot_one_client_each_and_the_drop_hook(serving) -> None:
    scn = load_scenario(SCENARIOS / "two_robot_line.toml")
    ports = serving(SimServer(PioneerSim(scn, 0), 0, parse_drops(["r1=0.3"], ("r0", "r1"))))
    with _link(ports[0]) as l0, _link(ports[1]) as l1:
        assert l0.connect() == RobotId("MobileSim", "Pioneer", "p3dx") and l1.connect().subclass == "p3dx"
        with pytest.raises(ConnectionRefusedError):  # a second client of r0 is refused, as by MobileSim
            socket.create_connection(("127.0.0.1", ports[0]), timeout=2.0).close()
        l0.send_velocity(0.3, 0.0)
        got: list = []

        def drive_both(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                got.extend(l0.poll(0.02))
                l1.poll(0.02)

        with pytest.raises(ArcosError):  # r1's link is dropped by the test hook after 0.3 s
            drive_both(1.0)
        # r0's link outlives r1's drop and drives: its SIPs go on until one shows the commanded speed (the
        # robot model's 0.3 s delay and ramp may not have passed yet when r1's link dropped on a loaded machine)
        deadline = time.monotonic() + 5.0
        while not (got and got[-1].vel_mm_s > 0) and time.monotonic() < deadline:
            got.extend(l0.poll(0.05))
        assert len(got) >= 3 and got[-1].vel_mm_s > 0
        deadline = time.monotonic() + 10.0  # the server notices the dropped session, then listens again
        while True:
            try:
                socket.create_connection(("127.0.0.1", ports[1]), timeout=2.0).close()
                break
            except ConnectionRefusedError:
                assert time.monotonic() < deadline, "r1's port never listened again"
                time.sleep(0.05)
        time.sleep(0.2)  # that probe was a session too: let the server close it
        with _link(ports[1]) as again:  # the port listens again
            again.connect()  # its ENABLE 1 re-enables the motors the disconnect disabled
            first = again.poll(0.5)[0]
            assert first.motors_enabled and (first.x_raw, first.y_raw, first.th_raw) == (0, 0, 0)


def test_port_plus_i_and_port_in_use(serving) -> None:
    scn = load_scenario(SCENARIOS / "two_robot_line.toml")
    for _ in range(20):  # find two consecutive free ports
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            base = probe.getsockname()[1]
        if base >= 65535:
            continue
        try:
            assert serving(SimServer(PioneerSim(scn, 0), base)) == [base, base + 1]
            break
        except FleetError:
            continue
    else:
        pytest.fail("no two consecutive free ports in 20 tries")
    with pytest.raises(FleetError, match=rf"cannot listen on 127.0.0.1:{base} for robot r0"):
        SimServer(PioneerSim(scn, 0), base).open()
    with pytest.raises(FleetError, match="within 1-65535"):
        SimServer(PioneerSim(scn, 0), 65535).open()
    with pytest.raises(FleetError, match="bad --drop-link"):
        parse_drops(["r7=1"], ("r0", "r1"))
