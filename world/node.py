"""World process shell: serves configs, publishes each tick, collects commands (lockstep or realtime)."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

from fleet.bus import BusOptions, Inbox, Presence, Publishers, Server, StopFlag, open_session
from schemas import keys
from schemas.codec import encode
from schemas.config import Scenario, agent_config
from schemas.errors import FleetError
from schemas.messages import Command, FormationRequest
from world.run import WorldRun

log = logging.getLogger("fleet.world")
PROGRESS_LOG_S = 5.0
STALE_S = 0.5
"""Realtime: a robot whose agent sent nothing for this long (world clock) is stopped."""


@dataclass(frozen=True)
class WorldOptions:
    """How the world runs, beside the scenario itself."""

    clock: str = "lockstep"
    seed: int = 0
    startup_timeout_s: float = 60.0
    wait_for: tuple[str, ...] = ()  # extra liveliness roles to wait for, e.g. ("recorder",)
    run_info: bytes = b"{}"  # served on the run key: scenario text, seed, clock, versions
    backend: str = "sim"  # "sim": simulated Pioneers; "arcos": robots over ARCOS links (realtime only)
    robots: tuple[str, ...] = ()  # arcos: one "ID=URL" per robot (tcp://HOST:PORT, serial:///dev/X?baud=N)
    link_timeout_s: float = 20.0  # arcos: how long to wait for every robot's first session
    ready_file: str = ""  # written once the session listens, so a launcher starts agents only then


class WorldShell:
    """Zenoh I/O around a WorldRun."""

    def __init__(self, session, run: WorldRun, opts: WorldOptions, stop: StopFlag) -> None:
        ns = run.ns
        self.run, self.opts, self.stop, self.ns = run, opts, stop, ns
        self.pubs = Publishers(session)
        self.cmds = Inbox(session, ns, (keys.all_of(ns, "cmd"),))
        self.requests = Inbox(session, ns, (keys.formation_request_key(ns),))
        self.configs = Server(session, f"{ns}/world/**")
        self.presence = Presence(session, f"{ns}/alive/**")
        self.token = session.liveliness().declare_token(keys.alive_key(ns, "world", "world"))
        self.lost: set[str] = set()
        self._announced: set[str] = set()
        self.latest: dict[str, tuple[int, float, float]] = {}  # realtime: rid -> (tick it arrived in, v, w)
        self.foreign = 0  # commands whose body names another robot than their key, or a tick far off
        self.stale_after = max(1, round(STALE_S / run.scn.dt_s))

    def answer(self, key: str) -> bytes | str | None:
        """A query's reply: bytes, or the text of an error reply (an unknown robot id)."""
        if key == keys.run_key(self.ns):
            return self.opts.run_info
        rid = keys.config_key(self.ns, "")
        if key.startswith(rid):
            try:
                return encode(agent_config(self.run.scn, key[len(rid):]))
            except FleetError as exc:
                log.warning("refused a config query: %s", exc)
                return str(exc)
        return None

    def service(self) -> None:
        """Answer queries, apply formation requests, note agents that vanished."""
        self.configs.serve(self.answer)
        for _key, msg, _ in self.requests.drain():
            if isinstance(msg, FormationRequest):
                self.run.request_formation(msg.name)
        came, went = self.presence.poll()
        for key in went:
            rid = key.rsplit("/", 1)[-1]
            if f"/alive/agent/{rid}" in key and rid not in self.lost:
                self.lost.add(rid)
                self.latest.pop(rid, None)  # held stopped from this tick on, as the event says
                self.run.agent_lost(rid)
                log.warning("agent %s lost (liveliness token gone): robot held stopped", rid)
                self.publish([self.run.event("agent-lost", rid, "liveliness token gone; robot held stopped")])
        for key in came:
            rid = key.rsplit("/", 1)[-1]
            if f"/alive/agent/{rid}" in key and rid in self.lost:
                self.lost.discard(rid)
                self.run.agent_back(rid)
                log.info("agent %s is back: it gets a slot again", rid)
                self.publish([self.run.event("agent-back", rid, "liveliness token back; rejoins the formation")])

    def publish(self, msgs) -> None:
        for key, msg in msgs:
            self.pubs.put(key, msg)

    def wait_ready(self) -> None:
        """Block until every agent (and every extra role asked for) is alive.

        Raises:
            FleetError: they did not all come up within the startup timeout.
        """
        want = {keys.alive_key(self.ns, "agent", r) for r in self.run.robot_ids}
        want |= {keys.alive_key(self.ns, role, role) for role in self.opts.wait_for}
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

    def collect_lockstep(self, tick: int) -> dict[str, tuple[float, float]]:
        """Commands for ``tick`` from every live robot, or zero for those late past the timeout."""
        expected = [r for r in self.run.robot_ids if r not in self.lost]
        got: dict[str, tuple[float, float]] = {}
        deadline = time.monotonic() + self.run.scn.tick_timeout_s
        while len(got) < len(expected) and not self.stop:
            item = self.cmds.recv(min(0.05, max(0.0, deadline - time.monotonic())))
            if item is None:
                self.service()
                expected = [r for r in expected if r not in self.lost]
                if time.monotonic() >= deadline:
                    break
                continue
            rid = self._command_of(item, tick, 0)
            if rid in expected:
                got[rid] = (item[1].v_mps, item[1].w_radps)  # type: ignore[attr-defined]
        late = [r for r in expected if r not in got]
        for rid in late:
            self.publish([self.run.event("late-command", rid, f"no command for tick {tick}: zero command applied")])
        return got

    def _command_of(self, item: tuple, tick: int, slack: int) -> str:
        """The robot a received command is for (from its key), or '' when it is not usable.

        A body naming another robot than its key is forged or broken; a tick farther than
        ``slack`` ticks behind ``tick`` (or any tick ahead) is stale or forged: dropped, counted.
        """
        key, msg, _ = item
        if not isinstance(msg, Command):
            return ""
        rid = keys.robot_of(key)
        if msg.robot_id != rid or rid not in self.run.robot_ids or not tick - slack <= msg.tick <= tick:
            if msg.tick != tick - 1 or msg.robot_id != rid:  # a lockstep straggler of the last tick is normal
                self.foreign += 1
                log.warning("dropped command #%d on %s: robot %r, tick %d (now %d)", self.foreign, key,
                            msg.robot_id, msg.tick, tick)
            return ""
        return rid

    def collect_realtime(self, tick: int) -> dict[str, tuple[float, float]]:
        """Latest command per robot, aged on the world's own clock (the tick it arrived in, not a
        tick its sender wrote); a robot without a fresh one for 0.5 s is stopped."""
        for item in self.cmds.drain():
            rid = self._command_of(item, tick, self.stale_after)
            if rid and rid not in self.lost:
                self.latest[rid] = (tick, item[1].v_mps, item[1].w_radps)
        out: dict[str, tuple[float, float]] = {}
        for rid in self.run.robot_ids:
            arrived, v, w = self.latest.get(rid, (-1, 0.0, 0.0))
            if arrived < 0:
                continue
            if tick - arrived >= self.stale_after:
                del self.latest[rid]
                if v != 0.0 or w != 0.0:
                    self.publish([self.run.event("stale-command", rid,
                                                 f"no fresh command for {STALE_S:g} s: stopped")])
                continue
            out[rid] = (v, w)
        return out

    def loop(self) -> None:
        """Run ticks until the run ends or a stop signal arrives."""
        run = self.run
        self.publish([run.start_event(self.opts.clock)])
        next_t = next_log = time.monotonic()
        while not self.stop:
            if time.monotonic() >= next_log:  # a sign of life in the log every 5 s of wall time
                next_log += PROGRESS_LOG_S
                log.info("tick %d, t = %.1f s sim, faults %d", run.tick, run.tick * run.scn.dt_s, run.faults)
            self.service()
            outs = run.outputs()
            self.publish(outs)
            final = outs[-1][1].final  # type: ignore[attr-defined]
            if self.opts.clock == "lockstep":
                cmds = self.collect_lockstep(run.tick)
            else:
                next_t += run.scn.dt_s
                time.sleep(max(0.0, next_t - time.monotonic()))
                cmds = self.collect_realtime(run.tick)
            if final:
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
    if opts.backend == "sim":
        return WorldRun(scn, opts.seed, ns)
    if opts.backend == "arcos":
        if opts.clock != "realtime":
            raise FleetError("the arcos backend runs on the realtime clock (robots do not wait): drop --clock lockstep")
        from world.arcos.links import start_arcos_run  # threads and sockets only when asked for

        return start_arcos_run(scn, opts.seed, ns, opts.robots, opts.link_timeout_s, stop=stop)
    raise FleetError(f"unknown world backend {opts.backend!r}; expected sim or arcos")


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
    with open_session(bus) as session:
        where = ", ".join(bus.listen) if bus.listen else "connected to " + ", ".join(bus.connect)
        log.info("world %s (%s, %s clock) on %s, namespace %s", run.scn.name, opts.backend, opts.clock, where, bus.ns)
        shell = WorldShell(session, run, opts, stop)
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
    out["clock"] = opts.clock
    out["loop_wall_s"] = round(loop_s, 4)
    out["ticks_per_s"] = round(run.tick / loop_s, 1) if loop_s > 0 else 0.0
    out["interrupted"] = bool(stop)
    if not out["end_reason"]:
        out["end_reason"] = "interrupted" if stop else "stopped"
    return out
