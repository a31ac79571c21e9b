"""World process shell: serves configs, publishes each tick, collects commands (lockstep or realtime)."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from fleetmath.drive import VelocityCommand
from schemas import keys
from schemas.codec import encode
from schemas.config import Scenario, agent_config
from schemas.errors import FleetError
from schemas.messages import Command, FormationRequest
from schemas.runinfo import clock_for
from transport.bus import BusOptions, Inbox, Publishers, Server, StopFlag, open_session
from transport.bus import Presence as BusPresence
from transport.ratelog import RateLimitedLog
from world import formation
from world.barrier import STALE_S, Barrier, Presence, Watchdog, admit
from world.run import WorldRun

log = logging.getLogger("fleet.world")
PROGRESS_LOG_S = 5.0
FORMATIONS_KEPT = 8
"""How many of its last formation messages the world keeps to answer an agent that asks again."""


@dataclass(frozen=True)
class WorldOptions:
    """How the world runs, beside the scenario itself."""

    clock: str = "lockstep"
    seed: int = 0
    startup_timeout_s: float = 60.0
    wait_for: tuple[str, ...] = ()  # extra liveliness roles to wait for, e.g. ("recorder",)
    run_info: bytes = b"{}"  # served on the run key: scenario text, seed, clock, versions
    backend: str = "sim"  # "sim": simulated Pioneers; "arcos": robots over ARCOS links; "bridges": a
    # `fleet bridge` per robot (arcos and bridges: realtime only)
    robots: tuple[str, ...] = ()  # arcos: one "ID=URL" per robot (tcp://HOST:PORT, serial:///dev/X?baud=N)
    link_timeout_s: float = 20.0  # arcos: how long to wait for every robot's first session
    ready_file: str = ""  # written once the session listens, so a launcher starts agents only then


class WorldShell:
    """Zenoh I/O around a WorldRun."""

    def __init__(self, session, run: WorldRun, opts: WorldOptions, stop: StopFlag) -> None:
        ns = run.ns
        self.run, self.opts, self.stop, self.ns = run, opts, stop, ns
        self.pubs = Publishers(session)
        # Every key a tick publishes, declared before the agents are waited for (not all at tick 0).
        self.pubs.declare(keys.tick_key(ns), keys.map_key(ns), keys.formation_key(ns), keys.event_key(ns),
                          *(k(ns, r) for r in run.robot_ids for k in (keys.inputs_key, keys.pose_key, keys.sonar_key)))
        self.cmds = Inbox(session, ns, (keys.all_of(ns, "cmd"),))
        self.requests = Inbox(session, ns, (keys.formation_request_key(ns),))
        self.configs = Server(session, keys.world_queryables(ns))
        self.presence = BusPresence(session, keys.all_alive(ns))
        self.token = session.liveliness().declare_token(keys.alive_key(ns, "world", "world"))
        self.agents = Presence(ns, run.robot_ids)  # whose agent is gone
        self._returns: list[str] = []  # agents back by a config query that came after their token
        self._announced: set[str] = set()
        self._formation_keys = (keys.formation_key(ns), keys.squads_key(ns))
        self._formations: dict[int, bytes] = {}  # the last FORMATIONS_KEPT formation messages by tick, as sent
        self.watchdog = Watchdog.for_dt(run.scn.dt_s)  # realtime: the latest command of each robot
        self.foreign = 0  # commands whose body names another robot than their key, or a future tick
        self.ratelog = RateLimitedLog(log)  # a flood of them writes a line a second, not one each
        self.stale = 0  # a robot's own commands too old to act on (admit: "stale")
        self.silent: set[str] = set()  # lockstep: robots whose agent missed the barrier, until it answers
        self.late_commands = 0  # realtime: robot-ticks whose command for the tick had not come by its end
        self.late_by: dict[str, int] = {}
        self.late_at: dict[int, int] = {}  # late commands by whole second of sim time (when in the run)
        self.missed_ticks = 0  # realtime: ticks the world itself started past their due time
        self.max_overrun_s = 0.0

    def answer(self, key: str) -> bytes | str | None:
        """A query's reply: bytes, or the text of an error reply (an unknown robot id)."""
        if key == keys.run_key(self.ns):
            return self.opts.run_info
        if (tick := keys.formation_query_tick(self.ns, key)) >= 0:
            held = self._formations.get(tick)
            return held if held is not None else f"no formation of tick {tick} held (the last {FORMATIONS_KEPT} are)"
        rid = keys.config_key(self.ns, "")
        if key.startswith(rid):
            try:
                data = encode(agent_config(self.run.scn, key[len(rid):], self.run.seed))
            except FleetError as exc:
                log.warning("refused a config query: %s", exc)
                return str(exc)
            if self.agents.asked_config(key[len(rid):]):  # its token was back already, waiting for this
                self._returns.append(key[len(rid):])
            return data
        return None

    def service(self) -> None:
        """Answer queries, apply formation requests, note agents that vanished."""
        self.configs.serve(self.answer)
        for _key, msg, _ in self.requests.drain():
            if isinstance(msg, FormationRequest):
                self.run.request_formation(msg.name, msg.squad)
        came, went = self.presence.poll()
        if (on_presence := getattr(self.run, "on_presence", None)) is not None:  # bridges: their tokens
            self.publish(on_presence(came, went))
        refused = self.agents.refused
        lost, back = self.agents.update(came, went)
        back, self._returns = [*self._returns, *back], []
        if self.agents.refused > refused:
            self.ratelog.warning("return", "an agent token came back without a fresh config query (%d so far): "
                                 "not taken as its robot's agent; the robot stays held", self.agents.refused)
        for rid in lost:
            self.watchdog.forget(rid)  # held stopped from this tick on, as the event says
            self.run.agent_lost(rid)
            log.warning("agent %s lost (liveliness token gone): robot held stopped", rid)
            self.publish([self.run.emit("agent-lost", rid, "liveliness token gone; robot held stopped")])
        for rid in back:
            self.run.agent_back(rid)
            log.info("agent %s is back: it gets a slot again", rid)
            self.publish([self.run.emit("agent-back", rid, "liveliness token back; rejoins the formation")])

    def publish(self, msgs) -> None:
        for key, msg in msgs:
            data = self.pubs.put(key, msg)
            if key in self._formation_keys:  # kept, for an agent that asks for it again
                self._formations[msg.tick] = data
                while len(self._formations) > FORMATIONS_KEPT:
                    del self._formations[min(self._formations)]

    def wait_ready(self) -> None:
        """Block until every agent (and every extra role asked for) is alive.

        Raises:
            FleetError: they did not all come up within the startup timeout.
        """
        want = {keys.alive_key(self.ns, "agent", r) for r in self.run.robot_ids}
        want |= {keys.alive_key(self.ns, role, role) for role in self.opts.wait_for}
        want |= {keys.alive_key(self.ns, role, name) for role, name in getattr(self.run, "wait_alive", ())}
        log.info("waiting for %s", ", ".join(sorted(k.rsplit("/", 1)[-1] for k in want)))
        deadline = time.monotonic() + self.opts.startup_timeout_s
        while not self.stop:
            self.service()
            for key in sorted(self.presence.alive & want - self._announced):
                log.info("%s is up", key.rsplit("/", 1)[-1])
                self._announced.add(key)
            if want <= self.presence.alive:
                log.info("all %d up: running", len(want))
                return
            if time.monotonic() > deadline:
                missing = sorted(k.rsplit("/", 2)[-1] for k in want - self.presence.alive)
                raise FleetError(
                    f"world: still waiting for {', '.join(missing)} after {self.opts.startup_timeout_s:.0f} s")
            time.sleep(0.01)

    def collect_lockstep(self, tick: int) -> dict[str, VelocityCommand]:
        """Commands for ``tick`` from every live robot, or zero for those late past the timeout."""
        run = self.run
        barrier = Barrier.open(tick, run.robot_ids, self.agents.lost, time.monotonic(), run.scn.tick_timeout_s)
        while not barrier.complete() and not self.stop:
            item = self.cmds.recv(barrier.wait_s(time.monotonic()))
            if item is None:
                self.service()
                barrier.forget(self.agents.lost)
                if barrier.expired(time.monotonic()):
                    break
                continue
            if rid := self._command_of(item, tick, 0):
                barrier.offer(rid, VelocityCommand(item[1].v_mps, item[1].w_radps))
        for rid in barrier.late():
            self.publish([self.run.emit("late-command", rid, f"no command for tick {tick}: zero command applied")])
            if rid not in self.silent:  # the first tick of a silence: the agent is there, and does not answer
                self.silent.add(rid)
                self.publish([self.run.emit("agent-silent", rid, f"no command for tick {tick} within "
                                            f"{self.run.scn.tick_timeout_s:g} s: robot held until it answers")])
        self.silent.difference_update(barrier.got)
        return barrier.got

    def _command_of(self, item: tuple, tick: int, slack: int) -> str:
        """The robot a received command is for (from its key), or '' when it is not usable
        (``world.barrier.admit``: forged, broken, stale or far off: dropped, counted)."""
        key, msg, _ = item
        if not isinstance(msg, Command):
            return ""
        rid = keys.robot_of(key)
        verdict = admit(rid, msg, self.run.robot_ids, tick, slack)
        if verdict == "foreign":
            self.foreign += 1
            self.ratelog.warning("foreign", "dropped command #%d on %s: robot %s, tick %d (now %d)", self.foreign,
                                 key, repr(msg.robot_id), msg.tick, tick)
        elif verdict == "stale":
            self.stale += 1
            log.debug("stale command on %s: tick %d (now %d), too late to act on", key, msg.tick, tick)
        return rid if verdict == "use" else ""

    def collect_realtime(self, tick: int) -> dict[str, VelocityCommand]:
        """Latest command per robot, aged on the world's own clock (``world.barrier.Watchdog``)."""
        fresh = set()
        for item in self.cmds.drain():
            rid = self._command_of(item, tick, self.watchdog.stale_after)
            if rid and rid not in self.agents.lost:
                self.watchdog.offer(rid, tick, VelocityCommand(item[1].v_mps, item[1].w_radps))
                if item[1].tick == tick:
                    fresh.add(rid)
        for r in self.run.robot_ids:
            if r not in fresh and r not in self.agents.lost:
                self.late_commands += 1
                self.late_by[r] = self.late_by.get(r, 0) + 1
                sec = int(tick * self.run.scn.dt_s)
                self.late_at[sec] = self.late_at.get(sec, 0) + 1
        out, silent = self.watchdog.commands(tick, self.run.robot_ids)
        for rid in silent:
            self.publish([self.run.emit("agent-silent", rid, f"no fresh command for {STALE_S:g} s: robot held until "
                                        "it answers")])
        return out

    def _keep_time(self, slack_s: float) -> None:
        """Realtime: sleep to the tick's end; a tick whose work overran its period is missed."""
        if slack_s >= 0.0:
            time.sleep(slack_s)
            return
        self.missed_ticks += 1
        self.max_overrun_s = max(self.max_overrun_s, -slack_s)

    def loop(self) -> None:
        """Run ticks until the run ends or a stop signal arrives."""
        run = self.run
        self.publish([run.start_event(self.opts.clock)])
        next_t = next_log = time.monotonic()
        # Realtime: tick 0 is collected as in lockstep (every agent's answer, or the tick timeout). A fleet's
        # first answers are its dearest (every route on the bus is new: at N = 60 commands sent 40-60 ms into
        # the first tick reached the world after it), and tick 0 is when every process pays them at once.
        first = True
        while not self.stop:
            if time.monotonic() >= next_log:  # a sign of life in the log every 5 s of wall time
                next_log += PROGRESS_LOG_S
                log.info("tick %d, t = %.1f s sim, faults %d", run.tick, run.tick * run.scn.dt_s, run.faults)
            self.service()
            group = run.tick_group()
            self.publish(group.messages)
            if self.opts.clock == "lockstep":
                cmds = self.collect_lockstep(run.tick)
            elif first:  # realtime: the clock starts once every agent has answered its first tick
                first = False
                cmds = self.collect_lockstep(run.tick)
                for rid, cmd in cmds.items():
                    self.watchdog.offer(rid, run.tick, cmd)
                next_t = time.monotonic()
            else:
                next_t += run.scn.dt_s
                self._keep_time(next_t - time.monotonic())
                cmds = self.collect_realtime(run.tick)
            if group.final:
                break
            run.advance(cmds)
        self.publish([run.end_event()])

    def close(self) -> None:
        self.token.undeclare()
        for part in (self.presence, self.configs, self.requests, self.cmds, self.pubs):
            part.close()


