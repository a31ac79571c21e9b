"""Odometry that errs: the model (world/odometry.py), belief beside truth in runs, logs and summaries."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import pytest

from engine.lockstep import run_in_process
from replay.spec import apply_sets
from schemas.codec import decode_as
from schemas.config import OdometryModel, decode_scenario, load_scenario
from schemas.errors import ConfigError, FleetError
from schemas.messages import Pose, TruePose
from tests.conftest import SCENARIOS, channels, fleet_up, run_fleet
from world import odometry
from world.geometry import wrap_angle
from world.sim import RobotState

TWO_PCT = ("odometry.mode=random_init", "odometry.x_error=0.02", "odometry.y_error=0.02", "odometry.theta_error=0.02")


def _scn(*sets: str):
    return apply_sets(load_scenario(SCENARIOS / "two_robot_line.toml"), sets)


def _drive(odo: odometry.Odometry, model: OdometryModel, moves: list[tuple[float, float, float]]) -> tuple:
    """Step ``odo`` along true states at (x, y, theta) in turn; returns (odometry, last true state)."""
    before = RobotState(id="r", x_m=moves[0][0], y_m=moves[0][1], theta_rad=moves[0][2])
    for tick, (x, y, th) in enumerate(moves[1:]):
        after = RobotState(id="r", x_m=x, y_m=y, theta_rad=th)
        odo = odometry.step(odo, before, after, model, 0.1, 7, 0, tick)
        before = after
    return odo, before


def test_perfect_odometry_has_no_state_and_believes_the_truth() -> None:
    scn = _scn()
    robots = (RobotState(id="r0", x_m=1.0, y_m=2.0, theta_rad=0.3),
              RobotState(id="r1", x_m=0.0, y_m=0.0, theta_rad=0.0))
    odos = odometry.initial(scn, robots, 3)
    assert odos == (None, None) and not scn.odometry_errs
    assert odometry.believed(None, robots[0]) == (1.0, 2.0, 0.3, 0.0, 0.0)


def test_a_forward_error_lengthens_every_distance_and_a_turn_error_every_turn() -> None:
    model = OdometryModel(mode="constant", x_error=0.02, y_error=0.0, theta_error=0.05)
    start = odometry.Odometry(x_m=0.0, y_m=0.0, theta_rad=0.0, ex=0.02, ey=0.0, eth=0.05)
    straight = [(0.1 * k, 0.0, 0.0) for k in range(101)]  # 10 m along +x
    odo, _ = _drive(start, model, straight)
    assert odo.x_m == pytest.approx(10.2, abs=1e-9) and abs(odo.y_m) < 1e-12
    turn = [(0.0, 0.0, math.radians(5.0) * k) for k in range(19)]  # 90 degrees in place
    odo, _ = _drive(start, model, turn)
    assert odo.theta_rad == pytest.approx(math.radians(90.0) * 1.05, abs=1e-9)
    assert (odo.x_m, odo.y_m) == (0.0, 0.0)


def test_zero_errors_track_the_truth() -> None:
    model = OdometryModel(mode="constant", x_error=0.0, y_error=0.0, theta_error=0.0)
    arc = [(math.sin(0.02 * k) * 5.0, 5.0 - math.cos(0.02 * k) * 5.0, 0.02 * k) for k in range(200)]
    odo, truth = _drive(odometry.Odometry(x_m=0.0, y_m=0.0, theta_rad=0.0), model, arc)
    assert math.hypot(odo.x_m - truth.x_m, odo.y_m - truth.y_m) < 1e-9
    assert abs(wrap_angle(odo.theta_rad - truth.theta_rad)) < 1e-12


def test_random_errors_are_seeded_bounded_and_per_robot() -> None:
    scn = _scn(*TWO_PCT)
    robots = (RobotState(id="r0", x_m=0.0, y_m=0.0, theta_rad=0.0),
              RobotState(id="r1", x_m=0.0, y_m=-1.0, theta_rad=0.0))
    a, b, other = odometry.initial(scn, robots, 3), odometry.initial(scn, robots, 3), odometry.initial(scn, robots, 4)
    assert a == b and a != other and a[0] != a[1]
    for o in (*a, *other):
        assert all(0.0 < abs(e) <= 0.02 for e in (o.ex, o.ey, o.eth))
    each = scn.odometry_of(0).__class__(mode="random_each_update", x_error=0.01, y_error=0.01, theta_error=0.01)
    start = odometry.Odometry(x_m=0.0, y_m=0.0, theta_rad=0.0)
    r0 = RobotState(id="r", x_m=0.0, y_m=0.0, theta_rad=0.0)
    r1 = RobotState(id="r", x_m=0.1, y_m=0.0, theta_rad=0.0)
    drawn = {odometry.step(start, r0, r1, each, 0.1, 3, 0, tick).ex for tick in range(50)}
    assert len(drawn) == 50 and max(abs(e) for e in drawn) <= 0.01


def test_robot_tables_override_the_scenario_one() -> None:
    scn = _scn("odometry.mode=constant", "robots[1].odometry.mode=none")
    assert scn.odometry_of(0).mode == "constant" and scn.odometry_of(1).mode == "none"
    assert scn.odometry_of(0).x_error == 0.0075  # MobileSim's default bound


def test_a_bad_odometry_field_is_named_with_its_line(tmp_path: Path) -> None:
    text = (SCENARIOS / "two_robot_line.toml").read_text() + '\n[odometry]\nmode = "random_init"\nx_error = 0.9\n'
    with pytest.raises(ConfigError) as exc:
        decode_scenario(text, "bad.toml")
    msg = str(exc.value)
    assert "odometry.x_error" in msg and f"bad.toml:{text.splitlines().index('x_error = 0.9') + 1}" in msg
    with pytest.raises(FleetError, match="mode"):
        _scn("odometry.mode=sometimes")


def test_perfect_odometry_changes_no_figure() -> None:
    base = run_in_process(_scn()).summary
    assert "truth" not in base
    assert run_in_process(_scn("odometry.mode=none")).summary == base


def test_drift_is_reported_as_truth_beside_belief() -> None:
    one = run_in_process(_scn(*TWO_PCT)).summary
    assert one == run_in_process(_scn(*TWO_PCT)).summary  # same seed, same bytes
    truth = one["truth"]
    assert set(truth["odometry_error_m"]) == {"r0", "r1"}
    assert all(e > 0.005 for e in truth["odometry_error_max_m"].values())
    assert truth["formation_rms_run_m"] != one["formation_rms_run_m"]
    assert truth["goal_distance_m"] != one["goal_distance_m"]
    assert truth["min_clearance_m"] != one["min_clearance_m"]  # true clearance vs the believed one
    assert truth["collisions"] == one["collisions"]  # contacts are physical: the truth's
    other = run_in_process(_scn(*TWO_PCT), seed=11).summary
    assert other["truth"]["odometry_error_m"] != truth["odometry_error_m"]


def test_a_fleet_records_the_true_pose_beside_the_believed_one(tmp_path: Path) -> None:
    scn = tmp_path / "drift.toml"
    scn.write_text((SCENARIOS / "two_robot_line.toml").read_text()
                   + '\n[odometry]\nmode = "constant"\nx_error = 0.05\ny_error = 0.0\ntheta_error = 0.05\n')
    out = tmp_path / "run"
    s = fleet_up(str(scn), out)
    log = out / "run.mcap"
    ch = channels(log)
    for rid in ("r0", "r1"):
        poses = [decode_as(b, Pose) for b in ch[f"fleet/default/robot/{rid}/pose"]]
        truths = [decode_as(b, TruePose) for b in ch[f"fleet/default/robot/{rid}/truth"]]
        assert [p.tick for p in poses] == [t.tick for t in truths] == list(range(s["ticks"]))
        gap = math.hypot(poses[-1].x_m - truths[-1].x_m, poses[-1].y_m - truths[-1].y_m)
        assert gap == pytest.approx(s["truth"]["odometry_error_m"][rid], abs=1e-4) and gap > 0.05
    assert len(ch["/viz/scene/truth"]) == s["ticks"]
    layout = json.loads((out / "layout.json").read_text())
    assert "/viz/scene/truth" in json.dumps(layout)
    check = run_fleet("replay", "check", str(log))
    assert check.returncode == 0 and "identical" in check.stdout, check.stdout + check.stderr
    assert msgspec.json.decode((out / "summary.json").read_bytes())["truth"] == s["truth"]
