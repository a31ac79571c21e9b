"""One bridge per robot, end to end on loopback: ``fleet pioneer-sim``, a ``fleet bridge`` per robot,
``fleet world --backend bridges``, the agents and the recorder, each its own process.

OS-picked ports on 127.0.0.1; every process ends by itself (the world by its goal or --duration,
the others when the world leaves; pioneer-sim by --duration). Realtime at 10 Hz: the goal run
takes ~26 s of wall time, the bridge-loss run 20 s. Figures are printed (``pytest -s``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from replay.mcapio import read_log
from schemas.codec import decode
from tests.conftest import ROOT, SCENARIOS, run_fleet, wait_listening
from transport.bus import free_port

pytestmark = pytest.mark.quiet  # realtime bridges: their hold and rejoin timing is checked

LINE = str(SCENARIOS / "two_robot_line.toml")
NS = "fleet/default"


def _popen(log: Path, *args: str) -> subprocess.Popen[str]:
    with log.open("w") as f:
        return subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                                text=True)


@pytest.fixture
def procs() -> Iterator[dict[str, subprocess.Popen[str]]]:
    """Processes started by a test; any still running at teardown are killed and reaped."""
    started: dict[str, subprocess.Popen[str]] = {}
    yield started
    for p in started.values():
        if p.poll() is None:
            p.kill()
        p.wait(timeout=30)


def _pioneer_sim(procs: dict, tmp: Path, duration_s: int, *extra: str) -> dict[str, str]:
    """``fleet pioneer-sim`` on free ports: robot id -> its tcp:// URL."""
    log = tmp / "pioneer-sim.log"
    procs["pioneer-sim"] = _popen(log, "pioneer-sim", LINE, "--port", "0", "--duration", str(duration_s), *extra)
    deadline = time.monotonic() + 60
    while "drive them" not in (text := log.read_text() if log.exists() else ""):
        assert procs["pioneer-sim"].poll() is None and time.monotonic() < deadline, text
        time.sleep(0.1)
    return {line.split()[1].rstrip(":"): line.split()[2] for line in text.splitlines() if line.startswith("  robot ")}


