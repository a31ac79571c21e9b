"""Resimulation: rerun world and agents from a log's scenario and seed in one process, no zenoh.

The world core (world.run.WorldRun) and every agent core (agents.core.agent_step, fed through
the same TickAssembler the agent process uses) are stepped exactly as the processes step them
in lockstep, and the messages go through the recorder's canonical writer, so for a lockstep
log without faults the new file equals the old one byte for byte.

The only inputs from outside the fleet are operators' formation requests: resim copies them
from the log and applies each at the tick the world applied it (the first formation event that
names it). Faults (late commands, lost agents) and realtime timing are not reproduced.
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
from schemas.messages import Event, Formation, FormationRequest, Pose, SonarScan, Stamped, Tick
from world.run import WorldRun

REPRODUCIBLE = ("start", "end", "formation", "bad-formation-request")
"""Event kinds resim reproduces; the others (late-command, agent-lost, ...) depend on timing."""


@dataclass
class Outside:
    """Inputs from outside the fleet found in a log, and how many faults it recorded."""

    copies: dict[int, list[tuple[bytes, FormationRequest]]] = field(default_factory=dict)
    apply: dict[int, list[str]] = field(default_factory=dict)
    faults: int = 0


def outside_inputs(log: str, ns: str, dt_s: float) -> Outside:
    """Operators' formation requests of ``log`` (where recorded, when applied) and its fault count.

    A request is recorded in the tick group whose sim time is its log time less the log's epoch
    (``dt_s`` per tick).
    """
    out = Outside()
    epoch = log_epoch_ns(read_metadata(log))
    requests: list[tuple[int, bytes, FormationRequest]] = []
    switches: list[tuple[int, str, str]] = []
    for m in read_log(log, topics=[keys.formation_request_key(ns), keys.event_key(ns)]):
        if m.topic == keys.event_key(ns):
            ev = decode_as(m.data, Event)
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
    return out


class Fleet:
    """Every agent core of a run, fed the world's messages as the agent processes are."""

    def __init__(self, spec: RunSpec, robot_ids: tuple[str, ...]) -> None:
        self.ns = spec.ns
        self.cfgs: dict[str, AgentConfig] = {r: agent_config(spec.scenario, r) for r in robot_ids}
        self.states: dict[str, AgentCoreState] = {r: initial_state(c) for r, c in self.cfgs.items()}
        self.assemblers = {r: TickAssembler(r, c.robots) for r, c in self.cfgs.items()}

    def step(self, outs: list[tuple[str, Stamped]]) -> tuple[list[tuple[str, Stamped]], dict[str, tuple[float, float]]]:
        """The agents' answers to one tick's world messages: (key, message) list and commands."""
        feed = [m for _, m in outs if isinstance(m, (Pose, SonarScan, Formation, Tick))]
        answers: list[tuple[str, Stamped]] = []
        cmds: dict[str, tuple[float, float]] = {}
        for rid, asm in self.assemblers.items():
            cfg = self.cfgs[rid]
            for msg in feed:
                for inp, _final in asm.add(msg):
                    self.states[rid], cmd, report = agent_step(self.states[rid], inp, cfg)
                    answers += [(keys.cmd_key(self.ns, rid), cmd), (keys.state_key(self.ns, rid), report)]
                    cmds[rid] = (cmd.v_mps, cmd.w_radps)
        return answers, cmds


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
    while True:
        for name in outside.apply.get(run.tick, []):
            run.request_formation(name)
        outs = run.outputs()
        answers, cmds = fleet.step(outs)
        for key, msg in [*pending, *outs, *answers]:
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
