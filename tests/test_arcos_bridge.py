"""The arcos backend's pure parts: --robot specs, odometry -> world, sonar memory, ArcosRun vs WorldRun."""

from __future__ import annotations

import math
import random

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcos.address import parse_robot_specs, parse_robot_url
from arcos.bridge import ArcosRun
from arcos.sip import DIST_CONV_MM, Sip
from arcos.track import LinkReport, Sample, compose, fold, initial_track, sonar_update
from schemas.config import SonarParams, load_scenario
from schemas.errors import FleetError
from schemas.messages import AgentInputs, Event, Pose, SonarScan, Tick, TruePose
from tests.conftest import SCENARIOS
from world.run import WorldRun

SONAR = SonarParams()
IDS = ("r0", "r1")


def test_robot_urls() -> None:
    assert parse_robot_url("tcp://127.0.0.1:8101")[:4] == ("tcp", "tcp://127.0.0.1:8101", "127.0.0.1", 8101)
    ser = parse_robot_url("serial:///dev/ttyUSB0?baud=115200")
    assert (ser.scheme, ser.path, ser.baud) == ("serial", "/dev/ttyUSB0", 115200)
    assert parse_robot_url("serial:///dev/ttyS0").baud == 9600  # ARCOS power-up rate


@pytest.mark.parametrize(("specs", "message"), [
    (["r0"], "expected ID=URL"),
    (["x9=tcp://h:1", "r1=tcp://h:2"], "no robot 'x9' in scenario line (robots: r0, r1)"),
    (["r0=tcp://h:1", "r0=tcp://h:2"], "robot r0 is given twice"),
    (["r0=tcp://h:1"], "missing: r1"),
    (["r0=tcp://h", "r1=tcp://h:2"], "expected tcp://HOST:PORT"),
    (["r0=tcp://h:70000", "r1=tcp://h:2"], "port 1-65535"),
    (["r0=http://h:1", "r1=tcp://h:2"], "expected tcp://HOST:PORT or serial:///dev/DEVICE"),
    (["r0=serial://dev/ttyUSB0", "r1=tcp://h:2"], "three slashes"),
    (["r0=serial:///dev/x?baud=fast", "r1=tcp://h:2"], "baud must be a number"),
    (["r0=serial:///dev/x?parity=N", "r1=tcp://h:2"], "the only serial option"),
])
def test_bad_robot_specs(specs: list[str], message: str) -> None:
    with pytest.raises(FleetError, match="^.*" + message.replace("(", r"\(").replace(")", r"\)").replace("?", r"\?")):
        parse_robot_specs(specs, IDS, "line")


def test_specs_come_back_in_scenario_order() -> None:
    got = parse_robot_specs(["r1=tcp://h:2", "r0=serial:///dev/pts/4"], IDS, "line")
    assert list(got) == ["r0", "r1"] and got["r0"].scheme == "serial"


def _sip(x_mm: float = 0.0, y_mm: float = 0.0, th_raw: int = 0, **kw: object) -> Sip:
    return Sip(x_raw=round(x_mm / DIST_CONV_MM) & 0x7FFF, y_raw=round(y_mm / DIST_CONV_MM) & 0x7FFF,
               th_raw=th_raw, left_mm_s=kw.pop("left", 0), right_mm_s=kw.pop("right", 0), **kw)  # type: ignore[arg-type]


def test_compose_anchors_odometry_at_the_world_pose() -> None:
    # the robot starts at (1, 2) facing +y; its odometry says (0.5, 0) facing 0 at the anchor
    x, y, th = compose((1.0, 2.0, math.pi / 2), (0.5, 0.0, 0.0), (1.5, 0.0, 0.0))
    assert (x, y, th) == pytest.approx((1.0, 3.0, math.pi / 2))
    x, y, th = compose((0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.0, 1.0, math.pi))
    assert (x, y) == pytest.approx((1.0, 0.0)) and th == pytest.approx(math.pi / 2)


