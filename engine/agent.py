"""One agent's runner: its config, controllers, core state and input assembler; messages in, outputs out.

The agent process (nodes/agent.py), ``replay check`` and the lockstep engine all feed an agent
through this class, so an agent answers the same messages with the same bytes whoever feeds it.
Pure bookkeeping: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, NamedTuple

from agents.core import WINDOW_TICKS, AgentCoreState, TickAssembler, TickInputs, agent_step, initial_state
from pioneer_fleet.registry import role_controllers
from schemas import keys
from schemas.config import AgentConfig
from schemas.messages import (
    AgentInputs,
    AgentState,
    Command,
    ControllerReport,
    Formation,
    NamedValue,
    Pose,
    Slot,
    SonarScan,
    SquadFormation,
    SquadFormations,
    Stamped,
)

__all__ = ["AgentRunner", "Answer"]


class Answer(NamedTuple):
    """An agent's outputs for one tick (``values``: its controller's report, when it has one)."""

    tick: int
    cmd: Command
    report: AgentState
    values: ControllerReport | None = None


class AgentRunner:
    """One agent core with its assembler (``feed(message) -> answers``).

    Raises (on construction):
        ControllerError: a controller the config names cannot be found or configured.
    """

    def __init__(self, cfg: AgentConfig, ns: str) -> None:
        self.cfg = cfg
        self.ns = ns
        self.cmd_key = keys.cmd_key(ns, cfg.robot_id)
        self.state_key = keys.state_key(ns, cfg.robot_id)
        self.report_key = keys.report_key(ns, cfg.robot_id)
        self.controllers = role_controllers(cfg)
        self.core: AgentCoreState = initial_state(cfg, self.controllers)
        self.assembler = TickAssembler(cfg.robot_id, cfg.robots, cfg.squad)
        # tick -> (core state, controllers' generator states) before that tick was answered, the last
        # WINDOW_TICKS of them, to answer a tick again (TickAssembler.take_rewind)
        self.checkpoints: dict[int, tuple[AgentCoreState, tuple[Any, ...]]] = {}
        self.forgotten = -1  # the latest tick whose checkpoint is gone
        self.rebases = 0  # ticks answered again from a fresh core: their checkpoint was gone

    @property
    def robot_id(self) -> str:
        return self.cfg.robot_id

    @property
    def state(self) -> Any:
        """The controller's own state (for the built-ins: a LeaderState or FollowerState)."""
        return self.core.inner

    @property
    def dropped(self) -> int:
        """Messages the assembler dropped (out of its window, or of robots the run lacks)."""
        return self.assembler.dropped

    def restart(self) -> None:
        """A restarted agent process: a fresh core and a fresh assembler."""
        self.reset_core()
        self.assembler = TickAssembler(self.cfg.robot_id, self.cfg.robots, self.cfg.squad)

    def reset_core(self) -> None:
        """A fresh core (the assembler keeps what it holds): its controllers start again, their
        random generators too, as in a new process."""
        self.controllers = role_controllers(self.cfg)
        self.core = initial_state(self.cfg, self.controllers)
        self.checkpoints.clear()

    def _generators(self) -> tuple[Any, ...]:
        return tuple(ctx.rng.bit_generator.state for _ctrl, ctx in self.controllers)

    def rewind(self, tick: int) -> None:
        """Go back to the state before ``tick`` was answered: the checkpoint of the first tick answered at or
        after it (nothing between was answered). Past the checkpoints kept: a fresh core."""
        later = [k for k in self.checkpoints if k >= tick]
        if tick <= self.forgotten or not later:
            self.rebases += 1
            self.reset_core()
            return
        self.core, gens = self.checkpoints[later[0]]
        for (_ctrl, ctx), st in zip(self.controllers, gens, strict=True):
            ctx.rng.bit_generator.state = st
        for k in later:
            del self.checkpoints[k]

    def inputs(self, msg: object) -> list[TickInputs]:
        """The ticks ``msg`` completes, in order (not yet answered)."""
        done = [inp for inp, _final in self.assembler.add(msg)]
        if (tick := self.assembler.take_rewind()) >= 0:
            self.rewind(tick)
        return done

    def step(self, inp: TickInputs) -> Answer:
        """Answer one tick's inputs: the core steps."""
        self.checkpoints[inp.tick] = (self.core, self._generators())
        while len(self.checkpoints) > WINDOW_TICKS:
            self.forgotten = next(iter(self.checkpoints))  # the oldest (answered in order)
            del self.checkpoints[self.forgotten]
        self.core, cmd, report, decision = agent_step(self.core, inp, self.cfg)
        values = None
        if decision is not None and decision.values:
            ctrl, _ctx = self.controllers.of(report.role)
            values = ControllerReport(tick=inp.tick, t_ns=inp.t_ns, robot_id=self.cfg.robot_id, controller=ctrl.name,
                                      values=tuple(NamedValue(name=k, value=v) for k, v in decision.values.items()))
        return Answer(inp.tick, cmd, report, values)

    def feed(self, msg: object) -> list[Answer]:
        """Take one message; the answers to every tick it completes."""
        return [self.step(inp) for inp in self.inputs(msg)]

    def feed_all(self, msgs: Iterable[object]) -> list[Answer]:
        """``feed`` each message in turn."""
        return [a for m in msgs for a in self.feed(m)]

    def keyed(self, ans: Answer) -> list[tuple[str, Stamped]]:
        """An answer as the (key, message) pairs the agent publishes."""
        out: list[tuple[str, Stamped]] = [(self.cmd_key, ans.cmd), (self.state_key, ans.report)]
        if ans.values is not None:
            out.append((self.report_key, ans.values))
        return out


