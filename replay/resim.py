"""Resimulation: rerun world and agents from a log's scenario and seed in one process, no zenoh.

The world core (world.run.WorldRun) and every agent core (agents.core.agent_step, fed through
the same TickAssembler the agent process uses) are stepped exactly as the processes step them
in lockstep, and the messages go through the recorder's canonical writer, so for a lockstep
log without faults the new file equals the old one byte for byte.

Inputs from outside the fleet come from the log: operators' formation requests (copied and
applied at the tick the world applied them: the first formation event that names each), and the
lockstep faults the world's shell saw: a late command (the robot got a zero command that tick),
an agent lost (its outputs stop where the recorded ones stop; the world holds the robot, and a
lost leader has a successor) and an agent back (a fresh agent core from its first recorded
output). So a failover run re-simulates byte for byte too. Realtime timing (stale commands,
links) is not reproduced.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO

from agents.core import AgentCoreState, TickAssembler, agent_step, initial_state
from replay.canonical import TIME_METADATA, TickBuffer, TickWriter, lockstep_time, log_epoch_ns
from replay.mcapio import LogWriter, read_log, read_metadata
from replay.spec import RunSpec
from schemas import keys
from schemas.codec import decode_as, encode
from schemas.config import AgentConfig, agent_config
from schemas.messages import Command, Event, Formation, FormationRequest, Pose, SonarScan, Stamped, Tick
from world.run import WorldRun

SHELL_KINDS = ("agent-lost", "agent-back", "late-command")
"""Events the world's shell publishes about the agents' timing: resim replays them from the log."""
RUN_KINDS = ("formation", "bad-formation-request", "leader-succession", "formation-failed")
"""Events the pure WorldRun publishes itself."""
REPRODUCIBLE = ("start", "end", *RUN_KINDS, *SHELL_KINDS)
"""Event kinds resim reproduces; the others (stale-command, link-lost, ...) depend on wall time."""


@dataclass
class Outside:
    """Inputs from outside the fleet found in a log, and how many faults it could not reproduce."""

    copies: dict[int, list[tuple[bytes, FormationRequest]]] = field(default_factory=dict)
    apply: dict[int, list[str]] = field(default_factory=dict)
    faults: int = 0
    shell: dict[int, list[tuple[Event, bool]]] = field(default_factory=dict)
    """tick -> the shell's events of that tick, each with whether it came before the tick's outputs."""
    answered: dict[str, set[int]] | None = None
    """robot -> the ticks its agent answered (None: every tick, a log without lost agents)."""


def _shell_events(events: list[Event]) -> dict[int, list[tuple[Event, bool]]]:
    """The shell's events by tick; one that precedes a WorldRun event of its tick in the log was
    published before that tick's outputs (the shell noticed it at the top of its loop)."""
    out: dict[int, list[tuple[Event, bool]]] = {}
    for i, ev in enumerate(events):
        if ev.kind in SHELL_KINDS:
            before = any(e.tick == ev.tick and e.kind in RUN_KINDS for e in events[i + 1:i + 20])
            out.setdefault(ev.tick, []).append((ev, before))
    return out


def _answered(log: str, ns: str, robots: tuple[str, ...]) -> dict[str, set[int]]:
    """The ticks each agent's command was recorded for."""
    topics = [keys.cmd_key(ns, r) for r in robots]
    out: dict[str, set[int]] = {r: set() for r in robots}
    for m in read_log(log, topics=topics):
        out[keys.robot_of(m.topic)].add(decode_as(m.data, Command).tick)
    return out


def outside_inputs(log: str, ns: str, dt_s: float) -> Outside:
    """Operators' formation requests of ``log`` (where recorded, when applied) and its fault count.

    A request is recorded in the tick group whose sim time is its log time less the log's epoch
    (``dt_s`` per tick).
    """
    out = Outside()
    epoch = log_epoch_ns(read_metadata(log))
    requests: list[tuple[int, bytes, FormationRequest]] = []
    switches: list[tuple[int, str, str]] = []
    events: list[Event] = []
    for m in read_log(log, topics=[keys.formation_request_key(ns), keys.event_key(ns)]):
        if m.topic == keys.event_key(ns):
            ev = decode_as(m.data, Event)
            events.append(ev)
            if ev.kind not in REPRODUCIBLE:
                out.faults += 1
            if ev.kind in ("formation", "bad-formation-request"):
                switches.append((ev.tick, ev.kind, ev.detail))
        else:
            tick = round((m.log_time_ns - epoch) / (dt_s * 1e9))
            requests.append((tick, m.data, decode_as(m.data, FormationRequest)))
    for tick, data, req in requests:
        out.copies.setdefault(tick, []).append((data, req))
        hit = next((s for s in switches if s[0] >= tick and (s[1] != "formation" or s[2] == req.name)), None)
        if hit is not None:
            switches.remove(hit)
        out.apply.setdefault(hit[0] if hit else tick + 1, []).append(req.name)
    out.shell = _shell_events(events)
    if any(ev.kind == "agent-lost" for ev in events):
        robots = tuple(sorted({keys.robot_of(t) for t in _cmd_topics(log, ns)}))
        out.answered = _answered(log, ns, robots)
    return out


def _cmd_topics(log: str, ns: str) -> list[str]:
    from replay.mcapio import read_summary

    return [ch.topic for ch in read_summary(log).channels.values()
            if keys.type_for_key(ns, ch.topic) is Command]


