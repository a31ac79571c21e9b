"""Followers that correct the other robots' broadcast positions by their own sonar (agents/sighting.py)."""

from __future__ import annotations

import math

import msgspec
import pytest

from agents.follower import FollowerState, follower_step
from agents.sighting import shifted, sight_others
from agents.sonar import ALL_SONAR_IDS, beam_points
from engine.lockstep import run_in_process
from replay.spec import apply_sets
from schemas.config import load_scenario
from tests.conftest import SCENARIOS
from tests.refsim import scan_of
from tests.test_follower import make_cfg, pose

R = 0.25  # make_cfg's robot radius
TWO_PCT = ("odometry.mode=random_init", "odometry.x_error=0.02", "odometry.y_error=0.02", "odometry.theta_error=0.02")


def _converge(own, truth, broadcast, ticks: int, walls=(), **params):
    """Run the correction ``ticks`` times on a fixed scene; the last offsets and corrected others."""
    cfg = make_cfg(sonar_fix=True, **params)
    scan = scan_of(own.x_m, own.y_m, own.theta_rad, ((truth[0], truth[1], R),), walls)
    fixes, others = (), (broadcast,)
    for _ in range(ticks):
        fixes, others = sight_others(fixes, own, (broadcast,), scan, cfg)
    return fixes, others


def _box(x: float, y: float, th: float) -> tuple[tuple[float, float, float, float], ...]:
    """The P3-DX body box at pose (x, y, th) as four segments (210 mm ahead, 301 behind, 425 wide)."""
    c, s = math.cos(th), math.sin(th)
    corners = [(0.210, 0.2125), (-0.301, 0.2125), (-0.301, -0.2125), (0.210, -0.2125)]
    pts = [(x + c * u - s * v, y + s * u + c * v) for u, v in corners]
    return tuple((*pts[i], *pts[(i + 1) % 4]) for i in range(4))


@pytest.mark.parametrize("bearing_deg", [0.0, 20.0])
def test_a_p3dx_body_is_fitted_as_its_box_where_a_circle_would_be_biased(bearing_deg: float) -> None:
    """A leader 1.2 m ahead whose body is the P3-DX box (as on MobileSim, or a real robot): its rear
    face is 301 mm behind its centre. Fitted as the box, the broadcast is pulled onto the truth along
    the rear face's normal (dead ahead, a flat face tells nothing along itself; 20 degrees off, a
    side shows too and the whole offset is found); fitted as a 250 mm circle, it is put ~5-11 cm
    too near."""
    own = pose(0.0, 0.0, 0.0, rid="f1")
    b = math.radians(bearing_deg)
    true = (1.2 * math.cos(b), 1.2 * math.sin(b), 0.1)
    normal = (math.cos(true[2]), math.sin(true[2]))  # of its rear face
    scan = scan_of(own.x_m, own.y_m, own.theta_rad, (), _box(*true))
    broadcast = pose(true[0] - 0.09, true[1] + 0.07, true[2], rid="l")
    errors = {}
    for body in ("p3dx", "circle"):
        cfg = make_cfg(sonar_fix=True, sonar_fix_body=body)
        fixes, others = (), (broadcast,)
        for _ in range(120):
            fixes, others = sight_others(fixes, own, (broadcast,), scan, cfg)
        ex, ey = others[0].x_m - true[0], others[0].y_m - true[1]
        errors[body] = (ex * normal[0] + ey * normal[1], math.hypot(ex, ey))  # along the face normal, in all
    assert abs(errors["p3dx"][0]) < 0.005, errors
    if bearing_deg:
        assert errors["p3dx"][1] < 0.005, errors
    assert errors["circle"][0] < -0.03, errors  # the circle's bias: the leader put too near


@pytest.mark.parametrize("true_xy", [(1.0, 0.0), (0.9, 0.3)])
def test_a_drifted_leader_is_pulled_to_where_the_sonar_sees_it(true_xy: tuple[float, float]) -> None:
    own = pose(0.0, 0.0, 0.0, rid="f1")
    broadcast = pose(true_xy[0] - 0.08, true_xy[1] + 0.10, 0.0, rid="l")  # 13 cm off, in the follower's frame
    fixes, (seen,) = _converge(own, true_xy, broadcast, 80)
    assert [f[0] for f in fixes] == ["l"]
    # two transducers' returns lie on the true body: its centre is found to within a centimetre
    assert math.hypot(seen.x_m - true_xy[0], seen.y_m - true_xy[1]) < 0.01
    assert (seen.theta_rad, seen.v_mps) == (broadcast.theta_rad, broadcast.v_mps)  # only the position moves


