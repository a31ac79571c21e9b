"""docs/PROTOCOL.md is generated from schemas/ and up to date, its rules agree with the code that enforces
them, and an agent written from it alone (tests/bare_agent.py: zenoh and json, nothing of the project)
drives a real lockstep run to its goal."""

from __future__ import annotations

import ast
import inspect
import json
import re
import subprocess
import sys
from pathlib import Path

import msgspec

from schemas import keys, messages
from schemas import protocol_doc as doc
from schemas.codec import decode_as, encode
from schemas.config import Obstacles, decode_scenario
from schemas.messages import MESSAGE_TYPES, Command, Formation
from tests.conftest import ROOT, popen_fleet, wait_listening
from transport.bus import CONNECT_TIMEOUT_MS, free_port

PROTOCOL = ROOT / "docs" / "PROTOCOL.md"
BARE = ROOT / "tests" / "bare_agent.py"

OPEN_WORLD = """
name = "open_leader"
description = "one leader, nothing in its way, its goal off to the left of its start heading"
duration_s = 40
seed = 1

[goal]
x_m = 3.0
y_m = 2.0

[[robots]]
id = "r0"
role = "leader"
x_m = 0.0
y_m = 0.0
theta_deg = -30.0
"""
"""leader_alone's posts stand on its straight line to the goal, which the bare agent's law (no avoidance)
would drive into: this world has none."""


def _module(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          check=False)


def _text() -> str:
    return PROTOCOL.read_text(encoding="utf-8")


def test_committed_protocol_is_what_the_generator_writes(tmp_path: Path) -> None:
    ok = _module("schemas.protocol_doc", "--check")
    assert ok.returncode == 0, ok.stdout + " (run: python -m schemas.protocol_doc, then commit docs/PROTOCOL.md)"
    assert "up to date" in ok.stdout
    out = tmp_path / "PROTOCOL.md"
    assert _module("schemas.protocol_doc", "-o", str(out)).returncode == 0
    assert out.read_text(encoding="utf-8") == _text()
    out.write_text(out.read_text(encoding="utf-8").replace("`tick = k`", "`tick = k + 1`", 1), encoding="utf-8")
    stale = _module("schemas.protocol_doc", "--check", "-o", str(out))
    assert stale.returncode == 3 and "out of date" in stale.stdout


def test_every_key_function_and_message_struct_is_in_it() -> None:
    text = _text()
    assert doc.unexplained() == []
    fns = doc.key_functions()
    assert set(fns) >= {"cmd_key", "inputs_key", "alive_key", "config_key", "type_for_key"}
    for name in fns:
        assert f"`{name}`" in text, name
        if name in doc.ROLES:
            assert f"| `{name}` | `{doc.pattern(name)}` |" in text, name
    for rel, typ in keys.KEY_TYPES.items():  # every key's type, in the key table and its message's section
        assert f"`<ns>/{rel}`" in text and f"### {typ.__name__}\n" in text, rel
    structs = [n for n, o in vars(messages).items() if isinstance(o, type) and issubclass(o, msgspec.Struct)
               and o.__module__ == messages.__name__]
    assert {"Slot", "Point", "SquadFormation"} <= set(structs)
    for name in structs:
        assert f"`{name}`" in text or f"### {name}\n" in text, name


def _schema_blocks(text: str) -> dict[str, dict]:
    """Each '### Name' section's first fenced JSON block, parsed."""
    return {m[1]: json.loads(m[2]) for m in re.finditer(r"^### (\w+)\n.*?^```json\n(.*?)^```$", text, re.M | re.S)}


def test_each_schema_is_the_one_logs_record() -> None:
    from replay.mcapio import type_schema

    blocks = _schema_blocks(_text())
    for typ in MESSAGE_TYPES:
        name, data = type_schema(typ)
        assert blocks[typ.__name__] == json.loads(data), typ.__name__
        assert f"recorded as schema `{name}`" in _text()
    assert "AgentConfig" in blocks and blocks["AgentConfig"]["title"] == "AgentConfig"


def test_the_rules_agree_with_the_code() -> None:
    from agents.core import GAP_FRAMES, WINDOW_TICKS
    from nodes.agent import WORLD_CHECK_S, run_agent
    from nodes.world import WorldOptions
    from world.barrier import STALE_S, admit
    from world.frames import SENSE_MARGIN_M

    for what, key_robot, body_robot, tick, verdict in doc.ADMISSION:
        cmd = Command(tick=tick, t_ns=0, robot_id=body_robot, v_mps=0.1, w_radps=0.0)
        assert admit(key_robot, cmd, doc.ADMISSION_ROBOTS, doc.ADMISSION_TICK, 0) == verdict, what
    assert {v for *_, v in doc.ADMISSION} == set(doc.VERDICTS)
    assert doc.STALE_S == STALE_S
    assert WorldOptions().startup_timeout_s == doc.STARTUP_TIMEOUT_S
    assert inspect.signature(run_agent).parameters["config_timeout_s"].default == doc.CONFIG_TIMEOUT_S
    text = _text()
    assert f"at most {WINDOW_TICKS} ticks ahead" in text
    assert GAP_FRAMES == 3 and "once three of them are there" in text
    assert f"`sonar.max_range_m` + {SENSE_MARGIN_M:g} m" in text
    assert round(1 / WORLD_CHECK_S) == 5 and "about 5\ntimes a second" in text
    assert CONNECT_TIMEOUT_MS == 2000 and "clients wait 2 s" in text


