"""A fleet across hosts: network namespaces for the router, the world, each robot's agent and the operator.

Every host is a network namespace joined to the base host (which runs ``fleet router``) by its own
link; the processes talk only over 10.77.x.y addresses inside these namespaces. The fleet runs
realtime across them and reaches its goal; a robot host's cable is pulled for 3 s (its robot is
held stopped, the others carry on, it rejoins); one robot's link goes through a relay that delays
(20 +- 5 ms) and drops packets (bursts); agents and worlds that die or vanish are noticed.
Figures are printed (``pytest -s``); assertions are on the world's own clock (ticks), not on wall time.
"""

from __future__ import annotations

import itertools
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, SCENARIOS
from tests.netns import Net

# realtime fleets of six processes or more across namespaces: beside the CPU-bound tests their 90 s run fell
# behind its 120 s budget, so they run after those, with the other quiet tests (which use little CPU)
pytestmark = pytest.mark.quiet

PORT = 7447
PROBE = ROOT / "tests" / "zprobe.py"
ZENOH = {
    # no discovery at all: every process is told its router's address
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    # a link silent for the lease is declared dead (keep-alives 4 per lease): a 3 s cut, with TCP's
    # retransmission back-off after it, must not end the session; a vanished host is noticed in <= 10 s
    "transport": {"link": {"tx": {"lease": 10000, "keep_alive": 4}}},
    # a lossy radio link can lose the first handshake: keep trying for 10 s, not fleet's 2 s loopback default
    "connect": {"timeout_ms": 10000},
}


@pytest.fixture
def net():
    n = Net()
    try:
        yield n
    finally:
        n.close()