def test_sonar_memory_by_index_mm_to_m_and_no_echo() -> None:
    r = sonar_update((5.0,) * 16, [(3, 1292), (0, 5000), (7, 40), (15, 6000), (16, 100), (200, 1)], SONAR)
    assert r[3] == pytest.approx(1.292) and r[0] == 5.0 and r[7] == 0.1 and r[15] == 5.0
    assert len(r) == 16 and r[1:3] == (5.0, 5.0)
    r2 = sonar_update(r, [(4, 2000)], SONAR)  # missing readings keep their last value
    assert r2[3] == pytest.approx(1.292) and r2[4] == 2.0


def _report(*sips: Sip, session: int = 1, odoms: list[tuple[float, float, float]] | None = None,
            up: bool = True) -> LinkReport:
    odoms = odoms or [(s.x_raw * DIST_CONV_MM / 1000, 0.0, s.th_rad) for s in sips]
    return LinkReport(up=up, samples=tuple(Sample(session, o, s) for o, s in zip(odoms, sips, strict=True)))


def test_fold_pose_velocity_stall_and_hold() -> None:
    t = initial_track(-1.2, 0.0, 0.0, 5.0)
    t = fold(t, _report(_sip(0.0), _sip(100.0, left=190, right=210, rot_vel_x10=-100, stall=0x0100)), SONAR)
    assert (t.x_m, t.y_m) == pytest.approx((-1.2 + 0.1, 0.0), abs=1e-3)
    assert t.v_mps == pytest.approx(0.2) and t.w_radps == pytest.approx(math.radians(-10.0))
    assert t.stalled and t.up and t.session == 1
    t = fold(t, _report(), SONAR)  # a tick between two SIPs: the last values stand
    assert t.stalled and t.v_mps == pytest.approx(0.2)
    t = fold(t, _report(_sip(120.0, left=200, right=200)), SONAR)
    assert not t.stalled and t.x_m == pytest.approx(-1.08, abs=1e-3)
    t = fold(t, LinkReport(up=False), SONAR)  # link down: held where it was
    assert not t.up and (t.v_mps, t.w_radps, t.stalled) == (0.0, 0.0, False) and t.x_m == pytest.approx(-1.08, abs=1e-3)


def test_fold_reanchors_a_new_session_where_the_robot_was() -> None:
    t = fold(initial_track(0.0, 0.0, 0.0, 5.0), _report(_sip(0.0), _sip(500.0)), SONAR)
    # reconnect: MobileSim reset the odometry to 0 (a real robot would not: either way it is anchored)
    t = fold(t, _report(_sip(0.0), _sip(250.0), session=2), SONAR)
    assert t.x_m == pytest.approx(0.75, abs=1e-3) and t.session == 2


class FakeSource:
    """A LinkSource fed by the test."""

    def __init__(self) -> None:
        self.reports: dict[str, LinkReport] = {}
        self.sent: list[tuple[str, float, float] | tuple[str, str]] = []
        self.closed = False

    def take(self) -> dict[str, LinkReport]:
        out, self.reports = self.reports, {}
        return out

    def command(self, robot_id: str, v_mps: float, w_radps: float) -> None:
        self.sent.append((robot_id, v_mps, w_radps))

    def hold(self, robot_id: str) -> None:
        self.sent.append((robot_id, "hold"))

    def stats(self) -> dict[str, dict[str, object]]:
        return {"r0": {"reconnects": 0}}

    def close(self) -> None:
        self.closed = True


@pytest.fixture
def scn():
    return load_scenario(SCENARIOS / "two_robot_line.toml")


def test_arcos_run_publishes_what_world_run_publishes(scn) -> None:
    sim, src = WorldRun(scn, 0, "fleet/default"), FakeSource()
    run = ArcosRun(scn, 0, "fleet/default", src)
    a, b = sim.outputs(), run.outputs()
    assert [k for k, _ in a] == [k for k, _ in b]  # same keys, same order (no link event yet)
    same = [(msgspec.json.encode(x), msgspec.json.encode(y)) for (_, x), (_, y) in zip(a, b, strict=True)
            if not isinstance(x, SonarScan | AgentInputs)]
    assert all(x == y for x, y in same)  # map, formation, start poses, tick marker: byte for byte
    scans = [m for _, m in b if isinstance(m, SonarScan)]
    assert [s.ranges_m for s in scans] == [(5.0,) * 16] * 2  # no SIP yet: every transducer at max range
    frames = [m for _, m in b if isinstance(m, AgentInputs)]  # each agent's frame: the robot's own sonar
    assert [f.sonar for f in frames] == scans
    assert [f.poses for f in frames] == [x.poses for _, x in a if isinstance(x, AgentInputs)]
    assert isinstance(b[-1][1], Tick) and b[-1][1].robots == IDS


