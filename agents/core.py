"""One agent's per-tick step, role-dispatched: the pure function both the process and replay call.

``agent_step(state, inputs, cfg)`` turns what the agent received for one tick (its own pose
and sonar, the other robots' broadcast poses, the formation in force) into its Command and
its AgentState report. No I/O, no clock: the same inputs always give the same bytes.
"""

from __future__ import annotations

from typing import cast

import msgspec

from agents.follower import FollowerState, follower_step, initial_follower_state
from agents.leader import LeaderState, initial_leader_state, leader_step
from fleetmath import trig
from fleetmath.formations import governor_slots, slot_motion
from schemas.config import AgentConfig
from schemas.messages import AgentInputs, AgentState, Command, Formation, Pose, SonarScan, SquadFormations, Tick


class TickInputs(msgspec.Struct, frozen=True, kw_only=True):
    """Everything an agent uses for one tick (the replay feeds the recorded ones)."""

    tick: int
    t_ns: int
    poses: tuple[Pose, ...]
    sonar: SonarScan
    formation: Formation | None = None


AgentCoreState = LeaderState | FollowerState


def initial_state(cfg: AgentConfig) -> AgentCoreState:
    """A fresh core state for the agent's role."""
    return initial_leader_state() if cfg.role == "leader" else initial_follower_state()


def _idle(inp: TickInputs, cfg: AgentConfig, why: str) -> tuple[Command, AgentState]:
    cmd = Command(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, v_mps=0.0, w_radps=0.0)
    st = AgentState(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, role=cfg.role, behaviour=why)
    return cmd, st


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
    """The core state for the role now: a follower that takes over starts a leader's state at the
    mission's next waypoint (from the Formation); a leader that rejoins as follower starts afresh."""
    if cfg.role == "leader" and not isinstance(state, LeaderState):
        wp = inp.formation.mission_waypoint if inp.formation is not None else 0
        return msgspec.structs.replace(initial_leader_state(), waypoint=min(wp, len(cfg.waypoints)))
    if cfg.role == "follower" and not isinstance(state, FollowerState):
        return initial_follower_state()
    return state


def _followers_behind(own: Pose, inp: TickInputs, cfg: AgentConfig) -> tuple[Pose, ...]:
    """The robots whose sonar echoes the leader masks: its formation's followers, unless one is
    ahead of it (more than a body radius, as after a succession from the back of the formation).
    Any other robot (a lost one held stopped, a follower in the way) stays an obstacle to the APF."""
    members = {sl.robot_id for sl in inp.formation.slots} if inp.formation else set(cfg.robots)
    c, s = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    return tuple(p for p in inp.poses if p.robot_id != cfg.robot_id and p.robot_id in members
                 and c * (p.x_m - own.x_m) + s * (p.y_m - own.y_m) < cfg.robot_radius_m)


def agent_step(
    state: AgentCoreState, inp: TickInputs, cfg: AgentConfig
) -> tuple[AgentCoreState, Command, AgentState]:
    """Step the agent's core for one tick.

    Args:
        state: the core state from the previous tick (``initial_state`` at start).
        inp: this tick's inputs.
        cfg: the agent's configuration (from the world).

    Returns:
        New state, the velocity command for ``inp.tick`` and the state report.
    """
    cfg, _leader = role_now(inp, cfg)
    state = _core_for(state, cfg, inp)
    poses = {p.robot_id: p for p in inp.poses}
    own = poses.get(cfg.robot_id)
    t_s = inp.t_ns / 1e9
    if own is None:
        cmd, st = _idle(inp, cfg, "idle")
        return state, cmd, st
    if cfg.role == "leader":
        slots = governor_slots(inp.formation) if inp.formation else ()
        others = _followers_behind(own, inp, cfg)
        traffic = tuple(p for p in inp.poses if p.robot_id not in cfg.squad_robots) if cfg.squad_robots else ()
        new, v, w, info = leader_step(cast(LeaderState, state), t_s, cfg.dt_s, own, inp.sonar, slots, cfg, others,
                                      traffic)
        st = AgentState(
            tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, role=cfg.role, behaviour=info.behaviour,
            nearest_obstacle_m=info.nearest_obstacle_m, goal_distance_m=info.goal_distance_m,
        )
    else:
        leader = poses.get(cfg.leader_id)
        if leader is None or inp.formation is None or all(s.robot_id != cfg.robot_id for s in inp.formation.slots):
            cmd, st = _idle(inp, cfg, "idle")
            return state, cmd, st
        slot = slot_motion(inp.formation, cfg.robot_id, inp.t_ns)
        others = tuple(p for p in inp.poses if p.robot_id != cfg.robot_id)
        new, v, w, finfo = follower_step(
            cast(FollowerState, state), t_s, cfg.dt_s, own, leader, others, inp.sonar, slot, cfg)
        st = AgentState(
            tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, role=cfg.role, behaviour=finfo.behaviour,
            formation_error_m=finfo.formation_error_m, nearest_obstacle_m=finfo.nearest_obstacle_m,
            shell_active=finfo.shell_active, filter_active=finfo.filter_active,
        )
    cmd = Command(tick=inp.tick, t_ns=inp.t_ns, robot_id=cfg.robot_id, v_mps=v, w_radps=w)
    return new, cmd, st


WINDOW_TICKS = 64
"""An agent keeps inputs of at most this many ticks ahead of the last one it answered; a message
for a tick beyond (or before) that window is dropped and counted, so a forged tick stream cannot
grow an agent's memory."""


class TickAssembler:
    """Gathers one agent's inputs per tick from messages arriving in any order.

    A tick is complete when this agent's input frame (AgentInputs) and the Formation it names
    have arrived; or, from the per-robot channels (logs recorded before frames), its Tick
    marker, a pose of every robot it lists, this agent's sonar scan and the Formation. Pure bookkeeping, no I/O: the
    agent process and replay both use it. It holds bounded state (``WINDOW_TICKS``) and never
    raises on what it is given: messages out of the window or of robots the run does not have
    are dropped and counted in ``dropped``.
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
        self.done = -1
        self.dropped = 0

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
        elif self._admit(msg.tick, self.frames):
            self.frames[msg.tick] = msg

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
        while (got := self._complete(self.done + 1 if self.done >= 0 else self._first())) is not None:
            out.append(got)
        return out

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
        self.done = f.tick
        self._forget_before(f.tick)
        return inp, f.final

    def _forget_before(self, tick: int) -> None:
        """Drop what is kept for ticks already answered (stragglers, forgeries)."""
        for table in (self.ticks, self.poses, self.sonars, self.frames):
            for old in [k for k in table if k <= tick]:
                del table[old]
