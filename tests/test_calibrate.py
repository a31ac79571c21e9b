"""``fleet calibrate``: the response model fitted to step-test logs recovers the parameters the log was made with.

Logs come from scenarios/calibration.toml (the step-test leader, agents/steptest.py) run in the lockstep
engine in process (``replay.resim``: the bytes ``fleet up`` records) under several ``[limits]``, with sonar
noise on. The fit sees the poses as a Pioneer's SIPs report them too (whole millimetres, whole degrees).
The ARCOS path (pioneer-sim, realtime) is the last test here: its log fits to the robot's delay, without the
path's tick.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import msgspec
import pytest

from agents.steptest import DEFAULT_SCRIPT, StepTestParams, command_at, script_ticks
from fleet.calibrate import (
    Dataset,
    _dataset,
    calibrate,
    fit,
    limits_toml,
    prediction_errors,
    report_lines,
    scenario_with_limits,
)
from fleet.cli import main
from replay.compare_sim import RobotLog, load_limits, path_ticks, read_robot_logs
from replay.resim import resim
from replay.spec import spec_from_scenario
from schemas.codec import decode_as
from schemas.config import DriveLimits, load_scenario
from schemas.messages import Command, Pose
from tests.conftest import SCENARIOS

CALIBRATION = SCENARIOS / "calibration.toml"

SETTINGS: dict[str, dict[str, object]] = {
    "default": {},
    "fast-slow": {"delay_s": 0.2, "accel_mps2": 0.5, "decel_mps2": 0.3, "w_accel_radps2": 2.5,
                  "w_decel_radps2": 1.2, "v_max_mps": 0.6, "w_max_radps": math.radians(80.0),
                  "instant_reversal": False},
    "slow-long": {"delay_s": 0.5, "accel_mps2": 0.25, "decel_mps2": 0.9, "w_accel_radps2": 1.0,
                  "w_decel_radps2": 3.0, "quantise": False},
}
"""Response models the sim records the step test with (the fields not given are the defaults)."""


def _toml_value(v: object) -> str:
    return str(v).lower() if isinstance(v, bool) else repr(v)


def variant(tmp: Path, name: str, limits: dict[str, object], source: Path = CALIBRATION, noise_m: float = 0.03,
            seed: int = 11) -> Path:
    """``source`` with these ``[limits]``, sonar noise and seed, as a scenario file in ``tmp``."""
    text = source.read_text().replace("\nseed = ", f"\nseed = {seed}\n# was: seed = ", 1)
    text += "\n[limits]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in limits.items())
    text += f"\n[sonar]\nnoise_std_m = {noise_m}\n"
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def record(scenario: Path, out: Path) -> Path:
    """The lockstep log of ``scenario`` (what ``fleet up`` records), made in process."""
    with out.open("wb") as f:
        resim(spec_from_scenario(scenario), f)
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("calibrate")
    return {name: record(variant(tmp, name, lim), tmp / f"{name}.mcap") for name, lim in SETTINGS.items()}


def sip_poses(rlog: RobotLog) -> RobotLog:
    """The poses as SIPs carry them: whole millimetres, whole degrees."""
    def q(p: Pose) -> Pose:
        return msgspec.structs.replace(p, x_m=round(p.x_m * 1000.0) / 1000.0, y_m=round(p.y_m * 1000.0) / 1000.0,
                                       theta_rad=math.radians(round(math.degrees(p.theta_rad))))

    return rlog._replace(poses={k: q(p) for k, p in rlog.poses.items()})


def sip_dataset(log: Path, robot: str = "r0") -> tuple[Dataset, DriveLimits]:
    spec, rlogs = read_robot_logs(log)
    ds = _dataset(f"{log.name}:{robot}", sip_poses(rlogs[robot]), spec.scenario.dt_s)
    assert ds is not None
    return ds, spec.scenario.limits


def test_the_step_test_plays_its_script_and_the_log_holds_it(logs: dict[str, Path]) -> None:
    spec, rlogs = read_robot_logs(logs["default"])
    segs = StepTestParams().segments
    shipped = msgspec.convert(load_scenario(CALIBRATION).leader.controller_params, StepTestParams)
    assert shipped.segments == segs == DEFAULT_SCRIPT  # the scenario spells out the controller's default script
    cmds = rlogs["r0"].cmds
    assert len(cmds) > 800
    for tick, cmd in cmds.items():
        want = command_at(segs, tick, spec.scenario.dt_s) or (0.0, 0.0)
        assert tuple(cmd) == want, tick
    # raw steps, not rate-limited by the agent: the command jumps where a segment starts
    start = script_ticks(segs, 0.1)[0]
    assert cmds[start - 1] == (0.0, 0.0) and cmds[start][1] == math.radians(30.0)
    assert spec.scenario.robots[0].role == "leader" and len(spec.scenario.robots) == 1


@pytest.mark.parametrize("name", list(SETTINGS))
def test_calibrate_recovers_the_parameters_exactly_from_exact_poses(logs: dict[str, Path], name: str) -> None:
    result, data = calibrate([logs[name]])
    want = msgspec.structs.replace(DriveLimits(), **SETTINGS[name])
    assert result.limits == want, (result.limits, want)
    assert abs(result.delay_ticks - round(want.delay_s / 0.1)) < 1e-3
    for horizon, err in prediction_errors(data[0], result.limits).items():
        assert err < 1e-9, (horizon, err)


TOLERANCE = {"accel_mps2": 0.02, "decel_mps2": 0.02, "w_accel_radps2": 0.03, "w_decel_radps2": 0.03,
             "v_max_mps": 0.01, "w_max_radps": 0.01}
"""Relative tolerances of the fit from SIP-quantised poses (whole mm, whole degrees)."""


@pytest.mark.parametrize("name", list(SETTINGS))
def test_calibrate_recovers_the_parameters_from_sip_poses(logs: dict[str, Path], name: str) -> None:
    ds, base = sip_dataset(logs[name])
    want = msgspec.structs.replace(DriveLimits(), **SETTINGS[name])
    result = fit([ds], base, start=DriveLimits(delay_s=0.9, instant_reversal=not want.instant_reversal))
    got = result.limits
    assert got.delay_s == want.delay_s, result.delay_ticks
    assert abs(result.delay_ticks - want.delay_s / 0.1) < 0.05
    for field, tol in TOLERANCE.items():
        value, true = getattr(got, field), getattr(want, field)
        assert abs(value - true) <= tol * true, (field, value, true)
        sigma = result.params[field][1]
        assert 0.0 <= sigma < tol * true, (field, sigma)
    assert got.instant_reversal is want.instant_reversal
    assert got.quantise is want.quantise
    errs = prediction_errors(ds, got)
    assert errs[1.0] < 0.005 and errs[0.1] < 0.002, errs


def test_a_log_of_the_arcos_path_calibrates_to_the_robots_delay_not_the_paths(logs: dict[str, Path],
                                                                              tmp_path: Path) -> None:
    """The realtime arcos world shows a command one tick later than the robot acts on it (pioneer-sim acting
    n ticks after a command reaches it shows it n + 1 ticks later in the log): that tick is the path's, known
    from the log's backend, and the fit writes the robot's n. The slow-long log (5 ticks from a command to the
    pose that shows it) read as a log of that path: a robot of 4 ticks, everything else as fitted without it."""
    assert (path_ticks({"backend": "arcos"}), path_ticks({"backend": "sim"}), path_ticks({})) == (1, 0, 0)
    ds, base = sip_dataset(logs["slow-long"])
    plain = fit([ds], base)
    behind = fit([ds._replace(path=1)], base)
    assert plain.limits.delay_s == 0.5 and behind.limits.delay_s == 0.4
    assert abs(behind.delay_ticks - 4.0) < 0.05 and behind.path == (1,) and plain.path == (0,)
    assert behind.limits == msgspec.structs.replace(plain.limits, delay_s=0.4)
    assert prediction_errors(ds._replace(path=1), behind.limits) == prediction_errors(ds, plain.limits)
    text = "\n".join(report_lines(behind, [ds._replace(path=1)]))
    assert "+ 1 tick(s) on the log's backend's path" in text and "5.00 ticks from a command" in text, text
    assert "+ 1 tick(s) of the backend's path" in limits_toml(behind)


def test_a_limit_the_log_never_reaches_keeps_the_logs_value(tmp_path: Path) -> None:
    slow = [{"t_s": 1.0}, {"t_s": 3.0, "v_mps": 0.3}, {"t_s": 3.0}, {"t_s": 3.0, "w_degps": 40.0}, {"t_s": 3.0}]
    text = CALIBRATION.read_text().split("[leader.controller_params]")[0]
    text += "[leader.controller_params]\nsegments = [" + ", ".join(
        "{" + ", ".join(f"{k} = {v}" for k, v in s.items()) + "}" for s in slow) + "]\n"
    text += "\n[limits]\nv_max_mps = 0.9\nw_max_radps = 2.0\n"
    (tmp_path / "slow.toml").write_text(text.replace("duration_s = 100", "duration_s = 14"))
    log = record(tmp_path / "slow.toml", tmp_path / "slow.mcap")
    result, _ = calibrate([log])
    assert result.params["v_max_mps"][2] is False and result.params["w_max_radps"][2] is False
    assert result.limits.v_max_mps == 0.9 and result.limits.w_max_radps == 2.0
    assert result.limits.accel_mps2 == 0.3 and result.limits.delay_s == 0.3


def test_the_calibrated_model_predicts_an_unseen_run(logs: dict[str, Path], tmp_path: Path) -> None:
    """Fit on the step test, predict the leader of another scenario, driven by its own controller."""
    name = "fast-slow"
    ds, _ = sip_dataset(logs[name])
    result = fit([ds], DriveLimits())
    other = record(variant(tmp_path, "alone", SETTINGS[name], SCENARIOS / "leader_alone.toml", seed=4),
                   tmp_path / "alone.mcap")
    unseen, _ = sip_dataset(other)
    errs = prediction_errors(unseen, result.limits)
    assert errs[1.0] < 0.02, errs
    wrong = prediction_errors(unseen, DriveLimits())
    assert wrong[1.0] > 2 * errs[1.0], (wrong, errs)


def test_the_limits_file_reads_back_and_runs_a_scenario(logs: dict[str, Path], tmp_path: Path) -> None:
    result, _ = calibrate([logs["slow-long"]])
    path = tmp_path / "limits.toml"
    path.write_text(limits_toml(result))
    assert load_limits(path) == result.limits
    assert tomllib.loads(path.read_text())["limits"]["delay_s"] == 0.5
    scn_path = scenario_with_limits(SCENARIOS / "diamond.toml", path, tmp_path)
    scn, orig = load_scenario(scn_path), load_scenario(SCENARIOS / "diamond.toml")
    assert scn.limits == result.limits
    assert msgspec.structs.replace(scn, limits=orig.limits) == orig


def test_fleet_calibrate_writes_the_limits_and_the_plot(logs: dict[str, Path], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fit" / "limits.toml"
    assert main(["calibrate", str(logs["fast-slow"]), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "delay_s" in text and "pose prediction RMS error" in text and "+-" in text
    assert load_limits(out) == msgspec.structs.replace(DriveLimits(), **SETTINGS["fast-slow"])
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert main(["calibrate", str(logs["fast-slow"]), "-o", str(out), "--robot", "r7", "--no-plot"]) == 1
    assert "no robot r7" in capsys.readouterr().err


def test_the_recorded_commands_are_the_scripts_through_fleet_cat(logs: dict[str, Path]) -> None:
    """The log's Command messages decode and tick once per tick (what the fit reads)."""
    from replay.mcapio import read_log

    ticks = [decode_as(m.data, Command).tick for m in read_log(logs["default"], topics=["fleet/default/robot/r0/cmd"])]
    assert ticks == list(range(len(ticks)))