def test_arcos_run_poses_sonar_events_commands(scn) -> None:
    src = FakeSource()
    run = ArcosRun(scn, 0, "fleet/default", src)
    run.outputs()
    run.advance({"r0": (0.3, 0.1), "r1": (math.nan, 0.0)})  # r1 missing a usable command: held
    assert src.sent == [("r0", 0.3, 0.1), ("r1", "hold")] and run.tick == 1
    src.reports = {"r0": _report(_sip(0.0), _sip(200.0, stall=1, sonar=((2, 1500),))),
                   "r1": LinkReport(up=False, events=(("link-lost", "cable"),))}
    src.reports["r0"] = msgspec.structs.replace(src.reports["r0"], events=(("link-up", "session 1"),))
    out = {type(m).__name__ + getattr(m, "robot_id", "") + getattr(m, "kind", ""): m for _, m in run.outputs()}
    pose = out["Poser0"]
    assert isinstance(pose, Pose) and pose.tick == 1 and pose.x_m == pytest.approx(0.2, abs=1e-3) and pose.stalled
    sonar = out["SonarScanr0"]
    assert isinstance(sonar, SonarScan) and sonar.ranges_m[2] == 1.5 and sonar.ranges_m[0] == 5.0
    assert out["AgentInputsr0"].sonar == sonar  # r0's agent gets the robot's own sonar in its frame
    assert isinstance(out["Eventr1link-lost"], Event) and "Eventr0link-up" in out
    assert run.faults == 1  # link-lost counts, link-up does not
    run.advance({})
    run.outputs()
    s = run.summary()
    assert s["collisions"] == 1 and s["backend"] == "arcos" and s["links"] == {"r0": {"reconnects": 0}}
    run.close()
    assert src.closed


def test_a_simulator_that_tells_its_truth_is_recorded_and_measured_beside_the_odometry(scn) -> None:
    """MobileSim's SIMSTAT stream (a true pose with each SIP) goes on robot/<id>/truth and into the
    summary's truth block; the poses the agents get stay the odometry's. A peer that sends no truth
    (a real robot) has neither."""
    src = FakeSource()
    run = ArcosRun(scn, 0, "fleet/default", src)
    first = run.outputs()
    assert not any(isinstance(m, TruePose) for _, m in first) and not run.records_truth
    start = run.tracks["r0"]
    truth = (start.x_m + 0.25, start.y_m + 0.05, 0.02)  # the odometry says 0.2 m straight on
    src.reports = {"r0": LinkReport(up=True, samples=(
        Sample(1, (0.0, 0.0, 0.0), _sip(0.0), truth=(start.x_m, start.y_m, 0.0)),
        Sample(1, (0.2, 0.0, 0.0), _sip(200.0), truth=truth)))}
    run.advance({})
    out = run.outputs()
    trues = [(k, m) for k, m in out if isinstance(m, TruePose)]
    assert [k for k, _ in trues] == ["fleet/default/robot/r0/truth"]  # r1's peer told nothing
    assert (trues[0][1].x_m, trues[0][1].y_m, trues[0][1].theta_rad) == truth
    pose = next(m for _, m in out if isinstance(m, Pose) and m.robot_id == "r0")
    assert pose.x_m == pytest.approx(start.x_m + 0.2, abs=1e-3)  # the agents get the odometry
    run.advance({})
    run.outputs()
    t = run.summary()["truth"]
    assert t["odometry_error_m"] == {"r0": pytest.approx(math.hypot(0.05, 0.05), abs=1e-3)}
    assert t["odometry_error_max_m"]["r0"] == pytest.approx(math.hypot(0.05, 0.05), abs=1e-3)
    assert t["min_clearance_m"] < math.inf and t["collisions"] == 0
    blind = ArcosRun(scn, 0, "fleet/default", FakeSource())
    blind.outputs()
    assert "truth" not in blind.summary()