class Fleet:
    """Router on the base host, world on ``sim``, recorder and a watcher on ``op``, an agent per robot host."""

    def __init__(self, net: Net, scn: Path, tmp: Path, relayed: dict[str, list[str]] | None = None) -> None:
        self.net, self.scn, self.tmp = net, scn, tmp
        self.cfg = tmp / "zenoh.json5"
        self.cfg.write_text(json.dumps(ZENOH))
        self.robots = [line.split('"')[1] for line in scn.read_text().splitlines() if line.startswith("id = ")]
        self.router_ip: dict[str, str] = {}
        for host in ("sim", "op", *self.robots):
            if relayed and host in relayed:
                self.router_ip[host] = net.add_relayed_host(host, *relayed[host])
            else:
                self.router_ip[host] = net.add_host(host)
        self.procs: dict[str, subprocess.Popen] = {}
        self.lines: list[dict] = []

    def ep(self, host: str) -> str:
        return f"tcp/{self.router_ip[host]}:{PORT}"

    def fleet(self, host: str, name: str, *args: str) -> subprocess.Popen:
        p = self.net.popen(host, [sys.executable, "-m", "fleet", *args, "--zenoh-config", str(self.cfg)],
                           log=self.tmp / f"{name}.log", cwd=ROOT)
        self.procs[name] = p
        return p

    def start(self, *world_args: str) -> None:
        router = self.net.popen("base", [sys.executable, "-m", "fleet", "router", "--listen", f"tcp/0.0.0.0:{PORT}",
                                         "--zenoh-config", str(self.cfg)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        assert "listening" in router.stdout.readline()  # type: ignore[union-attr]
        self.fleet("sim", "world", "world", str(self.scn), "--clock", "realtime", "--connect", self.ep("sim"),
                   "--mode", "peer", "--wait-for", "recorder", "--summary", str(self.tmp / "world.json"), *world_args)
        self.watcher = self.net.popen("op", [sys.executable, str(PROBE), self.ep("op"), "--watch", "--config",
                                             str(self.cfg)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        assert json.loads(self.watcher.stdout.readline())["connected"]  # type: ignore[union-attr]
        self.fleet("op", "recorder", "record", "--out", str(self.tmp / "run.mcap"), "--connect", self.ep("op"))
        for rid in self.robots:
            self.fleet(rid, rid, "agent", "--id", rid, "--connect", self.ep(rid))

    def wait_tick(self, tick: int) -> float:
        """Read the watcher until the world's tick ``tick``; returns when it arrived."""
        while True:
            line = self.watcher.stdout.readline()  # type: ignore[union-attr]
            assert line, f"the watcher ended before tick {tick}"
            self.lines.append(json.loads(line))
            if self.lines[-1]["kind"] == "tick" and self.lines[-1]["tick"] >= tick:
                return self.lines[-1]["t"]

    def finish(self, timeout_s: float = 120.0) -> dict:
        out, _ = self.watcher.communicate(timeout=timeout_s)
        self.lines += [json.loads(x) for x in out.splitlines() if x.strip()]
        assert self.procs["world"].wait(timeout=30) == 0, (self.tmp / "world.log").read_text()[-3000:]
        return json.loads((self.tmp / "world.json").read_text())

    def of(self, kind: str, robot: str = "", after: float = 0.0) -> list[dict]:
        return [x for x in self.lines if x["kind"] == kind and x["t"] >= after and (not robot or x["robot"] == robot)]

    def pull_cable(self, host: str, seconds: float = 3.0) -> tuple[float, float]:
        """Cut ``host``'s link for ``seconds``; returns (cut, reconnect) monotonic times."""
        t_cut = time.monotonic()
        self.net.set_link(host, up=False)
        time.sleep(seconds)
        self.net.set_link(host, up=True)
        return t_cut, time.monotonic()

    def world_tick_at(self, t: float) -> int:
        ticks = [x["tick"] for x in self.lines if x["kind"] == "tick" and x["t"] <= t]
        return ticks[-1] if ticks else -1


def test_a_fleet_across_hosts_reaches_its_goal_and_rides_out_a_pulled_cable(net: Net, tmp_path: Path) -> None:
    f = Fleet(net, SCENARIOS / "fig8_three.toml", tmp_path)
    f.start()
    f.wait_tick(60)
    t_cut, t_up = f.pull_cable("r1")
    f.wait_tick(f.world_tick_at(t_up) + 100)
    op = net.popen("op", [sys.executable, "-m", "fleet", "formation", "set", "line", "--connect", f.ep("op"),
                          "--zenoh-config", str(f.cfg)], cwd=ROOT, stdout=subprocess.PIPE,
                   stderr=subprocess.STDOUT, text=True)
    op_out, _ = op.communicate(timeout=30)
    s = f.finish()
    for name, p in f.procs.items():
        assert p.wait(timeout=30) == 0, (name, (tmp_path / f"{name}.log").read_text()[-2000:])
    assert op.returncode == 0, op_out  # the operator host steered the fleet through the router
    assert s["success"] and s["collisions"] == 0, s

    r1_cmds = f.of("cmd", "r1")
    before = [c for c in r1_cmds if c["t"] <= t_cut]
    last = before[-1]
    stale = [e for e in f.of("event", "r1", after=t_cut) if e["event"] == "agent-silent"]
    assert stale and stale[0]["t"] < t_up  # the world stopped r1 while its host was cut off
    hold_ticks = stale[0]["tick"] - last["tick"]
    assert hold_ticks <= 6  # on the world's clock: 0.5 s of silence (5 ticks), then stopped
    stopped = [p for p in f.of("pose", "r1", after=stale[0]["t"]) if p["v"] == 0.0 and p["t"] < t_up]
    assert stopped  # and it stood still before the cable came back
    for rid in ("r0", "r2"):  # the others carried on: a command every tick, and moving
        during = [c for c in f.of("cmd", rid, after=t_cut) if c["t"] <= t_up]
        assert len(during) >= 25, (rid, len(during))
        assert max(b["t"] - a["t"] for a, b in itertools.pairwise(during)) < 0.5
        poses = [p for p in f.of("pose", rid, after=t_cut) if p["t"] <= t_up]
        assert abs(poses[-1]["x"] - poses[0]["x"]) + abs(poses[-1]["y"] - poses[0]["y"]) > 0.3
    fresh = [c for c in f.of("cmd", "r1", after=t_up) if c["tick"] >= f.world_tick_at(c["t"]) - 1]
    moving = [p for p in f.of("pose", "r1", after=t_up) if p["v"] > 0.01]
    assert fresh and moving  # it rejoined
    figures = {
        "cut_s": round(t_up - t_cut, 3),
        "stop_ordered_after_cut_s": round(stale[0]["t"] - t_cut, 3),
        "hold_ticks_after_last_command": hold_ticks,
        "standing_still_after_cut_s": round(stopped[0]["t"] - t_cut, 3),
        "fresh_command_after_reconnect_s": round(fresh[0]["t"] - t_up, 3),
        "moving_after_reconnect_s": round(moving[0]["t"] - t_up, 3),
        "summary": {k: s.get(k) for k in ("success", "sim_s", "collisions", "formation_rms_m", "formation_rms_run_m",
                                          "final_slot_errors_m", "faults", "faults_by_kind", "bad_messages")},
    }
    print("\nhosts partition:", json.dumps(figures))


def test_a_robot_behind_a_delaying_lossy_link_keeps_formation(net: Net, tmp_path: Path) -> None:
    """r1's host reaches the router through a relay: 20 +- 5 ms each way, 1 % loss, and loss bursts of
    100-300 ms every 2 s on average. TCP retransmits; the world stops r1 if it stays silent 0.5 s."""
    relay = ["--delay-ms", "20", "--jitter-ms", "5", "--loss", "0.01", "--burst-every-s", "2", "--burst-ms",
             "100-300", "--seed", "7"]
    f = Fleet(net, SCENARIOS / "fig8_three.toml", tmp_path, relayed={"r1": relay})
    f.start()
    s = f.finish()
    for name, p in f.procs.items():  # every process ends by itself, the lossy one too
        assert p.wait(timeout=30) == 0, (name, (tmp_path / f"{name}.log").read_text()[-2000:])
    counts = net.relay_stats("r1")
    r1 = f.of("cmd", "r1")
    gaps = sorted((round(b["t"] - a["t"], 3) for a, b in itertools.pairwise(r1)), reverse=True)
    figures = {"relay": counts, "r1_cmd_gaps_longest_s": gaps[:5],
               "summary": {k: s.get(k) for k in ("success", "sim_s", "collisions", "min_clearance_m",
                                                 "formation_rms_m", "formation_rms_run_m", "final_slot_errors_m",
                                                 "faults", "faults_by_kind", "bad_messages")}}
    print("\nhosts degraded link:", json.dumps(figures))
    assert counts["bursts"] >= 5 and counts["dropped_burst"] + counts["dropped_random"] > 0  # the link was bad
    assert s["success"] and s["collisions"] == 0, s
    assert s["final_slot_errors_m"]["r1"] < 0.2


def _wait_exit(p: subprocess.Popen, timeout_s: float = 30.0) -> float:
    """When ``p`` exited (polled every 10 ms)."""
    deadline = time.monotonic() + timeout_s
    while p.poll() is None:
        assert time.monotonic() < deadline, "still running"
        time.sleep(0.01)
    return time.monotonic()


def _lost(f: Fleet, rid: str, after: float, timeout_tick: int) -> dict:
    """The world's agent-lost event for ``rid`` (read from the watcher)."""
    while True:
        got = [e for e in f.of("event", rid, after=after) if e["event"] == "agent-lost"]
        if got:
            return got[0]
        f.wait_tick(f.lines[-1].get("tick", 0) + 1 if f.lines else 0)
        assert f.lines[-1]["tick"] < timeout_tick, f"no agent-lost for {rid}"


def test_dead_and_vanished_agents_and_worlds_are_noticed(net: Net, tmp_path: Path) -> None:
    """Liveness across hosts: a killed process is noticed at once (its host's kernel closes the TCP
    connection); a host that vanishes only when the lease (10 s) runs out, checked every lease / keep_alive
    (2.5 s): within 12.5 s. Figures printed, not asserted (wall time)."""
    f = Fleet(net, SCENARIOS / "fig8_three.toml", tmp_path)
    f.start()
    f.wait_tick(30)
    t_kill = time.monotonic()
    f.procs["r2"].send_signal(signal.SIGKILL)
    killed_agent = _lost(f, "r2", t_kill, 200)
    t_cut = time.monotonic()
    net.set_link("r1", up=False)  # r1's host is gone for good
    vanished_agent = _lost(f, "r1", t_cut, 400)
    t_world = time.monotonic()
    f.procs["world"].send_signal(signal.SIGKILL)
    r0_exit = _wait_exit(f.procs["r0"])
    figures = {"agent_killed_noticed_by_world_s": round(killed_agent["t"] - t_kill, 3),
               "agent_host_vanished_noticed_by_world_s": round(vanished_agent["t"] - t_cut, 3),
               "world_killed_agent_stopped_s": round(r0_exit - t_world, 3),
               "lease_s": ZENOH["transport"]["link"]["tx"]["lease"] / 1000}
    assert f.procs["r0"].returncode == 0  # the agent stopped by itself: the world's token went away
    assert killed_agent["tick"] < vanished_agent["tick"]  # noticed in that order, each by the world itself
    # a vanished world host: the agents left see its token expire with the lease
    net2 = Net()
    try:
        (tmp_path / "b").mkdir()
        g = Fleet(net2, SCENARIOS / "two_robot_line.toml", tmp_path / "b")
        g.start()
        g.wait_tick(20)
        t_gone = time.monotonic()
        net2.set_link("sim", up=False)
        exits = [_wait_exit(g.procs[r], 30.0) for r in g.robots]
        figures["world_host_vanished_agents_stopped_s"] = round(max(exits) - t_gone, 3)
        assert all(g.procs[r].returncode == 0 for r in g.robots)
    finally:
        net2.close()
    print("\nhosts liveness:", json.dumps(figures))


def _only_robot(text: str, rid: str) -> str:
    """The scenario with robot ``rid`` alone (as its leader): what that robot's own pioneer-sim simulates."""
    head, *blocks = text.split("[[robots]]")
    mine = next(b for b in blocks if f'id = "{rid}"' in b)
    return head + "[[robots]]" + re.sub(r'role = "\w+"', 'role = "leader"', mine)


def test_a_bridge_per_robot_host_rides_out_a_pulled_cable(net: Net, tmp_path: Path) -> None:
    """Each robot host runs its robot (``fleet pioneer-sim`` on that host's own loopback), its
    ``fleet bridge`` and its agent; the world (``--backend bridges``) is on ``sim``. r1's cable is
    pulled for 3 s: its bridge hears no tick and holds r1; the world hears no reading from it, fills
    in r1's last pose for the others and holds r1 (link-lost) within 0.5 s; r0 carries on; r1 rejoins."""
    scn = SCENARIOS / "two_robot_line.toml"
    f = Fleet(net, scn, tmp_path)
    for rid in f.robots:
        (tmp_path / f"{rid}.toml").write_text(_only_robot(scn.read_text(), rid))
        net.popen(rid, [sys.executable, "-m", "fleet", "pioneer-sim", str(tmp_path / f"{rid}.toml"), "--port", "8101",
                        "--duration", "150"], log=tmp_path / f"pioneer-sim-{rid}.log", cwd=ROOT)
    f.start("--backend", "bridges")
    for rid in f.robots:
        f.fleet(rid, f"bridge-{rid}", "bridge", str(scn), "--robot", f"{rid}=tcp://127.0.0.1:8101",
                "--connect", f.ep(rid))
    f.wait_tick(60)
    t_cut, t_up = f.pull_cable("r1")
    s = f.finish()
    for name, p in f.procs.items():
        assert p.wait(timeout=30) == 0, (name, (tmp_path / f"{name}.log").read_text()[-2000:])
    assert s["backend"] == "bridges" and s["success"] and s["collisions"] == 0, s
    lost = [e for e in f.of("event", "r1", after=t_cut) if e["event"] == "link-lost"]
    back = [e for e in f.of("event", "r1", after=t_cut) if e["event"] == "link-up"]
    assert lost and lost[0]["t"] < t_up and back and back[0]["t"] >= t_up, f.of("event", "r1")
    tick_cut = f.world_tick_at(t_cut)
    assert lost[0]["tick"] - tick_cut <= 7  # 5 silent ticks (0.5 s), then held
    held = [p for p in f.of("pose", "r1", after=lost[0]["t"]) if p["tick"] >= lost[0]["tick"] and p["t"] < t_up]
    assert held and all(p["v"] == 0.0 for p in held), [(p["tick"], p["v"]) for p in held]  # the world holds it
    bridge = json.loads((tmp_path / "bridge-r1.log").read_text().splitlines()[-1])
    assert bridge["tick_holds"] >= 1 and bridge["link"]["sessions"] == 1  # r1's bridge stopped r1 itself
    during = [c for c in f.of("cmd", "r0", after=t_cut) if c["t"] <= t_up]
    assert len(during) >= 25 and max(b["t"] - a["t"] for a, b in itertools.pairwise(during)) < 0.5  # r0 went on
    moving = [p for p in f.of("pose", "r1", after=back[0]["t"]) if p["v"] > 0.01]
    assert moving  # it rejoined
    figures = {"cut_s": round(t_up - t_cut, 3), "held_after_cut_s": round(lost[0]["t"] - t_cut, 3),
               "held_after_cut_ticks": lost[0]["tick"] - tick_cut, "rejoined_after_reconnect_s":
               round(back[0]["t"] - t_up, 3), "moving_after_reconnect_s": round(moving[0]["t"] - t_up, 3),
               "bridge_r1": {k: bridge[k] for k in ("ticks", "published", "commands", "tick_holds")},
               "summary": {k: s.get(k) for k in ("sim_s", "formation_rms_m", "final_slot_errors_m", "faults",
                                                 "faults_by_kind", "links")}}
    print("\nhosts bridges:", json.dumps(figures))
