"""Pure run coordinator of the world: what to publish each tick, commands in, metrics, the end.

The world shell (world/node.py) and replay's resim both drive this class, so a run is the
same sequence of messages whoever drives it. No I/O, no clock.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import NamedTuple, Protocol

from fleetmath import trig
from fleetmath.formations import current_offsets
from schemas import keys
from schemas.config import Scenario
from schemas.events import is_fault
from schemas.messages import Event, Formation, Point, Pose, SonarScan, Stamped, Tick, WorldMap
from world import metrics
from world.formation import initial_formation, reform, switch
from world.frames import build_frames
from world.sim import ObstacleSet, WorldState, initial_state, sense, world_step

NS_PER_S = 1_000_000_000


class TickGroup(NamedTuple):
    """One tick's messages, in publishing order, and whether the tick is the run's last."""

    tick: int
    messages: list[tuple[str, Stamped]]
    final: bool


class SensorSource(Protocol):
    """Where a run's sonar readings come from (simulated sensing, ARCOS SIPs, the robots' bridges)."""

    def ranges(self, state: WorldState) -> Sequence[Sequence[float]]:
        """One 16-range row per robot of ``state`` (scenario order)."""
        ...


class SimSensing:
    """Simulated sonar: the map and the other robots ray-cast at the state's poses (``world.sim.sense``)."""

    def __init__(self, scn: Scenario, obstacles: ObstacleSet, seed: int) -> None:
        self.scn, self.obstacles, self.seed = scn, obstacles, seed

    def ranges(self, state: WorldState) -> Sequence[Sequence[float]]:
        return sense(state, self.scn, self.obstacles, self.seed)