def test_a_tick_group_is_published_in_the_documented_order() -> None:
    from world.run import WorldRun

    scn = decode_scenario((ROOT / "scenarios" / "two_robot_line.toml").read_text(), "two_robot_line")
    run = WorldRun(scn, 0, keys.DEFAULT_NS)
    for _ in range(3):
        group = run.tick_group().messages
        names = [type(m).__name__ for _, m in group]
        assert names == sorted(names, key=doc.tick_rank), names
        assert names[-1] == "Tick" and all(m.tick == run.tick for _, m in group)
        frames = [m for _, m in group if type(m).__name__ == "AgentInputs"]
        assert [f.robot_id for f in frames] == list(run.robot_ids)
        if run.tick == 0:  # the formation comes with tick 0, and the frames name it
            assert names[0] == "WorldMap"
            formation = next(m for _, m in group if isinstance(m, Formation))
            assert all(f.formation_tick == formation.tick == 0 for f in frames)
        run.advance({})
    end = run.end_event()[1]
    assert end.kind == "end" and json.loads(end.detail)["ticks"] == run.tick + 1  # the summary
    open_run = WorldRun(decode_scenario(OPEN_WORLD, "open"), 0, keys.DEFAULT_NS)
    assert '"min_clearance_m": Infinity' in open_run.end_event()[1].detail  # as the doc warns


def test_the_decoding_table_is_what_the_decoder_does() -> None:
    text = _text()
    for _what, payload in doc.DECODING:
        assert f"`{payload}`" in text
    verdicts = ["accepted" in doc._decoded(p) for _, p in doc.DECODING]
    assert verdicts == [True] * 5 + [False] * 6  # order, spacing, int-for-float, no tag, extra field: fine
    sent = json.dumps({"type": "cmd", "tick": 3, "t_ns": 300000000, "robot_id": "r0", "v_mps": 1e-05, "w_radps": 0.1})
    got = decode_as(sent.encode(), Command)  # Python's json spelling of a float is the same double
    assert got.v_mps == 1e-05 and encode(got) == b'{"type":"cmd","tick":3,"t_ns":300000000,"robot_id":"r0",' \
        b'"v_mps":0.00001,"w_radps":0.1}'


def test_the_bare_agent_imports_nothing_of_the_project() -> None:
    source = BARE.read_text(encoding="utf-8")
    assert len(source.splitlines()) <= 70
    mods = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0
            mods.add((node.module or "").split(".")[0])
    assert "zenoh" in mods
    assert all(m == "zenoh" or m in sys.stdlib_module_names for m in mods), mods


def test_the_bare_agent_drives_a_lockstep_run_to_its_goal(tmp_path: Path) -> None:
    scenario = tmp_path / "open_leader.toml"
    scenario.write_text(OPEN_WORLD, encoding="utf-8")
    assert decode_scenario(OPEN_WORLD, "open").obstacles == Obstacles()
    ep, summary = f"tcp/127.0.0.1:{free_port()}", tmp_path / "world.json"
    world = popen_fleet("world", str(scenario), "--clock", "lockstep", "--listen", ep, "--summary", str(summary),
                        "--startup-timeout", "60")
    agent = None
    try:
        wait_listening(ep)
        # -I: no PYTHONPATH, no script directory on sys.path; run from elsewhere than the project
        agent = subprocess.Popen([sys.executable, "-I", str(BARE), ep, "r0"], cwd=tmp_path, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        world.wait(timeout=120)
        agent_out, agent_err = agent.communicate(timeout=30)
    finally:
        for proc in (world, agent):
            if proc is not None and proc.poll() is None:
                proc.kill()
        _out, world_err = world.communicate(timeout=30)
    assert world.returncode == 0, world_err
    assert agent.returncode == 0, agent_err
    s = json.loads(summary.read_text(encoding="utf-8"))
    assert s["clock"] == "lockstep" and s["robots"] == ["r0"]
    assert s["success"] is True and s["end_reason"] == "goal" and s["goal_distance_m"] <= 0.1, s
    assert s["collisions"] == 0, s
    assert s["faults"] == 0 and s["bad_messages"] == 0 and s["stale_commands"] == 0, s  # no late or bad command
    assert agent_out.strip() == f"bare agent r0: answered {s['ticks']} ticks"  # every tick, the final one too