def _fleet(procs: dict, tmp: Path, urls: dict[str, str], *world_args: str) -> str:
    """World (bridges backend, waiting for the recorder), recorder, a bridge and an agent per robot."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs["world"] = _popen(tmp / "world.log", "world", LINE, "--backend", "bridges", "--listen", ep, "--wait-for",
                            "recorder", "--summary", str(tmp / "world.json"), *world_args)
    wait_listening(ep)
    procs["recorder"] = _popen(tmp / "recorder.log", "record", "--out", str(tmp / "run.mcap"), "--connect", ep)
    for rid, url in urls.items():
        procs[f"bridge-{rid}"] = _bridge(tmp, rid, url, ep)
        procs[f"agent-{rid}"] = _popen(tmp / f"agent-{rid}.log", "agent", "--id", rid, "--connect", ep)
    return ep


def _bridge(tmp: Path, rid: str, url: str, ep: str, name: str = "") -> subprocess.Popen[str]:
    return _popen(tmp / f"{name or 'bridge-' + rid}.log", "bridge", LINE, "--robot", f"{rid}={url}", "--connect", ep)


def _ended(procs: dict, tmp: Path) -> dict:
    assert procs["world"].wait(timeout=120) == 0, (tmp / "world.log").read_text()[-3000:]
    for name, p in procs.items():
        if name != "pioneer-sim":
            assert p.wait(timeout=30) == 0, (name, (tmp / f"{name}.log").read_text()[-2000:])
    return json.loads((tmp / "world.json").read_text())


def _log(tmp: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in read_log(tmp / "run.mcap"):
        if not m.topic.startswith(NS + "/"):
            continue  # the recorder's derived /viz channels
        out.setdefault(m.topic, []).append(decode(NS, m.topic, m.data))
    return out


def test_a_bridge_per_robot_reaches_the_goal_and_every_message_is_recorded(
        tmp_path: Path, procs: dict[str, subprocess.Popen[str]]) -> None:
    urls = _pioneer_sim(procs, tmp_path, 90)
    _fleet(procs, tmp_path, urls)
    s = _ended(procs, tmp_path)
    assert s["backend"] == "bridges" and s["clock"] == "realtime"
    assert s["success"] is True and s["end_reason"] == "goal" and s["collisions"] == 0, s
    # no bridge fault; on a loaded machine the world's own realtime rule may still see a late command
    # (an agent-silent event; commands too old to act on are counted in stale_commands), as in any
    # realtime run: that is not the bridges'
    assert set(s["faults_by_kind"]) <= {"agent-silent"} and s["formation_rms_m"] < 0.1, s
    bridges = {rid: json.loads((tmp_path / f"bridge-{rid}.log").read_text().splitlines()[-1]) for rid in urls}
    log = _log(tmp_path)
    ticks = [m.tick for m in log[f"{NS}/world/tick"]]
    assert ticks == list(range(s["ticks"]))
    for rid, b in bridges.items():
        assert b["link"]["sessions"] == 1 and b["link"]["sips"] > 200 and b["dropped"] == 0
        poses, scans = log[f"{NS}/robot/{rid}/pose"], log[f"{NS}/robot/{rid}/sonar"]
        link = s["links"][rid]  # each tick after the first: its bridge's reading, or (late) a fill
        assert link["readings"] + link["filled"] >= len(ticks) - 1 and link["bridge_losses"] == 0
        # a pose and a scan per tick from its bridge; a pose the bridge was late with is also the world's fill
        assert sorted({p.tick for p in poses}) == ticks and len(poses) == len(ticks) + link["filled"]
        assert [x.tick for x in scans] == ticks and b["published"] == len(ticks)
        assert {c.tick for c in log[f"{NS}/robot/{rid}/cmd"]} == set(ticks)  # and its agent answered every tick
    leader = log[f"{NS}/robot/r0/pose"]
    assert leader[-1].x_m - leader[0].x_m > 7.0  # pioneer-sim drove it there, over ARCOS, through its bridge
    print("\nbridges goal run:", json.dumps({k: s[k] for k in ("sim_s", "loop_wall_s", "formation_rms_m",
                                                                 "final_slot_errors_m", "goal_distance_m")}))


class Watch:
    """A zenoh client recording ticks, events and poses with their arrival time."""

    def __init__(self, ep: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        self.lines: list[tuple[float, str, object]] = []
        self._lock = threading.Lock()
        self.session = zenoh.open(conf)
        self.subs = [self.session.declare_subscriber(k, self._got) for k in (f"{NS}/world/tick", f"{NS}/event",
                                                                              f"{NS}/robot/*/pose")]

    def _got(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._lock:
            self.lines.append((time.monotonic(), key, decode(NS, key, sample.payload.to_bytes())))

    def tick(self) -> int:
        with self._lock:
            return max((m.tick for _, k, m in self.lines if k.endswith("/world/tick")), default=-1)

    def wait(self, pred, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            assert time.monotonic() < deadline, "timed out waiting"
            time.sleep(0.02)

    def events(self, kind: str, rid: str) -> list[tuple[float, object]]:
        with self._lock:
            return [(t, m) for t, k, m in self.lines if k.endswith("/event") and m.kind == kind and m.robot_id == rid]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def test_a_killed_bridge_holds_its_robot_the_others_go_on_and_it_rejoins(
        tmp_path: Path, procs: dict[str, subprocess.Popen[str]]) -> None:
    urls = _pioneer_sim(procs, tmp_path, 120)
    ep = _fleet(procs, tmp_path, urls, "--duration", "24")
    watch = Watch(ep)
    try:
        watch.wait(lambda: watch.tick() >= 50)
        procs["bridge-r1"].send_signal(signal.SIGKILL)
        t_kill, tick_kill = time.monotonic(), watch.tick()
        watch.wait(lambda: watch.events("link-lost", "r1"))
        t_lost, lost = watch.events("link-lost", "r1")[0]
        watch.wait(lambda: watch.tick() >= lost.tick + 30)  # 3 s without r1's bridge
        tick_restart = watch.tick()
        procs["bridge-r1-again"] = _bridge(tmp_path, "r1", urls["r1"], ep, "bridge-r1-again")
        watch.wait(lambda: watch.events("link-up", "r1"))
        _, back = watch.events("link-up", "r1")[0]
        s = _ended({k: v for k, v in procs.items() if k != "bridge-r1"}, tmp_path)
    finally:
        watch.close()
    assert procs["bridge-r1"].wait(timeout=10) == -signal.SIGKILL
    assert s["faults_by_kind"].get("link-lost") == 1 and s["links"]["r1"]["bridge_losses"] == 1, s
    assert s["lost"] == [] and s["end_reason"] == "duration" and s["collisions"] == 0, s
    log = _log(tmp_path)
    kinds = [(e.kind, e.robot_id) for e in log[f"{NS}/event"]]
    assert ("link-lost", "r1") in kinds and ("link-up", "r1") in kinds  # recorded
    r1 = {p.tick: p for p in log[f"{NS}/robot/r1/pose"]}
    held = [p for p in log[f"{NS}/robot/r1/pose"] if lost.tick < p.tick < back.tick]
    # the world's held pose while r1 had no bridge: one per tick (a restarted bridge publishes nothing
    # for a tick the world still held it in)
    assert [p.tick for p in held] == list(range(lost.tick + 1, back.tick))
    assert held and all(p.v_mps == 0.0 and p.x_m == held[0].x_m for p in held)
    before = r1[tick_kill - 1]  # the bridge's reading (of the kill's tick, it may not have sent one)
    assert before.v_mps > 0.1 and abs(held[0].x_m - before.x_m) < 0.3  # it was moving; held near where it was
    # The new bridge's first reading, anchored at pioneer-sim's true pose (SIMSTAT): the robot stood still.
    # Its lost session stopped it (MobileSim's rule; a real P3-DX: E-STOP, or its 2 s watchdog), after the
    # braking distance the world could not see (0.27-0.31 m at ~0.35 m/s, measured): the held pose is the last known.
    rejoined = r1[back.tick + 1]
    assert rejoined.v_mps == 0.0 and abs(rejoined.x_m - held[0].x_m) + abs(rejoined.y_m - held[0].y_m) < 0.5
    assert any(r1[t].v_mps > 0.05 for t in range(back.tick + 1, max(r1) + 1))  # and drives again
    r0 = {p.tick: p for p in log[f"{NS}/robot/r0/pose"]}
    assert r0[back.tick].x_m - r0[lost.tick].x_m > 0.3  # the leader carried on meanwhile
    assert set(range(s["ticks"])) <= set(r0) and set(range(s["ticks"])) <= set(r1)  # every tick complete
    figures = {"loss_noticed_s": round(t_lost - t_kill, 3), "loss_noticed_ticks": lost.tick - tick_kill,
               "held_ticks": back.tick - lost.tick, "restart_to_rejoin_ticks": back.tick - tick_restart,
               "rejoin_offset_m": round(abs(rejoined.x_m - held[0].x_m), 4)}
    print("\nbridge loss:", json.dumps(figures))


def test_a_bridge_whose_robot_link_drops_withdraws_its_token_and_comes_back(
        tmp_path: Path, procs: dict[str, subprocess.Popen[str]]) -> None:
    """pioneer-sim cuts r1's ARCOS connection 6 s into its session (a pulled serial cable): r1's bridge
    reports the lost link by withdrawing its token (the world: link-lost, r1 held), reconnects, and r1
    rejoins (link-up) and the run still reaches its goal."""
    urls = _pioneer_sim(procs, tmp_path, 120, "--drop-link", "r1=6")
    _fleet(procs, tmp_path, urls)
    s = _ended(procs, tmp_path)
    bridge = json.loads((tmp_path / "bridge-r1.log").read_text().splitlines()[-1])
    assert bridge["links_lost"] == 1 and bridge["link"]["sessions"] == 2 and bridge["link"]["reconnects"] == 1
    assert s["success"] and s["collisions"] == 0 and s["faults_by_kind"].get("link-lost") == 1, s
    assert s["links"]["r1"]["bridge_losses"] == 1 and s["links"]["r0"]["bridge_losses"] == 0, s
    events = [(e.kind, e.robot_id, e.tick) for e in _log(tmp_path)[f"{NS}/event"]]
    lost = [t for k, r, t in events if (k, r) == ("link-lost", "r1")]
    back = [t for k, r, t in events if (k, r) == ("link-up", "r1")]
    # back on a later tick, or within one presence poll: then both on one tick, link-lost first
    assert len(lost) == 1 and len(back) == 1 and lost[0] <= back[0], events
    assert events.index(("link-lost", "r1", lost[0])) < events.index(("link-up", "r1", back[0])), events
    print("\nbridge link drop:", json.dumps({"held_ticks": back[0] - lost[0], "sim_s": s["sim_s"],
                                             "formation_rms_m": s["formation_rms_m"]}))


def test_a_bridge_names_a_missing_serial_device_and_a_robot_the_scenario_lacks(tmp_path: Path) -> None:
    p = run_fleet("bridge", LINE, "--robot", "r1=serial:///dev/no-such-tty", "--connect", "tcp/127.0.0.1:1",
                  timeout=60)
    assert p.returncode == 1 and "no serial device /dev/no-such-tty" in p.stderr, p.stderr
    p = run_fleet("bridge", LINE, "--robot", "r7=tcp://127.0.0.1:9", timeout=60)
    assert p.returncode == 1 and "no robot 'r7' in scenario" in p.stderr, p.stderr
    p = run_fleet("world", LINE, "--backend", "bridges", "--clock", "lockstep", timeout=60)
    assert p.returncode == 1 and "realtime clock" in p.stderr, p.stderr
    p = run_fleet("up", LINE, "--backend", "bridges", "--out", str(tmp_path / "run"), timeout=60)
    assert p.returncode == 1 and "fleet up does not start bridges" in p.stderr, p.stderr
