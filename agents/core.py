"""One agent's per-tick step: the framework every controller runs in, the pure function both the
process and replay call.

``agent_step(state, inputs, cfg)`` turns what the agent received for one tick (its own pose and
sonar, the other robots' broadcast poses, the formation in force) into its Command, its AgentState
report and its controller's decision. The framework decides the role the robot has now (after a
leader succession the successor leads), the idle cases, and which controller answers; the
controller (agents/contract.py) decides the command. No I/O, no clock: the same inputs always give
the same bytes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import msgspec
import numpy as np

from agents.builtin import BUILTIN_FOLLOWER, BUILTIN_LEADER
from agents.contract import Context, Controller, Decision, Observation, SlotTarget, TickInputs
from fleetmath.formations import slot_motion
from schemas.config import AgentConfig
from schemas.messages import AgentInputs, AgentState, Command, Formation, Pose, SonarScan, SquadFormations, Tick

__all__ = ["AgentCoreState", "RoleControllers", "TickAssembler", "TickInputs", "agent_step", "builtin_controllers",
           "context", "controller_rng",
           "initial_state", "role_now"]


def controller_rng(seed: int, robot_id: str, role: str) -> np.random.Generator:
    """The seeded generator a controller of ``robot_id`` in ``role`` is handed (its only randomness):
    the same run seed, robot and role always give the same draws, on every machine."""
    words = [seed & 0xFFFFFFFF, seed >> 32 & 0xFFFFFFFF, *(robot_id + "/" + role).encode()]
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(words)))


class RoleControllers(NamedTuple):
    """The controller (and its context) this agent runs as leader and as follower."""

    leader: tuple[Controller, Context]
    follower: tuple[Controller, Context]

    def of(self, role: str) -> tuple[Controller, Context]:
        return self.leader if role == "leader" else self.follower


def builtin_controllers(cfg: AgentConfig) -> RoleControllers:
    """The built-in controllers, as the scenario's [leader] and [follower] parameters configure them."""
    return RoleControllers(leader=(BUILTIN_LEADER, context(cfg, "leader", cfg.leader)),
                           follower=(BUILTIN_FOLLOWER, context(cfg, "follower", cfg.follower)))


def context(cfg: AgentConfig, role: str, params: Any) -> Context:
    """The context a controller of this agent gets in ``role``, with its decoded ``params``."""
    return Context(cfg.robot_id, role, params, controller_rng(cfg.seed, cfg.robot_id, role), cfg)


class AgentCoreState(NamedTuple):
    """An agent's core state: the role its controller state is for, that state, and the controllers."""

    role: str
    inner: Any
    controllers: RoleControllers


def initial_state(cfg: AgentConfig, controllers: RoleControllers | None = None) -> AgentCoreState:
    """A fresh core state for the agent's role (built-in controllers unless others are given)."""
    ctrls = controllers or builtin_controllers(cfg)
    ctrl, ctx = ctrls.of(cfg.role)
    return AgentCoreState(cfg.role, ctrl.start(ctx, None), ctrls)


def _idle(inp: TickInputs, cfg: AgentConfig, why: str) -> tuple[Command, AgentState, Decision | None]:
    cmd = Command(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, v_mps=0.0, w_radps=0.0)
    st = AgentState(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, role=cfg.role, behaviour=why)
    return cmd, st, None


def role_now(inp: TickInputs, cfg: AgentConfig) -> tuple[AgentConfig, str]:
    """This agent's config for the tick, with the role and leader of the formation in force.

    The world names the leader in every Formation; after a leader succession the successor
    finds its own id there and leads, the others follow it. Returns (config, leader id).
    """
    leader_id = inp.formation.leader_id if inp.formation is not None else cfg.leader_id
    role = "leader" if leader_id == cfg.robot_id else "follower"
    if role == cfg.role and leader_id == cfg.leader_id:
        return cfg, leader_id
    return msgspec.structs.replace(cfg, role=role, leader_id=leader_id), leader_id