sips = st.builds(
    Sip, x_raw=st.integers(0, 0x7FFF), y_raw=st.integers(0, 0x7FFF), th_raw=st.integers(-2048, 2047),
    left_mm_s=st.integers(-32768, 32767), right_mm_s=st.integers(-32768, 32767), stall=st.integers(0, 0xFFFF),
    sonar=st.lists(st.tuples(st.integers(0, 255), st.integers(0, 0xFFFF)), max_size=32).map(tuple),
    rot_vel_x10=st.none() | st.integers(-32768, 32767),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(1, 3), st.lists(sips, max_size=3)), max_size=8))
def test_fuzz_fold_any_sips_give_finite_poses_and_16_ranges(reports: list[tuple[bool, int, list[Sip]]]) -> None:
    t = initial_track(0.0, 0.0, 0.0, 5.0)
    for up, session, batch in reports:
        t = fold(t, _report(*batch, session=session, up=up), SONAR)
        assert all(math.isfinite(v) for v in (t.x_m, t.y_m, t.theta_rad, t.v_mps, t.w_radps))
        assert len(t.sonar_m) == 16 and all(0.1 <= r <= 5.0 for r in t.sonar_m)


def test_junk_and_jumping_sips_are_never_taken_as_poses() -> None:
    """After sync, SIPs with valid checksums but junk in them (random odometry, absurd speeds) or an odometry
    jump: each one counted, none moves the track, and the good SIPs after them are taken as before."""
    t = fold(initial_track(0.0, 0.0, 0.0, 5.0), _report(_sip(0.0), _sip(50.0, left=500, right=500)), SONAR)
    assert t.x_m == pytest.approx(0.05, abs=1e-3) and t.implausible == 0
    rng = random.Random(7)
    junk = [Sip(x_raw=rng.randint(0, 0x7FFF), y_raw=rng.randint(0, 0x7FFF), th_raw=rng.randint(-2048, 2047),
                left_mm_s=rng.randint(-32768, 32767), right_mm_s=rng.randint(-32768, 32767), sonar=((3, 300),))
            for _ in range(500)]
    jump = _sip(84_000.0)  # an 84 m odometry jump in one SIP cycle
    t = fold(t, _report(*junk, jump), SONAR)
    assert t.implausible >= 495  # the odd junk SIP may read as a small step of a slow robot, and be taken
    assert math.hypot(t.x_m - 0.05, t.y_m) <= 5 * 1.0 and t.v_mps <= 3.0
    before = t.implausible
    t = fold(t, _report(_sip(100.0, left=500, right=500)), SONAR)  # the robot again, 5 cm on
    assert t.implausible == before and t.x_m == pytest.approx(0.1, abs=1e-3)


def test_a_real_odometry_reset_mid_session_is_taken_after_a_second_of_agreeing_sips() -> None:
    t = fold(initial_track(1.0, 2.0, 0.0, 5.0), _report(_sip(0.0), _sip(300.0)), SONAR)
    reset = [_sip(20_000.0 + 10.0 * k) for k in range(12)]  # odometry now counts from 20 m, the robot 1 cm a SIP
    t = fold(t, _report(*reset), SONAR)
    assert t.implausible == 10  # ten that agree make the new anchor, at the last world pose
    assert t.x_m == pytest.approx(1.3 + 0.02, abs=1e-3) and t.y_m == pytest.approx(2.0)


def test_bad_sips_are_a_fault_of_the_arcos_run(scn) -> None:
    src = FakeSource()
    run = ArcosRun(scn, 0, "fleet/default", src)
    run.outputs()
    run.advance({})
    src.reports = {"r0": _report(_sip(0.0), _sip(84_000.0), _sip(84_010.0))}
    events = [m for _, m in run.outputs() if isinstance(m, Event)]
    assert [(e.kind, e.robot_id) for e in events] == [("bad-sip", "r0")] and "2 implausible SIP(s)" in events[0].detail
    assert run.faults == 1 and run.summary()["faults_by_kind"] == {"bad-sip": 1}
