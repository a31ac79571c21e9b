"""``replay check``: recompute every agent's outputs from a log's recorded inputs and compare bytes.

Each agent core is rebuilt from the log's scenario (``replay.spec``, with ``--set`` overrides)
and fed, tick by tick, its recorded input frames and the formation (a log recorded before frames:
the recorded poses, its own sonar and the ticks), through the same TickAssembler the agent
process uses. Its Command and AgentState, encoded with
schemas.codec.encode, must equal the recorded bytes. The report names the first divergence.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
from mcap.summary import Summary

from engine.agent import AgentRunner
from replay.compare import first_difference
from replay.mcapio import raw_topics, read_log, read_summary
from replay.spec import RunSpec, load_spec
from schemas import keys
from schemas.codec import decoder, encode
from schemas.config import AgentConfig, agent_config
from schemas.errors import FleetError
from schemas.messages import (
    AgentInputs,
    AgentState,
    Command,
    ControllerReport,
    Event,
    Formation,
    Pose,
    SonarScan,
    SquadFormations,
    Stamped,
    Tick,
)

_HEAD = decoder(Stamped)  # reads tick and t_ns, skips the rest
_DECODERS: dict[type, Any] = {t: decoder(t) for t in (Pose, SonarScan, Tick, Formation, SquadFormations, AgentInputs)}
Key = tuple[int, str, str]  # (tick, robot id, channel)
PARALLEL_MIN_TICKS = 3000  # below this, starting workers costs more than it saves


class Divergence(msgspec.Struct, frozen=True, kw_only=True):
    """The first output that differs from the recording."""

    tick: int
    robot_id: str
    channel: str
    topic: str
    field: str
    recorded: str
    replayed: str

    def line(self) -> str:
        """The one-line report."""
        return (f"first divergence at tick {self.tick}, robot {self.robot_id}, channel {self.channel} ({self.topic}), "
                f"field {self.field}: recorded {self.recorded}, replayed {self.replayed}")


@dataclass(frozen=True)
class CheckResult:
    """What a check compared and the first divergence (None: identical)."""

    ticks: int
    robots: int
    compared: int
    sim_s: float
    divergence: Divergence | None
    unknown: int = 0
    ended: bool = True


class _Agent:
    """One rebuilt agent (the engine's runner) that knows when the recorded one answered.

    ``answered``: the ticks the recorded agent answered (None: all). Between them it was dead; the
    first answer after a gap is a restarted process's, from a fresh core (as ``replay.resim``).
    """

    def __init__(self, cfg: AgentConfig, ns: str, answered: set[int] | None = None) -> None:
        self.runner = AgentRunner(cfg, ns)
        self.answered = answered
        self.alive = True

    def feed(self, msg: Stamped) -> list[tuple[Key, str, bytes]]:
        """Outputs of every tick this message completes: ((tick, robot, channel), topic, bytes)."""
        out = []
        run = self.runner
        for inp in run.inputs(msg):
            if self.answered is not None:
                answers = inp.tick in self.answered
                if answers and not self.alive:
                    run.reset_core()
                self.alive = answers
                if not answers:
                    continue
            ans = run.step(inp)
            out += [((ans.tick, run.robot_id, "cmd"), run.cmd_key, encode(ans.cmd)),
                    ((ans.tick, run.robot_id, "state"), run.state_key, encode(ans.report))]
            if ans.values is not None:
                out.append(((ans.tick, run.robot_id, "report"), run.report_key, encode(ans.values)))
        return out


SKIP, INPUT, OUTPUT, EVENT, UNKNOWN = 0, 1, 2, 3, 4
_EVENT = decoder(Event)


class Checker:
    """Streams a log's messages through the rebuilt agents, pairing outputs with recordings.

    ``robots`` limits the check to some of the scenario's agents (the parallel check splits them).
    """

    def __init__(self, spec: RunSpec, robots: Sequence[str] | None = None,
                 answered: dict[str, set[int]] | None = None) -> None:
        scn = spec.scenario
        self.ns = spec.ns
        self.all_robots = tuple(r.id for r in scn.robots)
        mine = self.all_robots if robots is None else tuple(robots)
        answered = answered or {}
        self.agents = {rid: _Agent(agent_config(scn, rid, spec.seed), spec.ns, answered.get(rid)) for rid in mine}
        self.unknown = 0  # outputs of robots the scenario does not have (counted, skipped)
        self.ended = False  # the log has the world's end event
        self.last_output_tick = -1
        self.recorded: dict[Key, tuple[str, bytes]] = {}
        self.replayed: dict[Key, tuple[str, bytes]] = {}
        self.compared = 0
        self.ticks = 0
        self.last_t_ns = 0
        self._routes: dict[str, tuple[int, str, Any, list[_Agent]]] = {}
        self.frames = True  # the log has agents' input frames (else: fed from the per-robot channels)

    def _route(self, topic: str) -> tuple[int, str, Any, list[_Agent]]:
        """How a topic's messages are handled: skipped, fed to some agents, or compared."""
        typ = keys.type_for_key(self.ns, topic)
        rid = keys.robot_of(topic)
        if typ in (Command, AgentState, ControllerReport):
            if rid not in self.all_robots:
                self._routes[topic] = route = (UNKNOWN, "", None, [])
                return route
            channel = {Command: "cmd", AgentState: "state", ControllerReport: "report"}[typ]
            route = (OUTPUT, rid, channel, []) if rid in self.agents else (SKIP, "", None, [])
        elif typ in _DECODERS:
            route = self._input_route(typ, rid)
        elif typ is Event:
            route = (EVENT, "", _EVENT, [])
        else:
            route = (SKIP, "", None, [])
        self._routes[topic] = route
        return route

    def _input_route(self, typ: type, rid: str) -> tuple[int, str, Any, list[_Agent]]:
        """Who hears an input: each agent its own frame and the formation (a log recorded before
        frames: its own sonar, every pose, the ticks); ticks are decoded in any case (counted)."""
        per_robot = (AgentInputs,) if self.frames else (SonarScan,)
        shared = (Formation, SquadFormations) if self.frames else (Formation, SquadFormations, Pose, Tick)
        if typ in per_robot:
            return (INPUT, rid, _DECODERS[typ], [self.agents[rid]]) if rid in self.agents else (SKIP, "", None, [])
        if typ in shared:
            return INPUT, rid, _DECODERS[typ], list(self.agents.values())
        return (INPUT, rid, _DECODERS[typ], []) if typ is Tick else (SKIP, "", None, [])

    def take(self, topic: str, data: bytes) -> Divergence | None:
        """One recorded message; returns a divergence as soon as one is certain.

        Raises:
            msgspec.ValidationError, msgspec.DecodeError: a message that does not decode.
        """
        mode, rid, how, targets = self._routes.get(topic) or self._route(topic)
        if mode == OUTPUT:
            key = (_HEAD.decode(data).tick, rid, how)
            self.recorded[key] = (topic, data)
            self.last_output_tick = max(self.last_output_tick, key[0])
            return self._match(key)
        if mode == UNKNOWN:
            self.unknown += 1
            return None
        if mode == EVENT:
            self.ended = self.ended or how.decode(data).kind == "end"
            return None
        if mode == SKIP:
            return None
        msg = how.decode(data)
        if type(msg) is Tick:
            self.ticks += 1
            self.last_t_ns = msg.t_ns
        for agent in targets:
            for key, out_topic, out in agent.feed(msg):
                self.replayed[key] = (out_topic, out)
                if (div := self._match(key)) is not None:
                    return div
        return None

    def _match(self, key: Key) -> Divergence | None:
        if key not in self.recorded or key not in self.replayed:
            return None
        topic, rec = self.recorded.pop(key)
        _, rep = self.replayed.pop(key)
        self.compared += 1
        if rec == rep:
            return None
        field, a, b = first_difference(rec, rep) or ("(message)", "", "")
        return Divergence(tick=key[0], robot_id=key[1], channel=key[2], topic=topic, field=field,
                          recorded=a, replayed=b)

    def leftover(self) -> Divergence | None:
        """An output recorded but never recomputed (inputs missing) or the reverse, lowest tick first.

        A log cut short by a world crash (no end event) has no outputs for its last tick(s): the
        ones recomputed there are not a divergence.
        """
        cut = None if self.ended else self.last_output_tick
        keys_left = sorted((k for k in set(self.recorded) | set(self.replayed)
                            if cut is None or k in self.recorded or k[0] < cut), key=self.order)
        if not keys_left:
            return None
        key = keys_left[0]
        rec, rep = self.recorded.get(key), self.replayed.get(key)
        topic = (rec or rep)[0]  # type: ignore[index]
        return Divergence(tick=key[0], robot_id=key[1], channel=key[2], topic=topic, field="(message)",
                          recorded="(none)" if rec is None else "(a message)",
                          replayed="(none: its inputs are incomplete in the log)" if rep is None else "(a message)")

    def order(self, key: Key) -> tuple[int, int, int]:
        """Report order of outputs: tick, then scenario robot order, then cmd before state."""
        return key[0], self.all_robots.index(key[1]), key[2] != "cmd"

    def run(self, log: str | Path, summary: Summary, progress: Callable[[int], None] | None = None) -> CheckResult:
        """Check the whole log."""
        div = None
        topics = raw_topics(summary, self.ns)
        self.frames = any(keys.type_for_key(self.ns, t) is AgentInputs for t in topics)
        self._routes = {}
        try:
            for m in read_log(log, topics, summary):
                if (div := self.take(m.topic, m.data)) is not None:
                    break
                if progress and keys.is_tick_key(m.topic):
                    progress(1)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise FleetError(f"{log}: a recorded message does not decode: {exc}") from None
        return CheckResult(ticks=self.ticks, robots=len(self.agents), compared=self.compared,
                           sim_s=self.last_t_ns / 1e9, divergence=div or self.leftover(), unknown=self.unknown,
                           ended=self.ended)


def _worker(log: str, spec: RunSpec, summary: Summary, robots: list[str], done: Any, conn: Any) -> None:
    """One parallel part: check ``robots`` only; send back the result (or the error text)."""
    def tick(n: int) -> None:
        done.value += n

    try:
        conn.send(Checker(spec, robots).run(log, summary, tick))
    except FleetError as exc:
        conn.send(str(exc))
    conn.close()


LEADER_WEIGHT = 10
"""A leader's replay costs about ten followers' (its map and planner: 49 % of a five-robot check's time,
the four followers 18 %)."""


def _parts(spec: RunSpec, jobs: int) -> list[list[str]]:
    """The robots split into ``jobs`` parts of about equal cost: the dearest first, each to the cheapest part
    so far (a leader alone, the followers on the others, when there are two jobs)."""
    cost = {r.id: LEADER_WEIGHT if r.role == "leader" else 1 for r in spec.scenario.robots}
    parts: list[list[str]] = [[] for _ in range(jobs)]
    loads = [0] * jobs
    for rid in sorted(cost, key=lambda r: -cost[r]):  # stable: scenario order among equals
        k = loads.index(min(loads))
        parts[k].append(rid)
        loads[k] += cost[rid]
    return [p for p in parts if p]


def _parallel(log: str, spec: RunSpec, summary: Summary, jobs: int,
              progress: Callable[[int], None] | None) -> CheckResult:
    """Split the agents over ``jobs`` forked workers; merge their results (earliest divergence wins)."""
    ctx = multiprocessing.get_context("fork")
    parts = _parts(spec, jobs)
    runs = []
    for part in parts:
        done, (rx, tx) = ctx.Value("q", 0, lock=False), ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_worker, args=(log, spec, summary, part, done, tx), daemon=True)
        proc.start()
        tx.close()
        runs.append((proc, done, rx))
    results, shown = [], 0
    for proc, _done, rx in runs:
        while not rx.poll(0.2):
            if progress and (now := min(d.value for _, d, _ in runs)) > shown:
                progress(now - shown)
                shown = now
            if not proc.is_alive() and not rx.poll(0):
                raise FleetError(f"check worker exited with {proc.exitcode}")
        results.append(rx.recv())
        proc.join()
    errors = [r for r in results if isinstance(r, str)]
    if errors:
        raise FleetError(errors[0])
    order = Checker(spec, []).order
    divs = [r.divergence for r in results if r.divergence is not None]
    first = min(divs, key=lambda d: order((d.tick, d.robot_id, d.channel)), default=None)
    r0 = results[0]
    return CheckResult(ticks=r0.ticks, robots=len(spec.scenario.robots), compared=sum(r.compared for r in results),
                       sim_s=r0.sim_s, divergence=first, unknown=r0.unknown, ended=r0.ended)


