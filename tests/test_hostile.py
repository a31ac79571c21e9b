"""Faults and hostile input: forged and far-off messages, a killed world, a killed recorder.

Real processes on loopback; forgeries come from this test's own zenoh session, as any process
that reaches the endpoint could send them.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import zenoh

from agents.core import WINDOW_TICKS, TickAssembler
from replay.mcapio import read_log
from schemas import keys
from schemas.codec import decode_as, encode
from schemas.keys import DEFAULT_NS as NS
from schemas.messages import AgentInputs, Command, Event, Formation, Pose, SonarScan, Tick
from tests.conftest import (
    ROOT,
    SCENARIOS,
    agent_pids,
    channels,
    fleet_up,
    popen_fleet,
    run_fleet,
    wait_listening,
    wait_until,
)
from tests.test_secure import _probe, _result
from transport.bus import BusOptions, free_port, make_config

LINE = SCENARIOS / "two_robot_line.toml"


def _pose(rid: str, tick: int, x: float = 0.0) -> Pose:
    return Pose(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, x_m=x, y_m=0.0, theta_rad=0.0,
                v_mps=0.0, w_radps=0.0, stalled=False)


def _sonar(rid: str, tick: int) -> SonarScan:
    return SonarScan(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, ranges_m=(5.0,) * 16, max_range_m=5.0)


def _tick(tick: int, final: bool = False) -> Tick:
    return Tick(tick=tick, t_ns=tick * 100_000_000, dt_s=0.1, robots=("r0", "r1"), formation_tick=-1, final=final)


def _frame(rid: str, tick: int, x: float = 0.0) -> AgentInputs:
    return AgentInputs(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, dt_s=0.1, poses=(_pose("r0", tick, x),),
                       sonar=_sonar(rid, tick))


def test_a_forged_tick_stream_cannot_grow_an_agent_or_raise() -> None:
    asm = TickAssembler("r1", ("r0", "r1"))
    for t in range(2):
        for msg in (_pose("r0", t), _pose("r1", t), _sonar("r1", t), _tick(t)):
            asm.add(msg)
    assert asm.done == 1
    for k in range(50_000):  # 300k forged poses in the issue; distinct far ticks, and ones already answered
        asm.add(_pose("r0", 10**12 + k))
        asm.add(_tick(10**9 + k, final=True))
        asm.add(_pose("r1", k % 2))
        asm.add(Formation(tick=10**12 + k, t_ns=0, name="line", leader_id="r0", slots=()))
        asm.add(_pose("r9", 2))  # a robot the run does not have
    assert len(asm.poses) + len(asm.ticks) + len(asm.sonars) <= 3 * WINDOW_TICKS
    assert len(asm.formations) <= WINDOW_TICKS
    assert asm.dropped >= 150_000
    done = [asm.add(m) for m in (_pose("r0", 2), _pose("r1", 2), _sonar("r1", 2), _tick(2))]
    assert [inp.tick for inp, _final in done[-1]] == [2]  # the real stream goes on undisturbed


def _far_goal(tmp_path: Path, duration_s: int) -> Path:
    text = LINE.read_text().replace("x_m = 8.0", "x_m = 500.0", 1)
    text = text.replace("duration_s = 60", f"duration_s = {duration_s}")
    scn = tmp_path / "far.toml"
    scn.write_text(text)
    return scn


def _forge(session: zenoh.Session, tick0: int) -> int:
    """Every forgery of the issue, a forged end event included; returns how many messages were sent."""
    session.put(keys.event_key(NS), encode(Event(tick=tick0, t_ns=tick0 * 100_000_000, kind="end", detail="{}")))
    n = 1
    for k in range(40):
        fake = [
            (keys.cmd_key(NS, "r1"), Command(tick=tick0 + k, t_ns=0, robot_id="r0", v_mps=-0.7, w_radps=0.0)),
            (keys.cmd_key(NS, "r1"), Command(tick=10**12, t_ns=0, robot_id="r1", v_mps=0.5, w_radps=1.0)),
            (keys.tick_key(NS), _tick(9, final=True)),
            (keys.pose_key(NS, "r1"), _pose("r0", tick0 + k, x=50.0)),
            (keys.pose_key(NS, "r0"), _pose("r0", 10**12 + k, x=99.0)),
            (keys.inputs_key(NS, "r1"), _frame("r0", tick0 + k, x=50.0)),  # another robot's frame on r1's key
            (keys.inputs_key(NS, "r1"), _frame("r1", 10**12 + k, x=99.0)),  # far off
        ]
        for key, msg in fake:
            session.put(key, encode(msg))
            n += 1
        time.sleep(0.01)
    return n


def _poses(log: Path) -> list[bytes]:
    """The world's poses in a log (the forged ones are recorded too, as evidence: left out here)."""
    out = []
    for m in read_log(log):
        if m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            if p.robot_id == keys.robot_of(m.topic) and p.tick < 10**9:
                out.append(m.data)
    return out


