"""Per-agent input frames (AgentInputs): what goes in one, that agents lose nothing by them, that the
assembler keeps its tolerance of disorder and forgeries, and that ``replay check`` reads logs with
and without frames."""

from __future__ import annotations

import sys
from pathlib import Path

import msgspec

from agents.core import TickAssembler, TickInputs, agent_step, initial_state
from engine.agent import AgentRunner
from engine.lockstep import Fleet, lockstep
from replay.check import check_log
from replay.mcapio import LogWriter, read_log, read_metadata
from schemas import keys
from schemas.codec import encode
from schemas.config import agent_config, decode_scenario
from schemas.messages import AgentInputs, Formation, Pose, SonarScan, Tick
from world.frames import build_frames, needed_robots, sensing_radius_m
from world.run import WorldRun

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from scale_realtime import fleet_scenario  # noqa: E402

NS = "fleet/test"


def _pose(rid: str, x: float, y: float, tick: int = 0) -> Pose:
    return Pose(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, x_m=x, y_m=y, theta_rad=0.0, v_mps=0.0,
                w_radps=0.0)


def _scan(rid: str, tick: int = 0) -> SonarScan:
    return SonarScan(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, ranges_m=(5.0,) * 16)


def test_needed_robots_is_self_partners_and_the_near_in_scenario_order() -> None:
    ids = ["a", "b", "c", "d", "e"]
    xy = [(0.0, 0.0), (30.0, 0.0), (2.0, 1.0), (-7.0, 0.0), (7.5, 0.0)]
    assert needed_robots(2, xy, ids, frozenset({"b"}), 7.0) == [0, 1, 2, 4]  # d is 9.1 m away, e 5.6 m
    assert needed_robots(2, xy, ids, frozenset({"b"}), 5.0) == [0, 1, 2]
    assert needed_robots(0, xy, ids, frozenset({"a"}), 7.0) == [0, 2, 3]  # d at exactly 7 m counts
    assert needed_robots(1, xy, ids, frozenset({"a"}), 7.0) == [0, 1]
    assert sensing_radius_m(5.0) == 7.0


def test_build_frames_carry_the_tick_own_sonar_and_leader() -> None:
    poses = [_pose("r0", 0.0, 0.0), _pose("r1", 0.0, 20.0), _pose("r2", 0.0, 21.0)]
    scans = [_scan(p.robot_id) for p in poses]
    frames = build_frames(poses, scans, dict.fromkeys(("r0", "r1", "r2"), "r0"), 0, 0.1, True, 5.0)
    assert [f.robot_id for f in frames] == ["r0", "r1", "r2"]
    assert [[p.robot_id for p in f.poses] for f in frames] == [["r0"], ["r0", "r1", "r2"], ["r0", "r1", "r2"]]
    assert all(f.sonar.robot_id == f.robot_id and f.final and f.formation_tick == 0 for f in frames)
    squads = build_frames(poses, scans, {"r0": "r0", "r1": "r1", "r2": "r1"}, 7, 0.1, False, 5.0)  # r1 leads r2
    assert [[p.robot_id for p in f.poses] for f in squads] == [["r0"], ["r1", "r2"], ["r1", "r2"]]
    assert all(f.formation_tick == 7 and not f.final for f in squads)


def _world_keys(group) -> list:
    return [m for _, m in group.messages]