def _refuse_damaged(log: str | Path) -> None:
    """Every chunk's CRC first: a check of a damaged log would compare only what could still be read.

    Raises:
        FleetError: a chunk fails its CRC or does not decompress, or the records lost their boundaries.
    """
    from replay.recover import intact, integrity

    if intact(log):
        return
    s = integrity(log)
    if s.bad_chunks or s.resyncs:
        raise FleetError(f"{log}: damaged: {s.bad_chunks} chunk(s) fail their CRC or do not decompress, "
                         f"{s.resyncs} resync(s) past broken records; nothing was checked "
                         f"(fleet replay recover salvages the intact chunks)")


def check_log(log: str | Path, sets: Sequence[str] = (), jobs: int = 0,
              progress: Callable[[int], None] | None = None) -> CheckResult:
    """Replay every agent of ``log`` on its recorded inputs and compare outputs byte for byte.

    Args:
        log: the MCAP log.
        sets: ``KEY=VALUE`` parameter overrides.
        jobs: worker processes (0: one per CPU for long logs, 1: this process only).
        progress: called with the number of ticks newly checked.

    Raises:
        FleetError: unreadable log, no scenario in it, a bad ``--set``, or a message that does not decode.
    """
    _refuse_damaged(log)
    summary = read_summary(log)
    spec = load_spec(log, sets, summary)
    n_robots = len(spec.scenario.robots)
    if jobs <= 0:
        tick_counts = [summary.statistics.channel_message_counts.get(cid, 0) for cid, ch in summary.channels.items()
                       if keys.is_tick_key(ch.topic)] if summary.statistics else []
        jobs = os.cpu_count() or 1 if max(tick_counts, default=0) >= PARALLEL_MIN_TICKS else 1
    jobs = max(1, min(jobs, n_robots))
    answered = _lost_agents_answers(str(log), spec)
    if jobs == 1 or answered is not None:
        return Checker(spec, answered=answered).run(log, summary, progress)
    return _parallel(str(log), spec, summary, jobs, progress)


def _lost_agents_answers(log: str, spec: RunSpec) -> dict[str, set[int]] | None:
    """For a log with lost agents: the ticks each agent answered (else None)."""
    from replay.resim import outside_inputs

    return outside_inputs(log, spec.ns, spec.scenario.dt_s).answered