def test_one_return_fixes_the_range_along_it_only() -> None:
    own, true_xy = pose(0.0, 0.0, 0.0, rid="f1"), (1.2, -0.25)  # only transducer 4 (-10 degrees) sees it
    broadcast = pose(true_xy[0] - 0.08, true_xy[1] + 0.10, 0.0, rid="l")
    scan = scan_of(0.0, 0.0, 0.0, ((true_xy[0], true_xy[1], R),))
    assert sum(r < 5.0 for r in scan.ranges_m) == 1
    _, (seen,) = _converge(own, true_xy, broadcast, 80)
    (hx,), (hy,) = beam_points(own, scan, ALL_SONAR_IDS, 0.0, 5.0)  # where that return is
    before = math.hypot(broadcast.x_m - true_xy[0], broadcast.y_m - true_xy[1])
    after = math.hypot(seen.x_m - true_xy[0], seen.y_m - true_xy[1])
    assert after < before  # nearer the truth, on the circle of centres the one return allows
    assert abs(math.hypot(seen.x_m - hx, seen.y_m - hy) - R) < 1e-3


def test_without_returns_an_offset_stays_and_far_echoes_are_not_a_robot() -> None:
    own = pose(0.0, 0.0, 0.0, rid="f1")
    cfg = make_cfg(sonar_fix=True)
    leader = pose(1.0, 0.0, 0.0, rid="l")
    nothing = scan_of(0.0, 0.0, 0.0, ())
    fixes, (seen,) = sight_others((("l", 0.05, -0.02),), own, (leader,), nothing, cfg)
    assert fixes == (("l", 0.05, -0.02),) and (seen.x_m, seen.y_m) == (1.05, -0.02)
    # a wall 0.5 m behind where the leader is believed: its echoes are outside the gate
    wall = scan_of(0.0, 0.0, 0.0, (), ((2.5, -3.0, 2.5, 3.0),))
    assert sight_others((), own, (leader,), wall, cfg) == ((), (leader,))


def test_the_correction_is_bounded_and_its_gain_sets_the_pace() -> None:
    own, broadcast = pose(0.0, 0.0, 0.0, rid="f1"), pose(1.0, 0.12, 0.0, rid="l")
    slow, _ = _converge(own, (1.0, 0.0), broadcast, 3, sonar_fix_gain=0.05)
    fast, _ = _converge(own, (1.0, 0.0), broadcast, 3, sonar_fix_gain=0.5)
    assert 0.0 < -slow[0][2] < -fast[0][2] < 0.125  # the pull is toward the truth, faster with more gain
    capped, (seen,) = _converge(own, (1.0, 0.0), broadcast, 80, sonar_fix_max_m=0.03)
    assert math.hypot(capped[0][1], capped[0][2]) == pytest.approx(0.03, abs=1e-12)
    assert shifted(broadcast, capped) == seen


def test_off_by_default_and_pure() -> None:
    own, leader = pose(0.0, 0.0, 0.0, rid="f1"), pose(1.0, 0.1, 0.0, rid="l")
    scan = scan_of(0.0, 0.0, 0.0, ((1.0, 0.0, R),))
    slot = (-1.0, 0.0, 0.0, 0.0)
    off = follower_step(FollowerState(), 0.0, 0.1, own, leader, (leader,), scan, slot, make_cfg())
    assert off[0].fixes == ()
    st = FollowerState()
    a = follower_step(st, 0.0, 0.1, own, leader, (leader,), scan, slot, make_cfg(sonar_fix=True))
    b = follower_step(st, 0.0, 0.1, own, leader, (leader,), scan, slot, make_cfg(sonar_fix=True))
    assert st.fixes == () and a[0].fixes == b[0].fixes and a[1:3] == b[1:3]
    assert a[0].fixes[0][0] == "l" and a[0].fixes[0][2] < 0.0  # pulled toward y = 0, where the echo is
    assert a[1:3] != off[1:3]  # and the command follows the corrected leader


def _true_rms(*sets: str) -> tuple[float, float]:
    scn = apply_sets(load_scenario(SCENARIOS / "fig8_two.toml"), sets)
    s = run_in_process(scn).summary
    t = s.get("truth", s)
    return float(s["formation_rms_m"]), float(t["formation_rms_m"])  # type: ignore[arg-type]


def test_under_two_percent_drift_the_fix_holds_the_true_formation_near_the_believed_one() -> None:
    believed, _ = _true_rms()
    _, drifted = _true_rms(*TWO_PCT)
    _, fixed = _true_rms(*TWO_PCT, "follower.sonar_fix=true")
    assert drifted > 4 * believed  # the drift is real: a formation that believes it is in place is not
    assert fixed <= 2 * believed and fixed < drifted / 4
    again = (_true_rms("follower.sonar_fix=true"), _true_rms("follower.sonar_fix=true"))
    assert msgspec.json.encode(again[0]) == msgspec.json.encode(again[1])