def _core_for(state: AgentCoreState, cfg: AgentConfig, inp: TickInputs) -> AgentCoreState:
    """The core state for the role now: a robot that takes another role starts that role's controller
    with this tick's inputs (a follower that takes over leads on from the mission's next waypoint)."""
    if state.role == cfg.role:
        return state
    ctrl, ctx = state.controllers.of(cfg.role)
    return AgentCoreState(cfg.role, ctrl.start(ctx, inp), state.controllers)


def agent_step(
    state: AgentCoreState, inp: TickInputs, cfg: AgentConfig
) -> tuple[AgentCoreState, Command, AgentState, Decision | None]:
    """Step the agent's core for one tick.

    Args:
        state: the core state from the previous tick (``initial_state`` at start).
        inp: this tick's inputs.
        cfg: the agent's configuration (from the world).

    Returns:
        New state, the velocity command for ``inp.tick``, the state report, and the controller's
        decision (None when the agent idled: no controller ran).
    """
    cfg, _leader = role_now(inp, cfg)
    state = _core_for(state, cfg, inp)
    poses = {p.robot_id: p for p in inp.poses}
    own = poses.get(cfg.robot_id)
    if own is None:
        return state, *_idle(inp, cfg, "idle")
    slot = None
    leader = own
    if cfg.role == "follower":
        found = poses.get(cfg.leader_id)
        if found is None or inp.formation is None or all(s.robot_id != cfg.robot_id for s in inp.formation.slots):
            return state, *_idle(inp, cfg, "idle")
        leader = found
        slot = SlotTarget(*slot_motion(inp.formation, cfg.robot_id, inp.t_ns))
    obs = Observation(
        tick=inp.tick, t_s=inp.t_ns / 1e9, dt_s=cfg.dt_s, robot_id=cfg.robot_id, role=cfg.role,
        leader_id=cfg.leader_id, own=own, leader=leader,
        others=tuple(p for p in inp.poses if p.robot_id != cfg.robot_id), sonar=inp.sonar,
        formation=inp.formation, slot=slot, config=cfg, inputs=inp)
    ctrl, ctx = state.controllers.of(cfg.role)
    inner, d = ctrl.step(ctx, state.inner, obs)
    st = AgentState(
        tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, role=cfg.role, behaviour=d.behaviour,
        formation_error_m=d.formation_error_m, nearest_obstacle_m=d.nearest_obstacle_m,
        goal_distance_m=d.goal_distance_m, shell_active=d.shell_active, filter_active=d.filter_active,
    )
    cmd = Command(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, v_mps=d.v_mps, w_radps=d.w_radps)
    return AgentCoreState(cfg.role, inner, state.controllers), cmd, st, d


WINDOW_TICKS = 64
"""An agent keeps inputs of at most this many ticks ahead of the last one it answered; a message
for a tick beyond (or before) that window is dropped and counted, so a forged tick stream cannot
grow an agent's memory. It also remembers the frames of the last this many ticks it answered (and
its runner the states before them), to answer one of them again (``TickAssembler.take_rewind``)."""
GAP_FRAMES = 3
"""Frames held past a missing next tick that make the assembler go on from the earliest of them."""


