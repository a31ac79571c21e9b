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
from tests.conftest import SCENARIOS, run_fleet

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


def tick_inputs(path: Path, robot_id: str) -> dict[int, TickInputs]:
    """Every tick's inputs for one robot, read straight from the log (no assembler)."""
    poses: dict[int, list[Pose]] = {}
    sonar: dict[int, SonarScan] = {}
    formation: Formation | None = None
    formations: dict[int, Formation] = {}
    for m in read_log(path):
        if not m.topic.startswith(NS):
            continue
        if m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            poses.setdefault(p.tick, []).append(p)
        elif m.topic.endswith(f"/{robot_id}/sonar"):
            sc = decode_as(m.data, SonarScan)
            sonar[sc.tick] = sc
        elif m.topic == f"{NS}/formation":
            f = decode_as(m.data, Formation)
            formations[f.tick] = f
    out = {}
    for tick in sorted(sonar):
        formation = formations.get(tick, formation)
        out[tick] = TickInputs(tick=tick, t_ns=sonar[tick].t_ns, poses=tuple(poses[tick]), sonar=sonar[tick],
                               formation=formation)
    return out


def test_changed_gain_names_first_divergence() -> None:
    path = golden_path("two_robot_line")
    proc = run_fleet("replay", "check", str(path), "--set", "follower.k1_ps=1.2")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    recorded = {c.tick: c for c in (decode_as(m.data, Command) for m in read_log(path, [f"{NS}/robot/r1/cmd"]))}
    scn = decode_scenario(read_metadata(path)["run"]["scenario_toml"])
    cfg = agent_config(msgspec.structs.replace(scn, follower=msgspec.structs.replace(scn.follower, k1_ps=1.2)), "r1")
    state = initial_state(cfg)
    for tick, inp in tick_inputs(path, "r1").items():  # the changed core fed the recorded inputs
        state, replayed, _, _ = agent_step(state, inp, cfg)
        if replayed != recorded[tick]:
            break
    else:
        pytest.fail("the changed gain never changed a command")
    field = next(f for f in ("v_mps", "w_radps") if getattr(replayed, f) != getattr(recorded[tick], f))
    want = (f"first divergence at tick {tick}, robot r1, channel cmd ({NS}/robot/r1/cmd), field {field}: "
            f"recorded {json.dumps(getattr(recorded[tick], field))}, replayed {json.dumps(getattr(replayed, field))}")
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
    # a follower gain: the first divergence is a follower's command (which follower turns first
    # depends on the fleet's motion: r3 since the planner leader and breadcrumbs, r1 before)
    assert any(f"robot {r}, channel cmd" in lines[0] for r in ("r1", "r2", "r3"))


def test_parallel_check_puts_the_leader_alone_and_every_robot_once() -> None:
    from replay.check import _parts
    from replay.spec import spec_from_scenario

    spec = spec_from_scenario(SCENARIOS / "diamond.toml")
    ids = [r.id for r in spec.scenario.robots]
    leader = next(r.id for r in spec.scenario.robots if r.role == "leader")
    two = _parts(spec, 2)
    assert [leader] in two and sorted(r for p in two for r in p) == sorted(ids)
    eight = _parts(spec, 8)
    assert sorted(r for p in eight for r in p) == sorted(ids) and len(eight) == len(ids)