def test_forged_messages_move_no_robot_and_stop_no_process(tmp_path: Path) -> None:
    # 1,000 ticks: at 400-550 lockstep ticks a second a run of 400 left less than a second after tick 30, about
    # what the forgery takes; the forger must be done well before the run ends
    scn = _far_goal(tmp_path, 100)
    clean = run_fleet("up", str(scn), "--out", str(tmp_path / "clean"), "--no-plot", "--open")
    assert clean.returncode == 3, clean.stderr  # the goal is out of reach: a failed run, by design
    port = free_port()
    out = tmp_path / "forged"
    up = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--no-plot",
                           "--listen", f"tcp/127.0.0.1:{port}", "--open"], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    wait_listening(f"tcp/127.0.0.1:{port}")
    with zenoh.open(make_config(BusOptions(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))) as session:
        ticks = session.declare_subscriber(keys.tick_key(NS))
        tick0 = next(t for t in (decode_as(s.payload.to_bytes(), Tick).tick for s in ticks) if t >= 30)
        ticks.undeclare()
        sent = _forge(session, tick0)  # mid-run
    _stdout, err = up.communicate(timeout=180)
    assert up.returncode == 3, err
    s = json.loads((out / "summary.json").read_text())
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]  # nobody crashed or stopped early
    assert s["ticks"] == 1001 and s["end_reason"] == "duration"
    assert s["bad_messages"] >= 80  # the world dropped and counted the mislabelled and far-off commands
    # No robot moved on a command that was not its own agent's: the poses are the clean run's, byte for byte.
    assert _poses(out / "run.mcap") == _poses(tmp_path / "clean" / "run.mcap")
    agent_log = (out / "logs" / "r1.log").read_text()
    assert "out-of-window" in agent_log and "mislabelled" in agent_log
    assert sent == 281
    # The forged end event did not stop the recording: the log runs to the world's own end.
    ends = [decode_as(m.data, Event) for m in read_log(out / "run.mcap") if m.topic == keys.event_key(NS)]
    assert [e.tick for e in ends if e.kind == "end"] == [tick0, 1000]
    ticks = {decode_as(m.data, Tick).tick for m in read_log(out / "run.mcap") if m.topic == keys.tick_key(NS)}
    assert set(range(1001)) <= ticks  # every tick of the run (the forged ones are kept as evidence too)