def test_a_frame_loses_nothing_an_agent_uses_in_a_wide_fleet() -> None:
    """24 robots abreast span 12 m either side of the leader: frames leave robots out, and yet every
    agent's command and state equal those it computes from every robot's pose."""
    scn = decode_scenario(fleet_scenario(24, 6.0))
    run = WorldRun(scn, scn.seed, NS)
    fleet = Fleet(scn, NS, run.robot_ids)
    full = {rid: AgentRunner(agent_config(scn, rid), NS) for rid in run.robot_ids}  # fed per-robot channels
    left_out = compared = 0
    for step in lockstep(run, fleet):
        msgs = [m for _, m in step.messages]
        frames = [m for m in msgs if isinstance(m, AgentInputs)]
        left_out += sum(len(run.robot_ids) - len(f.poses) for f in frames)
        got = {(m.robot_id, type(m).__name__): encode(m) for m in msgs if type(m).__name__ in ("Command", "AgentState")}
        for rid, agent in full.items():
            own = [m for m in msgs if isinstance(m, Formation | Pose | Tick) or (
                isinstance(m, SonarScan) and m.robot_id == rid)]
            for ans in agent.feed_all(own):
                assert encode(ans.cmd) == got[(rid, "Command")], (step.tick, rid)
                assert encode(ans.report) == got[(rid, "AgentState")], (step.tick, rid)
                compared += 1
    assert compared == len(run.robot_ids) * (run.tick + 1)
    assert left_out > 0


def _frame(rid: str, tick: int, formation_tick: int = 0, poses: tuple[Pose, ...] | None = None,
           final: bool = False) -> AgentInputs:
    ps = poses if poses is not None else (_pose("r0", 0.0, 0.0, tick), _pose(rid, -1.0, 0.0, tick))
    return AgentInputs(tick=tick, t_ns=tick * 100_000_000, robot_id=rid, dt_s=0.1, poses=ps, sonar=_scan(rid, tick),
                       formation_tick=formation_tick, final=final)


def test_assembler_takes_frames_in_any_order_once_their_formation_is_there() -> None:
    asm = TickAssembler("r1", ("r0", "r1"))
    form = Formation(tick=0, t_ns=0, name="line", leader_id="r0", slots=())
    assert asm.add(_frame("r1", 1)) == []
    assert asm.add(_frame("r1", 0)) == []  # formation 0 not yet there
    done = asm.add(form)
    assert [(inp.tick, final) for inp, final in done] == [(0, False), (1, False)]
    assert all(inp.formation == form and inp.sonar.robot_id == "r1" for inp, _ in done)
    assert asm.add(_frame("r1", 2, final=True))[0][1] is True
    assert asm.dropped == 0
    assert asm.add(_frame("r1", 1)) == [] and asm.dropped == 1  # a straggler of an answered tick


def test_assembler_drops_and_counts_forged_or_malformed_frames() -> None:
    asm = TickAssembler("r1", ("r0", "r1"))
    asm.add(Formation(tick=0, t_ns=0, name="line", leader_id="r0", slots=()))
    assert [inp.tick for inp, _ in asm.add(_frame("r1", 0))] == [0]
    bad = [
        _frame("r0", 1),  # another robot's frame
        msgspec.structs.replace(_frame("r1", 1), sonar=_scan("r0", 1)),  # someone else's sonar
        _frame("r1", 1, poses=(_pose("zz", 0.0, 0.0, 1),)),  # a robot the run lacks
        _frame("r1", 1, poses=(_pose("r0", 0.0, 0.0, tick=5),)),  # a pose of another tick
        _frame("r1", 0),  # a tick already answered (the same frame again)
    ]
    for f in bad:
        assert asm.add(f) == []
    assert asm.dropped == len(bad) and asm.frames == {}
    assert [inp.tick for inp, _ in asm.add(_frame("r1", 1))] == [1]  # a good one still completes


def test_assembler_holds_at_most_a_window_of_frames_ahead() -> None:
    asm = TickAssembler("r1", ("r0", "r1"))
    asm.add(Formation(tick=0, t_ns=0, name="line", leader_id="r0", slots=()))
    assert [inp.tick for inp, _ in asm.add(_frame("r1", 0))] == [0]
    for t in range(10_000, 11_000):  # far ahead, naming a formation that never comes: held, the nearest first
        asm.add(_frame("r1", t, formation_tick=7))
    assert len(asm.frames) == 64 and asm.dropped == 1000 - 64 and max(asm.frames) == 10_063