class Fleet:
    """Every agent core of a run, fed the world's messages as the agent processes are."""

    def __init__(self, spec: RunSpec, robot_ids: tuple[str, ...]) -> None:
        self.ns = spec.ns
        self.cfgs: dict[str, AgentConfig] = {r: agent_config(spec.scenario, r) for r in robot_ids}
        self.states: dict[str, AgentCoreState] = {r: initial_state(c) for r, c in self.cfgs.items()}
        self.assemblers = {r: TickAssembler(r, c.robots) for r, c in self.cfgs.items()}

    def restart(self, rid: str) -> None:
        """A restarted agent process: a fresh core and assembler."""
        self.states[rid] = initial_state(self.cfgs[rid])
        self.assemblers[rid] = TickAssembler(rid, self.cfgs[rid].robots)

    def step(self, outs: list[tuple[str, Stamped]], answering: set[str] | None = None,
             ) -> tuple[list[tuple[str, Stamped]], dict[str, tuple[float, float]]]:
        """The agents' answers to one tick's world messages: (key, message) list and commands.

        ``answering``: the agents alive this tick (None: all of them).
        """
        feed = [m for _, m in outs if isinstance(m, (Pose, SonarScan, Formation, Tick))]
        answers: list[tuple[str, Stamped]] = []
        cmds: dict[str, tuple[float, float]] = {}
        for rid, asm in self.assemblers.items():
            if answering is not None and rid not in answering:
                continue
            cfg = self.cfgs[rid]
            for msg in feed:
                for inp, _final in asm.add(msg):
                    self.states[rid], cmd, report = agent_step(self.states[rid], inp, cfg)
                    answers += [(keys.cmd_key(self.ns, rid), cmd), (keys.state_key(self.ns, rid), report)]
                    cmds[rid] = (cmd.v_mps, cmd.w_radps)
        return answers, cmds


def _shell_event(run: WorldRun, ev: Event) -> tuple[str, Stamped]:
    """Replay one of the shell's events on the run, as the shell did: the same message, the same effect."""
    if ev.kind == "agent-lost":
        run.agent_lost(ev.robot_id)
    elif ev.kind == "agent-back":
        run.agent_back(ev.robot_id)
    return run.event(ev.kind, ev.robot_id, ev.detail)


class _Alive:
    """Which agents answer each tick: every one, or (a log with lost agents) those whose command
    the log has for that tick; an agent that answers again after a gap was restarted."""

    def __init__(self, outside: Outside, robots: tuple[str, ...]) -> None:
        self.answered = outside.answered
        self.robots = robots
        self.last: dict[str, bool] = dict.fromkeys(robots, True)

    def at(self, tick: int, fleet: Fleet) -> set[str] | None:
        if self.answered is None:
            return None
        now = {r for r in self.robots if tick in self.answered.get(r, ())}
        for r in now:
            if not self.last[r]:
                fleet.restart(r)
        self.last = {r: r in now for r in self.robots}
        return now


@dataclass(frozen=True)
class ResimStats:
    """What a resimulation wrote."""

    ticks: int
    messages: int
    end_reason: str


def resim(spec: RunSpec, out: IO[bytes], outside: Outside | None = None,
          progress: Callable[[int], None] | None = None) -> ResimStats:
    """Rerun ``spec``'s scenario and seed, writing the log to ``out`` in canonical form.

    Args:
        spec: the run (from the source log's metadata, maybe with --set overrides).
        out: binary stream for the new MCAP file.
        outside: operators' inputs to replay (see ``outside_inputs``).
        progress: called with each finished tick number.
    """
    outside = outside or Outside()
    run = WorldRun(spec.scenario, spec.seed, spec.ns)
    fleet = Fleet(spec, run.robot_ids)
    writer = LogWriter(out, spec.ns)
    writer.metadata("run", spec.meta)
    epoch, time_meta = lockstep_time()
    writer.metadata(TIME_METADATA, time_meta)
    tw, buf = TickWriter(writer, epoch_ns=epoch), TickBuffer()
    pending: list[tuple[str, Stamped]] = [run.start_event(spec.clock)]
    alive = _Alive(outside, run.robot_ids)
    while True:
        for name in outside.apply.get(run.tick, []):
            run.request_formation(name)
        shell = outside.shell.get(run.tick, [])
        early = [_shell_event(run, ev) for ev, before in shell if before]
        outs = run.outputs()
        answering = alive.at(run.tick, fleet)
        answers, cmds = fleet.step(outs, answering)
        late = [_shell_event(run, ev) for ev, before in shell if not before]
        for ev, _before in shell:
            if ev.kind == "late-command":
                cmds.pop(ev.robot_id, None)  # the world gave it a zero command that tick
        for key, msg in [*pending, *early, *outs, *answers, *late]:
            buf.add(key, msg, encode(msg))
        for data, req in outside.copies.get(run.tick, []):
            buf.add(keys.formation_request_key(spec.ns), req, data)
        pending = []
        final = outs[-1][1].final  # type: ignore[attr-defined]
        if final:
            key, end = run.end_event()
            buf.add(key, end, encode(end))
        tw.write_ready(buf.ready(everything=True))
        if progress:
            progress(run.tick)
        if final:
            break
        run.advance(cmds)
    writer.finish()
    return ResimStats(ticks=run.tick + 1, messages=writer.count, end_reason=run.end_reason)