WARM_UP_TICKS = 5


def _warm_frames(cfg: AgentConfig) -> list[object]:
    """Made-up messages: the formation in force (a column behind the leader), then input frames of the
    column driving toward the goal with a wall 1.5 m off to the left in the sonar; nothing of a real run."""
    dx, dy = cfg.goal.x_m, cfg.goal.y_m
    d = max(1e-9, math.hypot(dx, dy))
    ux, uy = dx / d, dy / d
    column = (cfg.leader_id, *[r for r in (cfg.squad_robots or cfg.robots) if r != cfg.leader_id])
    slots = tuple(Slot(robot_id=rid, forward_m=-float(i), left_m=0.0, from_forward_m=-float(i), from_left_m=0.0)
                  for i, rid in enumerate(column) if i)
    formation = Formation(tick=0, t_ns=0, name="line", leader_id=cfg.leader_id, slots=slots)
    out: list[object] = [SquadFormations(tick=0, t_ns=0, squads=(SquadFormation(squad=cfg.squad,
                                                                                 formation=formation),))
                         if cfg.squad else formation]
    for t in range(WARM_UP_TICKS):
        t_ns = round(t * cfg.dt_s * 1e9)
        s = 0.1 * t
        poses = tuple(Pose(tick=t, t_ns=t_ns, robot_id=rid, x_m=(s - i) * ux, y_m=(s - i) * uy,
                           theta_rad=0.0, v_mps=0.1 if t else 0.0, w_radps=0.0) for i, rid in enumerate(column))
        ranges = tuple(1.5 if 1 <= k <= 3 else 5.0 for k in range(16))
        out.append(AgentInputs(tick=t, t_ns=t_ns, robot_id=cfg.robot_id, dt_s=cfg.dt_s, poses=poses,
                               formation_tick=0, sonar=SonarScan(tick=t, t_ns=t_ns, robot_id=cfg.robot_id,
                                                                 ranges_m=ranges)))
    return out


def warm_up(cfg: AgentConfig, ns: str) -> int:
    """Step a scratch agent of ``cfg`` over a few made-up ticks and encode its answers; returns how many.

    For a process about to join a realtime run: the first tick of a fresh process costs far more than the
    rest (modules imported on first use, numpy's and msgspec's first calls, the leader's first map and plan),
    and a fleet whose agents all pay it on the same tick misses its deadline. The scratch agent has its
    own controllers and generators and is thrown away: the real one is untouched.
    """
    from schemas.codec import encode

    scratch = AgentRunner(cfg, ns)
    n = 0
    for frame in _warm_frames(cfg):
        for ans in scratch.feed(frame):
            for _key, msg in scratch.keyed(ans):
                encode(msg)
            n += 1
    return n
