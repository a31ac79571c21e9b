"""End to end over ARCOS: ``fleet pioneer-sim``, ``fleet world --backend arcos`` and agents, each its own process.

Everything is on 127.0.0.1 with OS-picked ports, and every process has a --duration, so nothing
outlives a test. The realtime clock runs at 10 Hz: the goal run takes ~26 s of wall time once;
the others are a few seconds each.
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
from mcap.reader import make_reader

from tests.conftest import ROOT, SCENARIOS, run_fleet, wait_listening, wait_until
from transport.bus import free_port

LINE = str(SCENARIOS / "two_robot_line.toml")


def _popen(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen[str]]]:
    """Processes started by a test; any still running at teardown are killed and reaped."""
    started: list[subprocess.Popen[str]] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=30)


def _pioneer_sim(procs: list[subprocess.Popen[str]], *extra: str, scenario: str = LINE) -> list[str]:
    """Start ``fleet pioneer-sim`` on free ports; returns its printed ``--robot`` arguments."""
    sim = _popen("pioneer-sim", scenario, "--port", "0", "--duration", "50", *extra)
    procs.append(sim)
    assert sim.stdout is not None
    for _ in range(10):
        line = sim.stdout.readline()
        if "--robot" in line:
            words = line.split()
            return [w for i, w in enumerate(words) if words[i - 1] == "--robot" or w == "--robot"]
    raise AssertionError(f"pioneer-sim printed no --robot line: {sim.stderr.read() if sim.poll() else ''}")


def _world(procs: list[subprocess.Popen[str]], robots: list[str], summary: Path, *extra: str) -> str:
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ["--listen", ep, "--summary", str(summary), *extra]
    procs.append(_popen("world", LINE, "--backend", "arcos", *robots, *args))
    wait_listening(ep)
    return ep


def test_two_robot_line_reaches_its_goal_on_pioneer_sim(tmp_path: Path, procs: list[subprocess.Popen[str]]) -> None:
    """The robots' odometry errs (pioneer-sim runs the scenario's [odometry], as MobileSim its
    --odom-error-mode): the fleet reaches its goal as it believes, and the world, told the truth by
    SIMSTAT with every SIP, measures how far from the goal the leader truly is."""
    erring = tmp_path / "erring.toml"
    erring.write_text(Path(LINE).read_text() + '\n[odometry]\nmode = "constant"\nx_error = 0.04\ny_error = 0.0\n'
                      'theta_error = 0.0\n')
    robots = _pioneer_sim(procs, scenario=str(erring))
    t0 = time.monotonic()
    ep = _world(procs, robots, tmp_path / "w.json")
    world = procs[-1]
    procs += [_popen("agent", "--id", r, "--connect", ep) for r in ("r0", "r1")]
    world.wait(timeout=55)
    wall = time.monotonic() - t0
    assert world.returncode == 0, world.communicate()[1][-2000:]
    s = json.loads((tmp_path / "w.json").read_text())
    assert s["backend"] == "arcos" and s["clock"] == "realtime"
    assert s["success"] is True and s["end_reason"] == "goal", s
    assert s["collisions"] == 0 and s["goal_distance_m"] <= 0.1
    # pioneer-sim has the model's 0.3 s actuation delay and the agents compensate it: the follower
    # holds its slot (measured 0.012 m; without the compensation it weaves, 0.95 m, as on MobileSim)
    assert s["formation_rms_m"] < 0.1, s
    assert all(link["reconnects"] == 0 and link["sips"] > 200 for link in s["links"].values())
    assert wall < 50
    truth = s["truth"]  # the odometry counts 4 % too much of every metre: the leader stops short
    assert set(truth["odometry_error_max_m"]) == {"r0", "r1"}, truth
    assert truth["goal_distance_m"] > 0.1 and truth["goal_reached"] is False, truth
    # on a straight line the shortfall is the believed distance to go plus the odometry's excess
    assert truth["goal_distance_m"] == pytest.approx(s["goal_distance_m"] + truth["odometry_error_m"]["r0"],
                                                     abs=0.03), truth
    assert truth["collisions"] == 0 and truth["min_clearance_m"] > 0.0


class PoseWatch:
    """A zenoh client recording one robot's poses and every event, as an agent would see them."""

    def __init__(self, ep: str, robot: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        self.poses: list[dict] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self.session = zenoh.open(conf)
        self.subs = [self.session.declare_subscriber(f"fleet/default/robot/{robot}/pose", self._pose),
                     self.session.declare_subscriber("fleet/default/event", self._event)]

    def _pose(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.poses.append(json.loads(sample.payload.to_bytes()))

    def _event(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _connect_watch(ep: str, robot: str) -> PoseWatch:
    deadline = time.monotonic() + 30
    while True:  # the world may still be connecting to its robots
        try:
            return PoseWatch(ep, robot)
        except zenoh.ZError:
            assert time.monotonic() < deadline, "world never listened"
            time.sleep(0.3)


def test_robot_stops_when_its_agent_is_killed(tmp_path: Path, procs: list[subprocess.Popen[str]]) -> None:
    robots = _pioneer_sim(procs)
    ep = _world(procs, robots, tmp_path / "w.json", "--duration", "7")
    world = procs[-1]
    watch = _connect_watch(ep, "r1")
    try:
        agents = {r: _popen("agent", "--id", r, "--connect", ep) for r in ("r0", "r1")}
        procs += agents.values()
        assert watch
        wait_until(lambda: any(p["v_mps"] > 0.1 for p in watch.poses), 25, "r1 never moved")
        agents["r1"].send_signal(signal.SIGKILL)
        killed_at = watch.poses[-1]["tick"]
        world.wait(timeout=30)
        time.sleep(0.3)
    finally:
        watch.close()
    assert world.returncode == 0
    after = [p for p in watch.poses if p["tick"] >= killed_at + 20]  # 2 s later: stale (0.5 s) and decelerated
    assert len(after) >= 5, "the run did not go on after the kill"
    assert all(abs(p["v_mps"]) < 0.005 and abs(p["w_radps"]) < 0.02 for p in after)
    assert max(p["x_m"] for p in after) - min(p["x_m"] for p in after) < 0.005  # it stays where it stopped
    kinds = {(e["kind"], e["robot_id"]) for e in watch.events}
    assert ("agent-lost", "r1") in kinds or ("agent-silent", "r1") in kinds
    s = json.loads((tmp_path / "w.json").read_text())
    assert s["faults"] >= 1 and s["sim_s"] == pytest.approx(7.0)


def test_fleet_up_on_pioneer_sim_survives_a_dropped_link(tmp_path: Path, procs: list[subprocess.Popen[str]]) -> None:
    robots = _pioneer_sim(procs, "--drop-link", "r0=2")  # test hook: r0's link is cut 2 s into its session
    proc = run_fleet("up", LINE, "--backend", "arcos", *robots, "--duration", "6", "--out", str(tmp_path),
                     "--no-plot", timeout=55)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert proc.returncode == 3  # 6 s is too short for the goal: a clean, reported failure
    assert all(rc == 0 for rc in s["exit_codes"].values()) and s["ticks"] == 61
    r0 = s["links"]["r0"]
    assert r0["sessions"] == 2 and r0["reconnects"] == 1 and s["links"]["r1"]["reconnects"] == 0
    assert s["faults"] >= 1 and s["goal_distance_m"] < 7.6  # it drove on after the reconnect (8.25 m at start)
    with (tmp_path / "run.mcap").open("rb") as f:  # recorded like any other run
        events = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["fleet/default/event"])]
    lost = [e for e in events if e["kind"] == "link-lost"]
    assert lost and lost[0]["robot_id"] == "r0" and "held stopped" in lost[0]["detail"]
    assert [e["detail"].endswith("session 2") for e in events if e["kind"] == "link-up"].count(True) == 1
