"""Agent process shell: fetch config from the world, then per tick: receive, step the core, publish."""

from __future__ import annotations

import logging
import os
import time

from engine.agent import AgentRunner, warm_up
from schemas import keys
from schemas.codec import decode_as
from schemas.config import AgentConfig
from schemas.errors import FleetError, SchemaMismatch
from schemas.messages import AgentInputs, Formation, Pose, SonarScan, SquadFormations
from transport.bus import BusOptions, Inbox, Presence, Publishers, StopFlag, connected, fetch, open_session
from transport.ratelog import RateLimitedLog

log = logging.getLogger("fleet.agent")
WORLD_CHECK_S = 0.2
"""How often an agent checks that its world is still there [s]."""


def get_config(session, ns: str, robot_id: str, timeout_s: float, stop: StopFlag) -> AgentConfig:
    """Ask the world for this agent's configuration until it answers.

    Raises:
        FleetError: no world answered within ``timeout_s``, or it does not know ``robot_id``.
    """
    deadline = time.monotonic() + timeout_s
    while not stop and time.monotonic() < deadline:
        try:
            data = fetch(session, keys.config_key(ns, robot_id), timeout_s=1.0)
        except FleetError as exc:  # the world answered, and refused (an unknown robot id)
            raise FleetError(f"agent {robot_id}: the world refused: {exc}") from None
        if data is not None:
            try:
                return decode_as(data, AgentConfig)
            except SchemaMismatch as exc:
                raise FleetError(f"agent {robot_id}: bad config from the world: {exc}") from None
        time.sleep(0.2)
    raise FleetError(f"agent {robot_id}: no world answered on {keys.config_key(ns, robot_id)} within {timeout_s:.0f} s")


ASK_AFTER_FRAMES = 2
"""Frames held behind a formation never received before the agent asks the world for it again."""
ASK_EVERY_S = 0.5
"""How often, at most, an agent asks for a missing formation [s]."""


class FormationAsk:
    """Asks the world again for a formation the agent's frames name and that never came.

    The world publishes a formation once, when it changes, and it is recorded then; the query's answer is
    those same bytes, not recorded again, so the agent answers as it would have with the message."""

    def __init__(self, session, cfg: AgentConfig, ns: str) -> None:
        self.session, self.ns, self.robot_id = session, ns, cfg.robot_id
        self.type = SquadFormations if cfg.squad else Formation
        self.asked, self.got, self._last = 0, 0, -1e9

    def __call__(self, agent: AgentRunner) -> Formation | SquadFormations | None:
        """The missing formation, when the frames wait for one and it is time to ask; else None."""
        tick, held = agent.assembler.missing_formation()
        now = time.monotonic()
        if tick < 0 or held < ASK_AFTER_FRAMES or now - self._last < ASK_EVERY_S:  # once in a while, whatever
            return None  # tick a frame names (forged frames could name a new one each)
        self._last, self.asked = now, self.asked + 1
        try:
            data = fetch(self.session, keys.formation_query_key(self.ns, tick), timeout_s=ASK_EVERY_S)
            msg = None if data is None else decode_as(data, self.type)
        except (FleetError, SchemaMismatch) as exc:
            log.warning("agent %s: asked the world for the formation of tick %d: %s", self.robot_id, tick, exc)
            return None
        if msg is not None:
            self.got += 1
            log.info("agent %s: the formation of tick %d never came; the world sent it again", self.robot_id, tick)
        return msg


def _closing_lines(agent: AgentRunner, bad: int, foreign: int) -> None:
    """What the agent dropped, and what it answered again: the lines fleet up's summary counts."""
    rid, asm = agent.robot_id, agent.assembler
    if agent.dropped or foreign or bad:
        log.warning("agent %s dropped %d bad, %d out-of-window and %d mislabelled messages", rid, bad, agent.dropped,
                    foreign)
    if asm.rewinds or asm.gaps:  # frames for other ticks than the world's (forged, or lost ones)
        log.warning("agent %s answered %d ticks again (%d from a fresh start) and went past %d missing ticks", rid,
                    asm.rewinds, agent.rebases, asm.gaps)


