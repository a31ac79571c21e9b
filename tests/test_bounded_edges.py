"""Bounded edges: what a run may ask of the machine and the file system is checked before it starts."""

from __future__ import annotations

import json
import logging
import signal
from pathlib import Path

import pytest
import zenoh

from fleet.launch import AGENT_PSS_MB, check_capacity
from schemas import keys
from schemas.codec import encode
from schemas.errors import FleetError
from schemas.keys import DEFAULT_NS as NS
from schemas.messages import AgentInputs, Command, SonarScan
from tests.conftest import SCENARIOS, popen_fleet, run_fleet, wait_listening, wait_until
from tests.test_hostile import _wait_commanding
from transport.bus import MAX_MESSAGE_BYTES, BusOptions, free_port, make_config
from transport.ratelog import RateLimitedLog


def _grid_scenario(n: int) -> str:
    """A scenario of ``n`` robots on a 1 m grid, the leader first, in a line formation."""
    lines = ['name = "crowd"', 'formation = "line"', "", "[goal]", "x_m = 100.0", "y_m = 0.0", ""]
    side = int(n ** 0.5) + 1
    for i in range(n):
        lines += ["[[robots]]", f'id = "r{i}"', f'role = "{"leader" if i == 0 else "follower"}"',
                  f"x_m = {-(i // side)}.0", f"y_m = {i % side}.0", ""]
    return "\n".join(lines)


def test_capacity_is_the_memory_available() -> None:
    check_capacity(10, available_mb=10 * AGENT_PSS_MB / 0.8 + 1)
    with pytest.raises(FleetError, match=r"11 robots: .* room for 10\. Run fewer robots"):
        check_capacity(11, available_mb=10 * AGENT_PSS_MB / 0.8 + 1)


def test_fleet_up_refuses_more_robots_than_fit_before_it_makes_a_run_directory(tmp_path: Path) -> None:
    avail_kb = next(int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                    if line.startswith("MemAvailable:"))
    n = int(avail_kb / 1024 / AGENT_PSS_MB) + 10  # more than all of it
    scn = tmp_path / "crowd.toml"
    scn.write_text(_grid_scenario(n))
    out = tmp_path / "run"
    proc = run_fleet("up", str(scn), "--out", str(out), timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert f"{n} robots: fleet up starts one agent process per robot" in proc.stderr and "room for" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_excerpts_and_one_line_a_second_per_kind() -> None:
    now = [0.0]
    lines: list[str] = []

    class Sink(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    logger = logging.getLogger("test.ratelog")
    logger.addHandler(Sink())
    logger.propagate = False
    rl = RateLimitedLog(logger, 1.0, clock=lambda: now[0])
    for i in range(1000):
        now[0] = i * 0.01  # 100 a second for 10 s
        rl.warning("bad", "dropped #%d: %s", i, "x" * 1_000_000)
        rl.warning("other", "other %d", i)
    assert 18 <= len(lines) <= 22 and rl.written == len(lines) and rl.suppressed == 2000 - len(lines)
    assert max(len(line) for line in lines) < 400
    assert "(1000000 chars)" in lines[0] and "more like it in the last 1.0 s, not logged" in lines[2]


def _far(tmp_path: Path) -> Path:
    text = (SCENARIOS / "two_robot_line.toml").read_text().replace("x_m = 8.0", "x_m = 500.0", 1)
    scn = tmp_path / "far.toml"
    scn.write_text(text.replace("duration_s = 60", "duration_s = 600"))
    return scn


def test_a_flood_of_huge_forgeries_costs_a_few_log_lines(tmp_path: Path) -> None:
    """300 commands with a 1 MB robot id, 300 input frames likewise and 10,000 undecodable commands: each
    process's log grows by a line a second per kind, and every one of them is still counted. The huge ones
    are dropped as they arrive, before they wait in a queue (transport.bus.MAX_MESSAGE_BYTES)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    world = popen_fleet("world", str(_far(tmp_path)), "--listen", ep, "--clock", "realtime",
                        "--summary", str(tmp_path / "w.json"))
    wait_listening(ep)
    agents = {r: popen_fleet("agent", "--id", r, "--connect", ep) for r in ("r0", "r1")}
    huge = "r" * 1_000_000
    try:
        _wait_commanding(ep, ("r0", "r1"))
        with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
            block = zenoh.CongestionControl.BLOCK  # none lost on the way: each one must be counted
            for k in range(300):
                session.put(keys.cmd_key(NS, "r1"), encode(Command(tick=k, t_ns=0, robot_id=huge, v_mps=0.5,
                                                                  w_radps=0.0)), congestion_control=block)
                session.put(keys.inputs_key(NS, "r1"), encode(AgentInputs(
                    tick=k, t_ns=0, robot_id=huge, dt_s=0.1, poses=(), sonar=SonarScan(
                        tick=k, t_ns=0, robot_id=huge, ranges_m=(5.0,) * 16, max_range_m=5.0))),
                    congestion_control=block)
            for _ in range(10_000):
                session.put(keys.cmd_key(NS, "r0"), b"\x00not json", congestion_control=block)
            # the last forgery has been taken once the world counts them all: then stop it
            marker = {"seen": False}

            def heard(s: zenoh.Sample) -> None:
                marker["seen"] = True

            sub = session.declare_subscriber(keys.pose_key(NS, "r0"), heard)
            wait_until(lambda: marker["seen"], 30.0, "no pose after the flood")
            sub.undeclare()
        world.send_signal(signal.SIGINT)
        _, world_err = world.communicate(timeout=60)
    finally:
        for p in (world, *agents.values()):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        errs = {r: p.communicate(timeout=60)[1] for r, p in agents.items()}
    s = json.loads((tmp_path / "w.json").read_text())
    assert s["bad_messages"] >= 10_300, s["bad_messages"]
    assert len(world_err) < 100_000, f"world log grew by {len(world_err)} bytes"
    assert f"bytes, over the {MAX_MESSAGE_BYTES} a message may have" in world_err
    assert len(errs["r1"]) < 100_000, f"r1's log grew by {len(errs['r1'])} bytes"
    assert f"over the {MAX_MESSAGE_BYTES} a message may have" in errs["r1"] and "dropped 300 bad" in errs["r1"]