def make_run(scn: Scenario, opts: WorldOptions, ns: str, stop: StopFlag | None = None) -> WorldRun:
    """The run coordinator of ``opts.backend`` (arcos: every robot's link is up when it returns).

    Raises:
        FleetError: an unknown backend, arcos on the lockstep clock, a bad ``--robot`` spec,
            an unreachable robot, or a stop signal while connecting.
    """
    clock_for(opts.backend, opts.clock, opts.clock)  # arcos and bridges: realtime only
    if opts.backend == "sim":
        return WorldRun(scn, opts.seed, ns)
    if opts.backend == "arcos":
        from arcos.links import start_arcos_run  # threads and sockets only when asked for

        return start_arcos_run(scn, opts.seed, ns, opts.robots, opts.link_timeout_s, stop=stop)
    if opts.backend == "bridges":  # one `fleet bridge` per robot, each on its robot's host
        from arcos.remote import BridgesRun
        from fleet.bridge import BusReadings

        ids = tuple(r.id for r in scn.robots)
        return BridgesRun(scn, opts.seed, ns, BusReadings(ns, ids))
    raise FleetError(f"unknown world backend {opts.backend!r}; expected sim, arcos or bridges")


def run_world(scn: Scenario, bus: BusOptions, opts: WorldOptions, stop: StopFlag) -> dict[str, object]:
    """Run the world process until the run ends; returns the world's summary."""
    run = make_run(scn, opts, bus.ns, stop)
    try:
        return _run_world(run, bus, opts, stop)
    finally:
        close = getattr(run, "close", None)  # arcos: E-STOP and CLOSE every robot
        if close is not None:
            close()