class WorldRun:
    """One run of a scenario, tick by tick; readings from ``sensors`` (default: simulated sensing)."""

    def __init__(self, scn: Scenario, seed: int, ns: str, sensors: SensorSource | None = None) -> None:
        self.scn = scn
        self.seed = seed
        self.ns = ns
        self.obstacles = ObstacleSet.from_map(scn.obstacles.circles, scn.obstacles.boxes, scn.obstacles.segments)
        self.sensors: SensorSource = sensors if sensors is not None else SimSensing(scn, self.obstacles, seed)
        self.state: WorldState = initial_state(scn)
        self.formation: Formation = initial_formation(scn)
        self.metrics = metrics.RunMetrics()
        self.dt_ns = round(scn.dt_s * NS_PER_S)
        self.max_ticks = math.ceil(scn.duration_s / scn.dt_s)
        self.settle_ticks = max(1, round(scn.settle_s / scn.dt_s))
        self.window_ticks = max(1, round(10.0 / scn.dt_s))
        self.faults = 0
        self.faults_by_kind: dict[str, int] = {}
        self.pending_switch = ""
        self._schedule_done: set[int] = set()
        self._formation_dirty = True
        self.end_reason = ""
        self.waypoints_passed = 0
        self.lost: set[str] = set()  # robots whose agent is gone: held stopped, out of the formation
        self._slot_ids: list[str] = []  # the followers whose slot errors the metrics hold, in order
        self.intended = scn.formation  # the formation asked for last: a re-forming goes back to it if it can
        self._presence: list[tuple[str, bool]] = []  # (robot, alive) changes to apply at the next tick

    @property
    def tick(self) -> int:
        """The tick about to be published."""
        return self.state.tick

    @property
    def t_ns(self) -> int:
        """Sim time of the current tick [ns]."""
        return self.state.tick * self.dt_ns

    @property
    def robot_ids(self) -> tuple[str, ...]:
        """Robot ids in scenario order."""
        return tuple(r.id for r in self.scn.robots)

    def agent_lost(self, robot_id: str) -> None:
        """Robot ``robot_id``'s agent is gone: from the next published tick it is out of the formation
        (and a lost leader has a successor)."""
        self._presence.append((robot_id, False))

    def agent_back(self, robot_id: str) -> None:
        """A lost agent is back: at the next published tick it gets a slot again (as a follower)."""
        self._presence.append((robot_id, True))

    @property
    def leader_id(self) -> str:
        """The leader now (after a succession, the robot that took over)."""
        return self.formation.leader_id

    def request_formation(self, name: str) -> None:
        """An operator's switch request, applied at the next published tick."""
        self.pending_switch = name

    def event(self, kind: str, robot_id: str = "", detail: str = "") -> tuple[str, Event]:
        """Publish an event: the keyed message stamped with the current tick; a fault is counted
        (``schemas.events`` says which kinds are)."""
        if is_fault(kind):
            self.faults += 1
            self.faults_by_kind[kind] = self.faults_by_kind.get(kind, 0) + 1
        ev = Event(tick=self.tick, t_ns=self.t_ns, kind=kind, robot_id=robot_id, detail=detail)
        return keys.event_key(self.ns), ev

    def start_event(self, clock: str) -> tuple[str, Event]:
        """The run's start event (clock mode and seed), published just before tick 0."""
        return self.event("start", detail=json.dumps({"clock": clock, "seed": self.seed}))

    def end_event(self) -> tuple[str, Event]:
        """The run's end event, carrying the summary, published after the last tick."""
        return self.event("end", detail=json.dumps(self.summary()))

    def _leader_xy(self) -> tuple[float, float, float]:
        r = self.state.robots[self.robot_ids.index(self.formation.leader_id)]
        return r.x_m, r.y_m, r.theta_rad

    def _apply_presence(self) -> list[tuple[str, Stamped]]:
        """Losses and returns noted since the last tick: succession, re-forming, events."""
        out: list[tuple[str, Stamped]] = []
        for rid, alive in self._presence:
            if alive and rid in self.lost:
                self.lost.discard(rid)
                out += self._regroup(self.formation.leader_id)
            elif not alive and rid not in self.lost:
                self.lost.add(rid)
                out += self._on_loss(rid)
        self._presence = []
        return out

    def _on_loss(self, rid: str) -> list[tuple[str, Stamped]]:
        if rid != self.formation.leader_id:
            return self._regroup(self.formation.leader_id) if self.scn.failover.follower_loss == "close" else []
        succ = self._successor(rid)
        if succ is None:
            return []
        ev = self.event("leader-succession", succ, f"{rid} lost: {succ} leads on from waypoint {self.waypoints_passed}")
        return [ev, *self._regroup(succ)]

    def _successor(self, lost: str) -> str | None:
        """The scenario's succession order, else the follower nearest the lost leader (ties: scenario order)."""
        alive = [r for r in self.robot_ids if r not in self.lost]
        for rid in self.scn.failover.succession:
            if rid in alive:
                return rid
        if not alive:
            return None
        lx, ly, _ = self._pose_of(lost)

        def rank(rid: str) -> tuple[float, int]:
            x, y, _ = self._pose_of(rid)
            return (x - lx) * (x - lx) + (y - ly) * (y - ly), self.robot_ids.index(rid)

        return min(alive, key=rank)

    def _pose_of(self, rid: str) -> tuple[float, float, float]:
        r = self.state.robots[self.robot_ids.index(rid)]
        return r.x_m, r.y_m, r.theta_rad

    def _regroup(self, leader: str) -> list[tuple[str, Stamped]]:
        """Re-form over the live robots under ``leader``: each follower ramps from where it is."""
        lx, ly, lth = self._pose_of(leader)
        c, s = trig.cos(lth), trig.sin(lth)
        ell = self.scn.follower.offset_m
        members = {}
        for rid in self.robot_ids:
            if rid == leader or rid in self.lost:
                continue
            x, y, th = self._pose_of(rid)
            hx, hy = x + ell * trig.cos(th) - lx, y + ell * trig.sin(th) - ly  # h-point, as slots are
            members[rid] = (c * hx + s * hy, -s * hx + c * hy)
        names = (self.intended, self.formation.name, *self.scn.failover.fallback)
        try:
            self.formation = reform(self.formation, leader, members, names, self.tick, self.t_ns, self.waypoints_passed)
        except ValueError as exc:
            return [self.event("formation-failed", detail=str(exc))]
        self._formation_dirty = True
        return [self.event("formation", detail=self.formation.name)]

    def _switches(self) -> list[tuple[str, Stamped]]:
        out: list[tuple[str, Stamped]] = []
        lx, ly, _ = self._leader_xy()
        names = []
        for i, sw in enumerate(self.scn.schedule):
            if i in self._schedule_done:
                continue
            if sw.near_m > 0:
                due = math.hypot(lx - sw.x_m, ly - sw.y_m) <= sw.near_m
            else:
                due = self.t_ns >= sw.at_s * NS_PER_S
            if due:
                self._schedule_done.add(i)
                names.append(sw.formation)
        if self.pending_switch:
            names.append(self.pending_switch)
            self.pending_switch = ""
        for name in names:
            try:
                self.formation = switch(self.formation, name, len(self.formation.slots) + 1, self.tick, self.t_ns)
            except ValueError as exc:
                out.append(self.event("bad-formation-request", detail=f"{name}: {exc}"))
                continue
            self._formation_dirty = True
            self.intended = name
            out.append(self.event("formation", detail=name))
        return out

    def tick_group(self) -> TickGroup:
        """The current tick's messages and whether it is the last (read from its Tick marker)."""
        msgs = self.outputs()
        final = next(m.final for _, m in reversed(msgs) if isinstance(m, Tick))
        return TickGroup(self.tick, msgs, final)

    def publishes_readings(self, robot_id: str) -> bool:
        """Whether the world publishes this robot's pose and sonar (not when its own bridge does);
        every agent's input frame is built by the world either way."""
        return True

    def outputs(self) -> list[tuple[str, Stamped]]:
        """Messages of the current tick, in publishing order (the Tick marker last).

        Publishing a tick is a step of the run: pending presence changes and formation switches
        are applied, and the tick's ground truth is folded into the metrics (once per tick).
        """
        out: list[tuple[str, Stamped]] = []
        tick, t_ns = self.tick, self.t_ns
        if tick == 0:
            out.append((keys.map_key(self.ns), self.world_map()))
        out += self._apply_presence()
        out += self._switches()
        if self._formation_dirty:
            out.append((keys.formation_key(self.ns), self.formation))
            self._formation_dirty = False
        ranges = self.sensors.ranges(self.state)
        poses = [Pose(tick=tick, t_ns=t_ns, robot_id=r.id, x_m=r.x_m, y_m=r.y_m, theta_rad=r.theta_rad,
                      v_mps=r.v_mps, w_radps=r.w_radps, stalled=r.stalled) for r in self.state.robots]
        scans = [SonarScan(tick=tick, t_ns=t_ns, robot_id=r.id, ranges_m=tuple(rng),
                           max_range_m=self.scn.sonar.max_range_m) for r, rng in zip(self.state.robots, ranges,
                                                                                     strict=True)]
        final = self._close_tick()
        # Each agent's frame first (what it waits for), then every robot's pose and scan (recorded, viewers).
        out += [(keys.inputs_key(self.ns, f.robot_id), f) for f in build_frames(
            poses, scans, self.formation, self.scn.dt_s, final, self.scn.sonar.max_range_m)]
        for p, scan in zip(poses, scans, strict=True):
            if self.publishes_readings(p.robot_id):
                out += [(keys.pose_key(self.ns, p.robot_id), p), (keys.sonar_key(self.ns, p.robot_id), scan)]
        out.append((keys.tick_key(self.ns), Tick(tick=tick, t_ns=t_ns, dt_s=self.scn.dt_s, robots=self.robot_ids,
                                                 formation_tick=self.formation.tick, final=final)))
        return out

    def world_map(self) -> WorldMap:
        """Ground truth for viewers and metrics."""
        o = self.scn.obstacles
        return WorldMap(
            tick=self.tick, t_ns=self.t_ns, circles=o.circles, boxes=o.boxes, segments=o.segments,
            goal_x_m=self.scn.goal.x_m, goal_y_m=self.scn.goal.y_m, robot_radius_m=self.scn.robot_radius_m,
            waypoints=tuple(Point(x_m=w.x_m, y_m=w.y_m) for w in self.scn.waypoints),
        )

    def _observe(self) -> None:
        """Fold the current tick's ground truth into the metrics."""
        lead = self._leader_xy()
        offs = current_offsets(self.formation, self.t_ns)
        errs, self._slot_ids = [], []
        for r in self.state.robots:
            if r.id in offs and r.id not in self.lost:  # a kept hole is not an error
                own = (r.x_m, r.y_m, r.theta_rad)
                errs.append(metrics.slot_error_m(own, lead, offs[r.id], self.scn.follower.offset_m))
                self._slot_ids.append(r.id)
        gd = math.hypot(lead[0] - self.scn.goal.x_m, lead[1] - self.scn.goal.y_m)
        wps = self.scn.waypoints
        while self.waypoints_passed < len(wps) and math.hypot(
            lead[0] - wps[self.waypoints_passed].x_m, lead[1] - wps[self.waypoints_passed].y_m
        ) <= self.scn.leader.waypoint_tolerance_m:
            self.waypoints_passed += 1
        # The goal only counts once the leader has passed every waypoint (a tour may end where it began).
        self.metrics = metrics.update(
            self.metrics, tuple(errs), gd, self.scn.leader.goal_tolerance_m, self.scn.follower.slot_tolerance_m,
            self.window_ticks, goal_open=self.waypoints_passed == len(wps),
        )

    def _close_tick(self) -> bool:
        """Fold the current tick into the metrics (once) and decide whether it is the run's last
        one (goal settled, or duration), setting ``end_reason``."""
        self._observe_once()
        if self.metrics.settled_ticks >= self.settle_ticks:
            self.end_reason = "goal"
            return True
        if self.tick >= self.max_ticks:
            self.end_reason = "duration"
            return True
        return False

    def _observe_once(self) -> None:
        if self.metrics.ticks == self.tick:
            self._observe()

    def advance(self, commands: dict[str, tuple[float, float]]) -> None:
        """Apply this tick's commands (missing robots get (0, 0)) and step to the next tick."""
        self.state = world_step(self.state, commands, self.scn, self.obstacles)

    def summary(self) -> dict[str, object]:
        """The world's part of summary.json."""
        m = self.metrics
        settled = m.settled_ticks >= 1
        return {
            "scenario": self.scn.name,
            "seed": self.seed,
            "robots": list(self.robot_ids),
            "ticks": self.tick + 1,
            "sim_s": round(self.tick * self.scn.dt_s, 6),
            "success": bool(settled),
            "end_reason": self.end_reason,
            "goal_distance_m": round(m.goal_distance_m, 4),
            "final_slot_errors_m": dict(zip(self._slot_ids, (round(e, 4) for e in m.final_slot_errors_m),
                                            strict=False)),
            "leader": self.formation.leader_id,
            "lost": sorted(self.lost),
            "collisions": self.state.contacts,
            "min_clearance_m": round(self.state.min_clearance_m, 4),
            "formation_rms_m": round(metrics.formation_rms_m(m), 4),
            "formation_rms_window_s": round(self.window_ticks * self.scn.dt_s, 6),
            "formation_rms_run_m": round(metrics.formation_rms_run_m(m), 4),
            "faults": self.faults,
            "faults_by_kind": dict(sorted(self.faults_by_kind.items())),
        }