class _Forger(Fleet):
    """A lockstep fleet whose agent r1 also gets, after answering tick ``at``, frames someone else made
    for the ticks after it (poses 5 m off, every sonar range 0.3 m); their answers go nowhere, as the world
    drops commands for ticks ahead of its own."""

    def __init__(self, scn, ns, ids, at: int, burst: int) -> None:
        super().__init__(scn, ns, ids)
        self.at, self.burst = at, burst
        self.r1_ticks: list[int] = []

    def step(self, messages, answering=None):
        answers, cmds = super().step(messages, answering)
        frame = next(m for _, m in messages if isinstance(m, AgentInputs) and m.robot_id == "r1")
        self.r1_ticks += [m.tick for k, m in answers if k.endswith("/r1/cmd")]
        if frame.tick == self.at:
            agent = self.agents["r1"]
            for k in range(1, self.burst + 1):
                t = frame.tick + k
                agent.feed(msgspec.structs.replace(
                    frame, tick=t, t_ns=frame.t_ns + k * 100_000_000,
                    poses=tuple(msgspec.structs.replace(p, tick=t, x_m=p.x_m + 5.0) for p in frame.poses),
                    sonar=msgspec.structs.replace(frame.sonar, tick=t, ranges_m=(0.3,) * 16)))
        return answers, cmds


def _forged_run(burst: int) -> tuple[list[bytes], _Forger]:
    scn = decode_scenario(fleet_scenario(3, 15.0))
    run = WorldRun(scn, scn.seed, NS)
    fleet = _Forger(scn, NS, run.robot_ids, at=20, burst=burst)
    poses = [encode(m) for step in lockstep(run, fleet) for _, m in step.messages if isinstance(m, Pose)]
    return poses, fleet


def test_a_burst_of_frames_for_ticks_ahead_does_not_silence_an_agent() -> None:
    """Frames for the next 50 ticks, made by someone else, arrive after r1 answered tick 20: r1 answers them,
    then the world's own frame for tick 21 comes, differs, and r1 answers it from its state before tick 21,
    so every pose of the run is the same bytes as in a run without them."""
    clean, _ = _forged_run(0)
    forged, fleet = _forged_run(50)
    r1 = fleet.agents["r1"]
    assert r1.assembler.rewinds == 1 and r1.rebases == 0
    assert forged == clean
    assert sorted(set(fleet.r1_ticks)) == list(range(len(set(fleet.r1_ticks))))  # every tick answered


def test_a_burst_longer_than_the_window_starts_the_agent_afresh_and_it_goes_on() -> None:
    """1,279 frames ahead (the red-team's burst): past the 64 states r1 keeps, so it answers the world's
    next frame from a fresh start, as a restarted agent would, and answers every tick after it."""
    clean, _ = _forged_run(0)
    forged, fleet = _forged_run(1279)
    r1 = fleet.agents["r1"]
    assert r1.assembler.rewinds == 1 and r1.rebases == 1
    ticks = sorted(set(fleet.r1_ticks))
    assert ticks == list(range(len(ticks))) and len(ticks) == len(clean) // 3  # no tick left unanswered
    assert len(forged) == len(clean) and forged != clean  # the run went to its end; r1 lost its memory once