def test_realtime_watchdog_cannot_be_fooled_by_a_far_future_command(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    world = popen_fleet("world", str(_far_goal(tmp_path, 14)), "--listen", ep, "--clock", "realtime",
                   "--summary", str(tmp_path / "w.json"))
    wait_listening(ep)
    agents = {r: popen_fleet("agent", "--id", r, "--connect", ep) for r in ("r0", "r1")}
    poses: list[Pose] = []
    try:
        with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
            sub = session.declare_subscriber(keys.pose_key(NS, "r1"),
                                             lambda s: poses.append(decode_as(s.payload.to_bytes(), Pose)))
            _wait_commanding(ep, ("r0", "r1"))
            agents["r1"].send_signal(signal.SIGKILL)
            killed_at = len(poses)
            wait_until(lambda: len(poses) > killed_at + 5 and poses[-1].v_mps == 0.0 and poses[-1].w_radps == 0.0,
                       10.0, "r1 was never held stopped after its agent died")
            session.put(keys.cmd_key(NS, "r1"), encode(Command(tick=10**12, t_ns=0, robot_id="r1", v_mps=0.5,
                                                              w_radps=1.0)))
            n_before = len(poses)
            time.sleep(2.0)  # the window in which a fooled watchdog would move r1: an absence is what is tested
            sub.undeclare()
        world.wait(timeout=60)
    finally:
        for p in (world, *agents.values()):
            if p.poll() is None:
                p.kill()
            p.communicate()
    after = poses[n_before - 1:]
    assert len(after) >= 10
    moved = max(abs(p.x_m - after[0].x_m) + abs(p.y_m - after[0].y_m) for p in after)
    assert moved < 1e-6, f"r1 moved {moved} m on a forged command"
    s = json.loads((tmp_path / "w.json").read_text())
    assert s["bad_messages"] >= 1 and s["faults_by_kind"].get("agent-lost") == 1


def _wait_commanding(ep: str, robots: tuple[str, ...], timeout_s: float = 60.0) -> None:
    """Return once every robot in ``robots`` has sent a command on the bus at ``ep``."""
    with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
        subs = {r: session.declare_subscriber(keys.cmd_key(NS, r)) for r in robots}
        waiting = set(robots)

        def all_heard() -> bool:
            waiting.difference_update({r for r in waiting if subs[r].try_recv() is not None})
            return not waiting

        wait_until(all_heard, timeout_s, lambda: f"no command from {sorted(waiting)}")
        for sub in subs.values():
            sub.undeclare()


def test_agents_stop_when_the_world_is_killed(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    world = popen_fleet("world", str(_far_goal(tmp_path, 60)), "--listen", ep, "--clock", "realtime",
                   "--summary", str(tmp_path / "w.json"))
    wait_listening(ep)
    agents = [popen_fleet("agent", "--id", r, "--connect", ep) for r in ("r0", "r1")]
    try:
        _wait_commanding(ep, ("r0", "r1"))  # both agents up and driving (under load they take seconds to start)
        world.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        for a in agents:
            a.wait(timeout=20)
        stopped_s = time.monotonic() - t0
    finally:
        for p in (world, *agents):
            if p.poll() is None:
                p.kill()
            p.communicate()
    assert all(a.returncode == 0 for a in agents)
    assert stopped_s < 3.0


def test_a_killed_recorder_does_not_abort_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    up = popen_fleet("up", str(SCENARIOS / "diamond.toml"), "--out", str(out), "--no-plot", "--clock", "realtime",
                "--duration", "8")
    log = out / "run.mcap"
    deadline = time.monotonic() + 60
    while not (log.exists() and log.stat().st_size > 20_000):  # flushed chunks of the run on disk
        assert time.monotonic() < deadline and up.poll() is None, "the recorder never wrote"
        time.sleep(0.05)
    rec = subprocess.run(["pgrep", "-f", f"record --out {out / 'run.mcap'}"], capture_output=True, text=True,
                         check=False)
    pids = [int(p) for p in rec.stdout.split()]
    assert pids, "no recorder process found"
    for pid in pids:
        subprocess.run(["kill", "-9", str(pid)], check=False)
    _stdout, err = up.communicate(timeout=120)
    assert up.returncode == 3, err  # 8 s is too short for the goal: the run itself ran to its end
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "duration" and s["ticks"] == 81
    assert s["recording"]["complete"] is False and s["recording"]["recovered_messages"] > 100
    assert "recorder was killed by SIGKILL" in err and "the log will be recovered" in err
    valid = run_fleet("replay", "validate", str(out / "run.mcap"))
    assert valid.returncode == 0, valid.stdout + valid.stderr


FLOOD_CONNECTIONS = 20


def _junk_connections(address: str, n: int) -> None:
    """``n`` connections to ``address`` (HOST:PORT), one after another, each sending bytes that are not TLS and
    waiting until the listener hangs up (zenoh took it and turned it away)."""
    host, port = address.rsplit(":", 1)
    for _ in range(n):
        with socket.create_connection((host, int(port)), timeout=10.0) as junk:
            junk.sendall(b"\x00not tls\r\n" * 8)
            while junk.recv(4096):
                pass


def test_the_default_fleet_up_lets_no_outsider_in(tmp_path: Path) -> None:
    """fleet up with no security flag makes credentials for the run alone: a forger without them, over TLS or
    plain TCP, cannot join; the run's messages are byte-identical to those of a run nobody tried to forge, and
    the credentials are gone once it ends."""
    scn = _far_goal(tmp_path, 300)  # 3,000 ticks: 5-12 s of lockstep here, longer than the forgers' tries
    fleet_up(str(scn), tmp_path / "clean", "--no-plot")
    out = tmp_path / "forged"
    up = popen_fleet("up", str(scn), "--out", str(out), "--no-plot")
    try:
        run = wait_until(lambda: (out / "run.json").exists() and json.loads((out / "run.json").read_text()), 60.0,
                         "fleet up did not start")
        ep = run["endpoint"]
        assert ep.startswith("tls/127.0.0.1:")
        # on disk: the CA's certificate and the operator's files only; every process's own credentials were
        # handed to it in memory (tests/test_credential_isolation.py), the CA's key was never written
        assert sorted(p.name for p in Path(run["secure"]).iterdir()) == ["ca.pem", "operator.json5", "operator.key",
                                                                         "operator.pem"]
        wait_listening("tcp/" + ep.removeprefix("tls/"))
        probes = {"tls": _probe(ep, "", "--forge", "r1", "--seconds", "3"),
                  "tcp": _probe("tcp/" + ep.removeprefix("tls/"), "", "--forge", "r1", "--seconds", "3")}
        with ThreadPoolExecutor(1) as pool:  # meanwhile, a flood of connections that are not TLS at all
            flood = pool.submit(_junk_connections, ep.removeprefix("tls/"), FLOOD_CONNECTIONS)
            results = {name: _result(p) for name, p in probes.items()}
            flood.result()
        assert up.poll() is None, "the run ended before the forgers tried"
        up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
        up.communicate()  # reaped and its pipes closed, also when it ended early
    for name, r in results.items():
        assert not r["connected"] and "cannot reach" in r["error"], (name, r)
    forged, clean = channels(out / "run.mcap"), channels(tmp_path / "clean" / "run.mcap")
    fleet = sorted(t for t in clean if t.startswith(f"{NS}/"))
    assert fleet and all(forged[t] == clean[t] for t in fleet)  # poses, commands, events: the same bytes
    s = json.loads((out / "summary.json").read_text())
    assert s["security"] == "per-run" and not (out / "credentials").exists()
    # zenoh turned them away in the TLS handshake, below the fleet's code: the world's log tells, and the run counts
    # them (each forger tried at least once); the fleet's own links were accepted, as in the run nobody forged
    clean_summary = json.loads((tmp_path / "clean" / "summary.json").read_text())
    assert clean_summary["connections"]["refused"] == 0 and clean_summary["connections"]["accepted"] >= 3
    assert s["connections"]["refused"] >= len(probes) + FLOOD_CONNECTIONS, s["connections"]
    assert s["connections"]["accepted"] == clean_summary["connections"]["accepted"], s["connections"]
    lines = [ln for ln in (out / "logs" / "world.log").read_text().splitlines() if "zenoh refused" in ln]
    # the first three in full, then one line a second with how many were not written
    assert 3 <= len(lines) <= 3 + s["wall_s"] + 2 and len(lines) < s["connections"]["refused"], lines
    assert any("more refused connections not written" in ln for ln in lines), lines


def _open_run(scn: Path, out: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    up = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(scn), "--out", str(out), "--no-plot",
                           "--listen", f"tcp/127.0.0.1:{port}", "--open"], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    wait_listening(f"tcp/127.0.0.1:{port}")
    return up, f"tcp/127.0.0.1:{port}"


def _events(log: Path) -> list[Event]:
    return [decode_as(m.data, Event) for m in read_log(log) if m.topic == keys.event_key(NS)]


def test_a_burst_of_forged_frames_cannot_silence_an_agent(tmp_path: Path) -> None:
    """The red-team's burst on an open fleet: 1,279 frames for r1's ticks t+1 ... t+1279, published at once
    after the world's frame of tick t. r1's agent answers them (the world drops those commands, for ticks
    ahead of its own), then the world's next frame differs from the one it answered: it answers again, and
    every tick of the run has r1's command; no late command, no silence."""
    out = tmp_path / "burst"
    up, ep = _open_run(_far_goal(tmp_path, 40), out)
    with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
        frames = session.declare_subscriber(keys.inputs_key(NS, "r1"))
        real = next(f for f in (decode_as(s.payload.to_bytes(), AgentInputs) for s in frames) if f.tick >= 30)
        frames.undeclare()
        for k in range(1, 1280):
            t = real.tick + k
            fake = AgentInputs(tick=t, t_ns=real.t_ns + k * 100_000_000, robot_id="r1", dt_s=real.dt_s,
                               poses=tuple(_pose(p.robot_id, t, x=p.x_m + 5.0) for p in real.poses),
                               sonar=_sonar("r1", t), formation_tick=real.formation_tick)
            session.put(keys.inputs_key(NS, "r1"), encode(fake))
    _stdout, err = up.communicate(timeout=240)
    assert up.returncode == 3, err  # the goal is out of reach by design: the run ends on its duration
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "duration" and s["ticks"] == 401
    kinds = [e.kind for e in _events(out / "run.mcap")]
    assert "late-command" not in kinds and "agent-silent" not in kinds, kinds
    cmds = {decode_as(m.data, Command).tick for m in read_log(out / "run.mcap") if m.topic == keys.cmd_key(NS, "r1")}
    assert set(range(401)) <= cmds  # r1 answered every tick of the world
    assert s["drops"]["agents"]["r1"]["answered_again"] >= 1, s["drops"]


def test_a_silent_agent_is_a_fault_and_its_robot_is_held(tmp_path: Path) -> None:
    """r1's agent stopped (SIGSTOP: its token stays, it answers nothing): on the first tick past the barrier's
    timeout the world raises agent-silent, once, and holds r1 at zero (a late command a tick); resumed
    (SIGCONT), it answers again and the run goes to its end."""
    scn = _far_goal(tmp_path, 40)
    scn.write_text(scn.read_text().replace('formation = "line"\n', 'formation = "line"\ntick_timeout_s = 0.3\n', 1))
    out = tmp_path / "silent"
    up, ep = _open_run(scn, out)
    with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
        ticks, events = session.declare_subscriber(keys.tick_key(NS)), session.declare_subscriber(keys.event_key(NS))
        def at_30() -> bool:
            while (sample := ticks.try_recv()) is not None:
                if decode_as(sample.payload.to_bytes(), Tick).tick >= 30:
                    return True
            return False
        wait_until(at_30, 60.0, "the run did not reach tick 30")
        pids = agent_pids(out, "r1")
        assert len(pids) == 1, f"agent processes of r1 on {ep}: {pids}"
        pid = pids[0]
        os.kill(pid, signal.SIGSTOP)
        seen: list[Event] = []

        def held_three() -> bool:  # agent-silent, then three ticks of r1 held at zero
            while (sample := events.try_recv()) is not None:
                seen.append(decode_as(sample.payload.to_bytes(), Event))
            return sum(e.kind == "late-command" and e.robot_id == "r1" for e in seen) >= 3
        try:
            wait_until(held_three, 30.0, lambda: f"r1 not held: {[e.kind for e in seen]}")
        finally:
            os.kill(pid, signal.SIGCONT)
        silent = next(e for e in seen if e.kind == "agent-silent")
        ticks.undeclare()
        events.undeclare()
    up.communicate(timeout=240)
    assert silent.robot_id == "r1" and silent.tick >= 30
    evs = [e for e in _events(out / "run.mcap") if e.robot_id == "r1"]
    assert [e.kind for e in evs].count("agent-silent") == 1  # said once, when the silence began
    held = [e.tick for e in evs if e.kind == "late-command"]
    assert held[0] == silent.tick and len(held) >= 3
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "duration" and s["faults_by_kind"]["agent-silent"] == 1, s
    cmds = {decode_as(m.data, Command).tick for m in read_log(out / "run.mcap") if m.topic == keys.cmd_key(NS, "r1")}
    assert max(cmds) == s["ticks"] - 1 and max(held) < max(cmds)  # it answered again, to the last tick


def test_a_forged_token_does_not_revive_a_dead_agent(tmp_path: Path) -> None:
    """The red-team's revival on an open fleet: r1's agent dies at tick 30; another session declares r1's agent
    token and sends r1 commands for every tick it sees. The token came back without the config query a
    restarted agent makes first, so the world does not take r1 back: r1 stays held where it stopped, the
    return is counted, and no agent-back is recorded."""
    out = tmp_path / "revive"
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    up = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(_far_goal(tmp_path, 40)), "--out", str(out),
                           "--no-plot", "--listen", ep, "--open", "--kill-agent", "r1@30"], cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_listening(ep)
    sent = 0
    with zenoh.open(make_config(BusOptions(mode="client", connect=(ep,)))) as session:
        events, ticks = session.declare_subscriber(keys.event_key(NS)), session.declare_subscriber(keys.tick_key(NS))
        wait_until(lambda: any(decode_as(e.payload.to_bytes(), Event).kind == "agent-lost"
                               for e in iter(events.try_recv, None)), 60.0, "r1's agent was not lost")
        token = session.liveliness().declare_token(keys.alive_key(NS, "agent", "r1"))
        while sent < 60 and (sample := ticks.recv()) is not None:
            t = decode_as(sample.payload.to_bytes(), Tick)
            session.put(keys.cmd_key(NS, "r1"), encode(Command(tick=t.tick, t_ns=t.t_ns, robot_id="r1", v_mps=0.5,
                                                              w_radps=1.0)))
            sent += 1
        token.undeclare()
        events.undeclare()
        ticks.undeclare()
    _stdout, err = up.communicate(timeout=240)
    assert up.returncode == 3, err
    s = json.loads((out / "summary.json").read_text())
    assert s["end_reason"] == "duration" and s["refused_returns"] == 1, s
    evs = _events(out / "run.mcap")
    lost = next(e.tick for e in evs if e.kind == "agent-lost" and e.robot_id == "r1")
    assert not [e for e in evs if e.kind == "agent-back"]
    poses = [decode_as(m.data, Pose) for m in read_log(out / "run.mcap") if m.topic == keys.pose_key(NS, "r1")]
    after = [p for p in poses if p.tick > lost + 15]  # stopped by then (decelerating from its last speed)
    assert len(after) > 100 and max(abs(p.x_m - after[0].x_m) + abs(p.y_m - after[0].y_m) for p in after) < 1e-9