def _warm_up(cfg: AgentConfig, ns: str) -> None:
    """A scratch agent's few made-up ticks before the token says this one is up (``engine.agent.warm_up``): a
    fresh process's first tick is several times dearer than the next, and a fleet pays it all at once.
    A controller that fails on made-up inputs is only logged: the run's own inputs decide."""
    t0 = time.monotonic()
    try:
        n = warm_up(cfg, ns)
    except Exception as exc:  # a user's controller may not take made-up inputs; the real ones are what count
        log.info("agent %s: warm-up skipped (%s: %s)", cfg.robot_id, type(exc).__name__, exc)
        return
    log.debug("agent %s: warmed up over %d made-up ticks in %.0f ms", cfg.robot_id, n, 1e3 * (time.monotonic() - t0))


def _answer(agent: AgentRunner, pubs: Publishers, msg: object, exit_at_tick: int) -> int:
    """Take one message and publish the answers to every tick it completes; returns how many."""
    n = 0
    for inp in agent.inputs(msg):
        if inp.tick == exit_at_tick:
            log.warning("agent %s: exiting at tick %d (--exit-at-tick)", agent.robot_id, inp.tick)
            os._exit(9)  # no clean-up: the world must notice the loss itself
        for key, out in agent.keyed(agent.step(inp)):
            pubs.put(key, out)
        n += 1
    return n


def run_agent(robot_id: str, bus: BusOptions, stop: StopFlag, config_timeout_s: float = 60.0,
              exit_at_tick: int = -1) -> int:
    """Run one robot's agent until the world's final tick (or the world vanishes). Returns ticks served.

    ``exit_at_tick`` (a test hook, hidden from ``--help``): die, as a killed process does, when the
    inputs of that tick are complete, before answering them.
    """
    ns = bus.ns
    with open_session(bus) as session:
        cfg = get_config(session, ns, robot_id, config_timeout_s, stop)
        # One input frame per tick (its sonar, the poses it needs, the tick) and the formations:
        # the agent's callbacks per tick do not grow with the fleet.
        inbox = Inbox(session, ns, (keys.inputs_key(ns, robot_id), keys.formation_key(ns), keys.squads_key(ns)))
        world = Presence(session, keys.alive_key(ns, "world", "*"))
        pubs = Publishers(session)
        agent = AgentRunner(cfg, ns)
        pubs.declare(agent.cmd_key, agent.state_key, agent.report_key)  # ready before the token says so
        _warm_up(cfg, ns)
        token = session.liveliness().declare_token(keys.alive_key(ns, "agent", robot_id))
        log.info("agent %s up as %s", robot_id, cfg.role)
        # The agent runs until the world's liveliness token goes away (the world leaves after its
        # final tick, or dies), not on a final flag in a message: anyone on the bus could forge that.
        served, foreign, next_check = 0, 0, 0.0
        ratelog = RateLimitedLog(log)  # a flood of forgeries writes a line a second, not one each
        ask = FormationAsk(session, cfg, ns)
        try:
            while not stop:
                item = inbox.recv(0.2)
                if time.monotonic() >= next_check:  # a few times a second, busy or not
                    next_check = time.monotonic() + WORLD_CHECK_S
                    world.poll()
                    if world.seen and (not world.alive or not connected(session, bus)):
                        log.info("agent %s: the world is gone, stopping after %d ticks", robot_id, served)
                        break
                if item is not None:
                    key, msg, _ = item
                    if isinstance(msg, AgentInputs | Pose | SonarScan) and keys.robot_of(key) != msg.robot_id:
                        foreign += 1  # identity comes from the key: a body about another robot is forged
                        ratelog.warning("foreign", "dropped #%d: %s on %s says robot %s", foreign,
                                        type(msg).__name__, key, repr(msg.robot_id))
                        continue
                    served += _answer(agent, pubs, msg, exit_at_tick)
                if (again := ask(agent)) is not None:
                    served += _answer(agent, pubs, again, exit_at_tick)
            _closing_lines(agent, inbox.bad, foreign)
            if ask.asked:
                log.warning("agent %s asked the world %d times for a formation it never received (%d answered)",
                            robot_id, ask.asked, ask.got)
        finally:
            token.undeclare()
            pubs.close()
            world.close()
            inbox.close()
    return served
