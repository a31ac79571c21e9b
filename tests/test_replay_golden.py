"""Golden logs: `fleet replay check` reproduces every one, names the first divergence under --set,
and resim rebuilds each byte for byte (regenerate them with `make golden` after an intended change)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import msgspec
import pytest

from agents.core import TickInputs, agent_step, initial_state
from replay.golden import GOLDEN, golden_path
from replay.mcapio import read_log, read_metadata
from replay.resim import outside_inputs, resim
from replay.spec import load_spec
from schemas.codec import decode_as
from schemas.config import agent_config, decode_scenario
from schemas.messages import Command, Formation, Pose, SonarScan
from tests.conftest import run_fleet

NS = "fleet/default"


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_log_is_small_and_self_contained(name: str) -> None:
    path = golden_path(name)
    assert path.stat().st_size < 1_000_000
    run = read_metadata(path)["run"]
    assert run["scenario_name"] == name
    assert decode_scenario(run["scenario_toml"]).name == name  # the scenario travels inside the log
    assert float(run["duration_s"]) == GOLDEN[name]
    assert {"seed", "clock", "versions", "ns", "parameters"} <= set(run)


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_check_passes_on_golden(name: str) -> None:
    proc = run_fleet("replay", "check", str(golden_path(name)))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    assert "identical" in lines[0]
    ticks = round(GOLDEN[name] / 0.1) + 1
    assert f"{ticks} ticks" in lines[0]


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_resim_rebuilds_golden_byte_for_byte(name: str) -> None:
    path = golden_path(name)
    spec = load_spec(path)
    out = io.BytesIO()
    resim(spec, out, outside_inputs(str(path), spec.ns, spec.scenario.dt_s))
    assert out.getvalue() == path.read_bytes()


def tick0_inputs(path: Path, robot_id: str) -> TickInputs:
    """The inputs of tick 0 for one robot, read straight from the log (no assembler)."""
    poses, sonar, formation = [], None, None
    for m in read_log(path):
        head = msgspec.json.decode(m.data)
        if not m.topic.startswith(NS) or head.get("tick") != 0:
            continue
        if m.topic.endswith("/pose"):
            poses.append(decode_as(m.data, Pose))
        elif m.topic.endswith(f"/{robot_id}/sonar"):
            sonar = decode_as(m.data, SonarScan)
        elif m.topic == f"{NS}/formation":
            formation = decode_as(m.data, Formation)
    assert sonar is not None
    return TickInputs(tick=0, t_ns=0, poses=tuple(poses), sonar=sonar, formation=formation)


def test_changed_gain_names_first_divergence() -> None:
    path = golden_path("two_robot_line")
    proc = run_fleet("replay", "check", str(path), "--set", "follower.k1_ps=1.2")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    recorded = next(decode_as(m.data, Command) for m in read_log(path, [f"{NS}/robot/r1/cmd"]))
    scn = decode_scenario(read_metadata(path)["run"]["scenario_toml"])
    cfg = agent_config(msgspec.structs.replace(scn, follower=msgspec.structs.replace(scn.follower, k1_ps=1.2)), "r1")
    _, replayed, _ = agent_step(initial_state(cfg), tick0_inputs(path, "r1"), cfg)
    assert replayed.v_mps != recorded.v_mps
    want = (f"first divergence at tick 0, robot r1, channel cmd ({NS}/robot/r1/cmd), field v_mps: "
            f"recorded {json.dumps(recorded.v_mps)}, replayed {json.dumps(replayed.v_mps)}")
    assert lines[0].endswith(want), lines[0]


def test_leader_speed_change_diverges_on_the_leader_and_default_value_does_not() -> None:
    path = str(golden_path("two_robot_line"))
    changed = run_fleet("replay", "check", path, "--set", "leader.cruise_mps=0.3")
    assert changed.returncode == 3
    assert ", robot r0, channel cmd " in changed.stdout
    same = run_fleet("replay", "check", path, "--set", "leader.cruise_mps=0.4", "--set", "follower.k1_ps=1")
    assert same.returncode == 0, same.stdout + same.stderr


@pytest.mark.parametrize(("item", "message"), [
    ("follower.k1=1.2", "unknown parameter 'follower.k1' (did you mean 'follower.k1_ps'?)"),
    ("follower.k1_ps=fast", "--set follower.k1_ps=fast: Expected `float`, got `str`"),
    ("follower.k1_ps=-1", "--set follower.k1_ps=-1: Expected `float` > 0.0"),
    ("follower", "expected KEY=VALUE"),
    ("leader=1", "'leader' is a table"),
])
def test_bad_set_is_one_clear_line(item: str, message: str) -> None:
    proc = run_fleet("replay", "check", str(golden_path("two_robot_line")), "--set", item)
    assert proc.returncode == 1
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("fleet: error: ")
    assert message in lines[0]


def test_info_lists_channels_scenario_and_seed() -> None:
    proc = run_fleet("replay", "info", str(golden_path("diamond")))
    assert proc.returncode == 0, proc.stderr
    assert "scenario:  diamond   seed: 3   clock: lockstep" in proc.stdout
    assert "duration: 12.0 s sim" in proc.stdout
    for topic in (f"{NS}/robot/r3/cmd", "/viz/scene/sonar", "/viz/tf", "/viz/path/r2", "/viz/formation_error/r1"):
        assert f"  {topic}  [" in proc.stdout
    assert "       121   10.00 Hz  fleet/default/world/tick  [fleet.Tick]" in proc.stdout


def test_parallel_check_reports_what_one_process_reports() -> None:
    path = str(golden_path("diamond"))
    lines = []
    for jobs in ("1", "3"):
        ok = run_fleet("replay", "check", path, "--jobs", jobs)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert "968 outputs compared" in ok.stdout
        bad = run_fleet("replay", "check", path, "--jobs", jobs, "--set", "follower.k2_ps=1.5")
        assert bad.returncode == 3
        lines.append(bad.stdout)
    assert lines[0] == lines[1]
    assert "robot r1, channel cmd" in lines[0]