def test_a_frame_for_a_past_tick_does_not_hold_an_agent() -> None:
    """A frame for a tick long answered (not the one answered) makes the agent answer it again from a fresh
    start; the world's next frames, past a tick that will not come, are taken after GAP_FRAMES of them."""
    scn = decode_scenario(fleet_scenario(3, 15.0))
    run = WorldRun(scn, scn.seed, NS)
    agent = AgentRunner(agent_config(scn, "r1"), NS)
    frames, answered = [], []
    for _ in range(120):
        group = run.tick_group()
        msgs = [m for _, m in group.messages if isinstance(m, Formation) or (
            isinstance(m, AgentInputs) and m.robot_id == "r1")]
        frames += [m for m in msgs if isinstance(m, AgentInputs)]
        if run.tick == 100:
            old = frames[5]
            answered += [a.tick for a in agent.feed(msgspec.structs.replace(
                old, poses=tuple(msgspec.structs.replace(p, x_m=p.x_m + 1.0) for p in old.poses)))]
        answered += [a.tick for a in agent.feed_all(msgs)]
        run.advance({})
    assert answered[:100] == list(range(100)) and answered[100] == 5  # tick 5 again, from a fresh start
    # then ticks 100 and 101 wait behind tick 6, which will not come; with 102 they are taken, in order
    assert answered[101:] == list(range(100, 120)) and agent.assembler.gaps == 1 and agent.rebases == 1


def test_agent_steps_the_same_on_a_frame_as_on_the_per_robot_channels() -> None:
    scn = decode_scenario(fleet_scenario(4, 2.0))
    run = WorldRun(scn, scn.seed, NS)
    group = run.tick_group()
    frame = next(m for _, m in group.messages if isinstance(m, AgentInputs) and m.robot_id == "r2")
    form = next(m for _, m in group.messages if isinstance(m, Formation))
    poses = tuple(m for _, m in group.messages if isinstance(m, Pose))
    cfg = agent_config(scn, "r2")
    a = agent_step(initial_state(cfg), TickInputs(tick=0, t_ns=0, poses=frame.poses, sonar=frame.sonar,
                                                  formation=form), cfg)
    b = agent_step(initial_state(cfg), TickInputs(tick=0, t_ns=0, poses=poses, sonar=frame.sonar, formation=form), cfg)
    assert encode(a[1]) == encode(b[1]) and encode(a[2]) == encode(b[2])


def test_replay_check_reads_a_log_without_frames(tmp_path: Path) -> None:
    """A log recorded before frames (no robot/<id>/inputs channels): check feeds the per-robot channels."""
    src = ROOT / "tests" / "golden" / "diamond.mcap"
    old = tmp_path / "old.mcap"
    ns = read_metadata(src)["run"].get("ns", "fleet/default")
    with open(old, "wb") as f:
        w = LogWriter(f, ns)
        for name, data in read_metadata(src).items():
            w.metadata(name, data)
        n = 0
        for m in read_log(src):
            if keys.type_for_key(ns, m.topic) is AgentInputs:
                continue
            w.write(m.topic, m.log_time_ns, m.data, m.schema_name, m.schema, m.sequence)
            n += 1
        w.finish()
    assert n > 0
    res = check_log(old, jobs=1)
    assert res.divergence is None and res.compared > 0
    assert check_log(src, jobs=1).compared == res.compared


def test_replay_check_feeds_recorded_frames(tmp_path: Path) -> None:
    """A frame altered in the log changes what check recomputes: check reads the frames, not the poses."""
    src = ROOT / "tests" / "golden" / "diamond.mcap"
    ns = read_metadata(src)["run"].get("ns", "fleet/default")
    bent = tmp_path / "bent.mcap"
    with open(bent, "wb") as f:
        w = LogWriter(f, ns)
        for name, data in read_metadata(src).items():
            w.metadata(name, data)
        for m in read_log(src):
            data = m.data
            if m.topic == keys.inputs_key(ns, "r1") and b'"tick":40,' in data[:40]:
                fr = msgspec.json.decode(data, type=AgentInputs)
                ps = tuple(msgspec.structs.replace(p, x_m=p.x_m + 0.5) if p.robot_id == "r0" else p for p in fr.poses)
                data = encode(msgspec.structs.replace(fr, poses=ps))
            w.write(m.topic, m.log_time_ns, data, m.schema_name, m.schema, m.sequence)
        w.finish()
    res = check_log(bent, jobs=1)
    assert res.divergence is not None and res.divergence.robot_id == "r1" and res.divergence.tick == 40