def _run_world(run: WorldRun, bus: BusOptions, opts: WorldOptions, stop: StopFlag) -> dict[str, object]:
    loop_s = 0.0
    # realtime, before it listens: the first switch must not import inside a tick, nor a config query wait on
    # the import. A lockstep tick waits for the world however long it takes, so there the solver is imported
    # by the first switch, if any: about 1 s of CPU that most runs never need.
    if opts.clock == "realtime":
        formation.preload()
    with open_session(bus) as session:
        where = ", ".join(bus.listen) if bus.listen else "connected to " + ", ".join(bus.connect)
        log.info("world %s (%s, %s clock) on %s, namespace %s", run.scn.name, opts.backend, opts.clock, where, bus.ns)
        shell = WorldShell(session, run, opts, stop)
        if (attach := getattr(run, "attach", None)) is not None:  # bridges: subscribe to their readings
            attach(session)
        if opts.ready_file:
            Path(opts.ready_file).write_text(json.dumps({"endpoint": where, "ns": bus.ns}) + "\n")
        try:
            shell.wait_ready()
            t0 = time.perf_counter()
            shell.loop()
            loop_s = time.perf_counter() - t0
            time.sleep(0.2)  # let the last messages leave before the session closes
        finally:
            shell.close()
    out = run.summary()
    out["bad_messages"] = shell.cmds.bad + shell.requests.bad + shell.foreign
    out["stale_commands"] = shell.stale  # a robot's own answers too old to act on: late, not bad
    out["refused_returns"] = shell.agents.refused  # agent tokens back without a fresh config query
    out["clock"] = opts.clock
    if opts.clock == "realtime":
        out["realtime"] = {"late_commands": shell.late_commands, "missed_ticks": shell.missed_ticks,
                           "max_overrun_s": round(shell.max_overrun_s, 4), "late_by_robot": shell.late_by,
                           "late_by_second": {str(k): v for k, v in sorted(shell.late_at.items())}}
    out["loop_wall_s"] = round(loop_s, 4)
    out["ticks_per_s"] = round(run.tick / loop_s, 1) if loop_s > 0 else 0.0
    out["interrupted"] = bool(stop)
    if not out["end_reason"]:
        out["end_reason"] = "interrupted" if stop else "stopped"
    return out