ARCOS_SCRIPT = ("{ t_s = 1.0 }, { t_s = 3.0, v_mps = 0.4 }, { t_s = 2.5 }, { t_s = 2.5, w_degps = 45.0 }, "
                "{ t_s = 2.0 }, { t_s = 3.0, v_mps = -0.4 }, { t_s = 2.5 }, { t_s = 2.5, w_degps = -60.0 }, "
                "{ t_s = 2.0 }")
"""A 21 s step test (a shorter script than the shipped one: this test runs on the wall clock)."""


def test_the_arcos_path_records_a_calibration_log_from_pioneer_sim_and_calibrates_it(tmp_path: Path) -> None:
    """pioneer-sim with other accelerations, fleet up --backend arcos --limits on the realtime clock, fleet
    calibrate: the fit finds pioneer-sim's response, not what the agents were told."""
    from tests.conftest import popen_fleet, run_fleet

    text = CALIBRATION.read_text().split("[leader.controller_params]")[0]
    text += f"[leader.controller_params]\nsegments = [{ARCOS_SCRIPT}]\n"
    (tmp_path / "short.toml").write_text(text)
    robot = variant(tmp_path, "robot", {"accel_mps2": 0.5, "decel_mps2": 0.4, "w_accel_radps2": 2.5},
                    tmp_path / "short.toml")
    sim = popen_fleet("pioneer-sim", str(robot), "--port", "0", "--duration", "60")
    try:
        assert sim.stdout is not None
        line = ""
        while "--robot" not in line:
            line = sim.stdout.readline()
            assert line, f"pioneer-sim printed no --robot line: {sim.stderr.read() if sim.stderr else ''}"
        robot_url = line.split("--robot ")[1].split()[0]
        out = tmp_path / "run"
        told = tmp_path / "told.toml"  # what the agents are told: fleet up --limits
        told.write_text("[limits]\ndelay_s = 0.1\n")
        proc = run_fleet("up", str(tmp_path / "short.toml"), "--backend", "arcos", "--robot", robot_url,
                         "--duration", "22", "--out", str(out), "--no-plot", "--limits", str(told), timeout=120)
        assert (out / "run.mcap").exists(), proc.stderr[-2000:]
    finally:
        sim.kill()
        sim.communicate(timeout=30)
    spec, rlogs = read_robot_logs(out / "run.mcap")
    assert len(rlogs["r0"].poses) > 200 and len(rlogs["r0"].cmds) > 200
    assert spec.scenario.limits == DriveLimits(delay_s=0.1)  # the run, its log and its directory have --limits
    assert load_scenario(out / "short.toml").limits == spec.scenario.limits
    limits = tmp_path / "limits.toml"
    proc = run_fleet("calibrate", str(out / "run.mcap"), "-o", str(limits))
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = load_limits(limits)
    # pioneer-sim acts 3 ticks after a command reaches it; the arcos path's tick is not the robot's: the fit
    # writes 0.3 s (0.2 s if the robot's SIP cycle fell between the world's send and its read of the SIPs)
    assert 0.2 <= got.delay_s <= 0.3, proc.stdout
    assert "+ 1 tick(s) on the log's backend's path" in proc.stdout
    assert abs(got.accel_mps2 - 0.5) <= 0.1 and abs(got.decel_mps2 - 0.4) <= 0.08, proc.stdout
    assert abs(got.w_accel_radps2 - 2.5) <= 0.5 and abs(got.w_decel_radps2 - 1.74) <= 0.35, proc.stdout
    assert "pose prediction RMS error" in proc.stdout