class TickAssembler:
    """Gathers one agent's inputs per tick from messages arriving in any order.

    A tick is complete when this agent's input frame (AgentInputs) and the Formation it names
    have arrived; or, from the per-robot channels (logs recorded before frames), its Tick
    marker, a pose of every robot it lists, this agent's sonar scan and the Formation. Pure bookkeeping, no I/O: the
    agent process and replay both use it. It holds bounded state (``WINDOW_TICKS``) and never
    raises on what it is given: messages out of the window or of robots the run does not have
    are dropped and counted in ``dropped``.

    It follows the world's frames, not the first ones to arrive. A frame for a tick already answered
    that differs from the one answered (frames for ticks ahead that someone else published pushed
    the agent on, and the world's own frame for that tick comes now) is answered again
    (``rewinds``): ``take_rewind`` tells the runner to go back to its state before that tick. And
    when ``GAP_FRAMES`` frames wait behind a next tick that has not come, it goes on from the
    earliest of them (``gaps``), so frames published for a past tick cannot hold it either.
    """

    def __init__(self, robot_id: str, robots: tuple[str, ...], squad: str = "") -> None:
        self.robot_id = robot_id
        self.robots = robots
        self.squad = squad  # in a world of squads: whose formation (of a SquadFormations) is this agent's
        self.ticks: dict[int, Tick] = {}
        self.poses: dict[int, dict[str, Pose]] = {}
        self.sonars: dict[int, SonarScan] = {}
        self.formations: dict[int, Formation] = {}
        self.frames: dict[int, AgentInputs] = {}
        self.answered: dict[int, AgentInputs] = {}  # the frames of the last WINDOW_TICKS ticks answered
        self.done = -1
        self.dropped = 0
        self.rewinds = self.gaps = 0
        self._rewind = -1  # the tick answered again: the runner goes back to its state before it

    def _admit(self, tick: int, table: dict) -> bool:
        """Whether a message for ``tick`` may be kept in ``table``."""
        if self.done >= 0:
            ok = self.done < tick <= self.done + WINDOW_TICKS
        else:  # before the first answered tick: any tick, but no more than a window's worth
            ok = tick >= 0 and (tick in table or len(table) < WINDOW_TICKS)
        if not ok:
            self.dropped += 1
        return ok

    def _keep_formation(self, msg: Formation) -> None:
        if msg.tick >= 0 and (self.done < 0 or msg.tick <= self.done + WINDOW_TICKS):
            self.formations[msg.tick] = msg
            while len(self.formations) > WINDOW_TICKS:
                del self.formations[min(self.formations)]
        else:
            self.dropped += 1

    def _keep_frame(self, msg: AgentInputs) -> None:
        """Keep this agent's frame; one about another robot, or holding a pose of a robot the run
        lacks or of another tick, is dropped and counted."""
        ok = msg.robot_id == self.robot_id and msg.sonar.robot_id == self.robot_id and msg.sonar.tick == msg.tick \
            and all(p.robot_id in self.robots and p.tick == msg.tick for p in msg.poses)
        if not ok:
            self.dropped += 1
        elif 0 <= msg.tick <= self.done:
            self._again(msg)
        elif msg.tick < 0:
            self.dropped += 1
        else:
            self._hold(msg)

    def _again(self, msg: AgentInputs) -> None:
        """A frame for an answered tick: dropped as a straggler when it is the one answered, else answered
        again (the runner goes back to its state before that tick)."""
        if self.answered.get(msg.tick) == msg:
            self.dropped += 1
            return
        self.rewinds += 1
        for table in (self.answered, self.frames):
            for k in [k for k in table if k >= msg.tick]:
                del table[k]
        self._rewind = msg.tick if self._rewind < 0 else min(self._rewind, msg.tick)
        self.done = msg.tick - 1
        self.frames[msg.tick] = msg

    def _hold(self, msg: AgentInputs) -> None:
        """A frame for a tick ahead: held, at most ``WINDOW_TICKS`` of them (the farthest ahead go first)."""
        self.frames[msg.tick] = msg
        if len(self.frames) > WINDOW_TICKS:
            del self.frames[max(self.frames)]
            self.dropped += 1

    def take_rewind(self) -> int:
        """The tick the last ``add`` went back to answer again (-1: none); asked once."""
        tick, self._rewind = self._rewind, -1
        return tick

    def _keep_squads(self, msg: SquadFormations) -> None:
        """Every squad's formations: this agent's squad's is kept under the message's tick (the one a
        Tick names); one without this agent's squad is dropped."""
        own = next((sf.formation for sf in msg.squads if sf.squad == self.squad), None)
        if own is None:
            self.dropped += 1
        else:
            self._keep_formation(msgspec.structs.replace(own, tick=msg.tick))

    def add(self, msg: object) -> list[tuple[TickInputs, bool]]:
        """Take one message; returns the ticks it completed, in order, as (inputs, final)."""
        if isinstance(msg, AgentInputs):
            self._keep_frame(msg)
        elif isinstance(msg, Pose):
            if msg.robot_id in self.robots and self._admit(msg.tick, self.poses):
                self.poses.setdefault(msg.tick, {})[msg.robot_id] = msg
        elif isinstance(msg, SonarScan):
            if msg.robot_id == self.robot_id and self._admit(msg.tick, self.sonars):
                self.sonars[msg.tick] = msg
        elif isinstance(msg, Formation):
            self._keep_formation(msg)
        elif isinstance(msg, SquadFormations):
            self._keep_squads(msg)
        elif isinstance(msg, Tick) and self._admit(msg.tick, self.ticks):
            self.ticks[msg.tick] = msg
        out = []
        while (got := self._complete(self._next())) is not None:
            out.append(got)
        return out

    def missing_formation(self) -> tuple[int, int]:
        """(formation tick, frames held) when the frame to complete next names a formation this assembler
        lacks; (-1, 0) otherwise. The world sends each formation once, when it changes: one that never came
        (a restarted agent whose subscription was not yet routed) holds every later frame."""
        f = self.frames.get(self._next())
        if f is None or f.formation_tick < 0 or f.formation_tick in self.formations:
            return -1, 0
        return f.formation_tick, len(self.frames)

    def _next(self) -> int:
        """The tick to complete next: the one after the last answered, or the earliest frame held when
        ``GAP_FRAMES`` of them wait behind a missing one."""
        if self.done < 0:
            return self._first()
        nxt = self.done + 1
        if nxt not in self.frames and nxt not in self.ticks and len(self.frames) >= GAP_FRAMES:
            return min(self.frames)
        return nxt

    def _first(self) -> int:
        """Before the first answered tick: the earliest tick held (-1: none)."""
        return min((*self.ticks, *self.frames), default=-1)

    def _complete(self, tick: int) -> tuple[TickInputs, bool] | None:
        if tick in self.frames:
            return self._complete_frame(self.frames[tick])
        t = self.ticks.get(tick)
        poses = self.poses.get(tick, {})
        if t is None or tick not in self.sonars or any(r not in poses for r in t.robots):
            return None
        formation = self.formations.get(t.formation_tick)
        if t.formation_tick >= 0 and formation is None:
            return None
        inp = TickInputs(tick=tick, t_ns=t.t_ns, poses=tuple(poses[r] for r in t.robots),
                         sonar=self.sonars.pop(tick), formation=formation)
        self.ticks.pop(tick, None)
        self.poses.pop(tick, None)
        for old in [k for k in self.formations if k < t.formation_tick]:
            del self.formations[old]
        self.done = tick
        self._forget_before(tick)
        return inp, t.final

    def _complete_frame(self, f: AgentInputs) -> tuple[TickInputs, bool] | None:
        formation = self.formations.get(f.formation_tick)
        if f.formation_tick >= 0 and formation is None:
            return None
        inp = TickInputs(tick=f.tick, t_ns=f.t_ns, poses=f.poses, sonar=f.sonar, formation=formation)
        for old in [k for k in self.formations if k < f.formation_tick]:
            del self.formations[old]
        if self.done >= 0 and f.tick != self.done + 1:
            self.gaps += 1
        self.done = f.tick
        self._forget_before(f.tick)
        self.answered[f.tick] = f
        while len(self.answered) > WINDOW_TICKS:
            del self.answered[next(iter(self.answered))]  # the oldest (ticks are answered in order)
        return inp, f.final

    def _forget_before(self, tick: int) -> None:
        """Drop what is kept for ticks already answered (stragglers, forgeries)."""
        for table in (self.ticks, self.poses, self.sonars, self.frames):
            for old in [k for k in table if k <= tick]:
                del table[old]
