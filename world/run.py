"""Pure run coordinator of the world: what to publish each tick, commands in, metrics, the end.

The world shell (nodes/world.py) and replay's resim both drive this class, so a run is the
same sequence of messages whoever drives it. No I/O, no clock.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple, Protocol

from fleetmath import trig
from fleetmath.drive import VelocityCommand
from fleetmath.formations import current_offsets
from fleetmath.waypoints import passed
from schemas import keys
from schemas.config import Scenario, Squad
from schemas.events import formation_detail, is_fault
from schemas.messages import (
    Event,
    Formation,
    Point,
    Pose,
    SonarScan,
    SquadFormation,
    SquadFormations,
    Stamped,
    Tick,
    TruePose,
    WorldMap,
)
from world import metrics, odometry
from world.formation import initial_formation, reform, switch
from world.frames import build_frames
from world.sim import (
    ObstacleSet,
    RobotState,
    WorldState,
    _hull_clearance,
    initial_state,
    obstacles_of,
    sense,
    world_step,
)

NS_PER_S = 1_000_000_000


class TickGroup(NamedTuple):
    """One tick's messages, in publishing order, and whether the tick is the run's last."""

    tick: int
    messages: list[tuple[str, Stamped]]
    final: bool


def scenario_map(scn: Scenario, tick: int, t_ns: int) -> WorldMap:
    """The scenario's ground-truth map. In a world of squads the goal is the first squad's and the
    waypoints are every squad's waypoints and the other squads' goals."""
    o = scn.obstacles
    first = scn.squad_list[0]
    pts = [Point(x_m=w.x_m, y_m=w.y_m) for w in first.waypoints]
    for sq in scn.squad_list[1:]:
        pts += [Point(x_m=w.x_m, y_m=w.y_m) for w in (*sq.waypoints, sq.goal)]
    return WorldMap(
        tick=tick, t_ns=t_ns, circles=o.circles, boxes=o.boxes, segments=o.segments,
        goal_x_m=first.goal.x_m, goal_y_m=first.goal.y_m, robot_radius_m=scn.robot_radius_m,
        waypoints=tuple(pts),
    )


class SquadRun:
    """One squad's part of a run: its formation in force, its schedule and requests, its metrics."""

    def __init__(self, scn: Scenario, spec: Squad) -> None:
        self.spec = spec
        self.members = (spec.leader, *spec.followers)
        self.formation: Formation = initial_formation(scn, squad=spec)
        self.metrics = metrics.RunMetrics()
        self.true_metrics = metrics.RunMetrics()  # the same, from the true poses (odometry that errs)
        self.pending_switch = ""
        self.schedule_done: set[int] = set()
        self.dirty = True
        self.waypoints_passed = 0
        self.slot_ids: list[str] = []  # the followers whose slot errors the metrics hold, in order
        self.intended = spec.formation  # the formation asked for last: a re-forming goes back to it if it can
        self.done_tick = -1  # the tick the squad's goal counted (settled), -1: not yet

    @property
    def id(self) -> str:
        """The squad's id ("" for a scenario without [[squads]])."""
        return self.spec.id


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
    """One run of a scenario, tick by tick; readings from ``sensors`` (default: simulated sensing).

    Poses are what the robots believe: with a scenario's ``odometry`` model (``world.odometry``)
    each robot's believed pose drifts from its true one; everything the fleet is told and the
    run's own metrics use the belief, as a real fleet's would, while sensing, contacts and the
    summary's ``truth`` block use the truth (published as ``robot/<id>/truth`` for the record).
    """

    simulated_odometry = True
    """Whether the run models odometry error itself (not on ARCOS robots: theirs is their own)."""

    def __init__(self, scn: Scenario, seed: int, ns: str, sensors: SensorSource | None = None) -> None:
        self.scn = scn
        self.seed = seed
        self.ns = ns
        self.obstacles = obstacles_of(scn)
        self.sensors: SensorSource = sensors if sensors is not None else SimSensing(scn, self.obstacles, seed)
        self.state: WorldState = initial_state(scn, self.obstacles)
        self.squads = [SquadRun(scn, sq) for sq in scn.squad_list]
        self.multi = scn.has_squads
        self.all_metrics = metrics.RunMetrics()  # every squad's slot errors (a world of squads)
        self.squads_tick = 0  # tick of the last SquadFormations published
        self.dt_ns = round(scn.dt_s * NS_PER_S)
        self.max_ticks = math.ceil(scn.duration_s / scn.dt_s)
        self.settle_ticks = max(1, round(scn.settle_s / scn.dt_s))
        self.window_ticks = max(1, round(10.0 / scn.dt_s))
        self.faults = 0
        self.faults_by_kind: dict[str, int] = {}
        self.bad_requests: list[tuple[str, str]] = []  # (name, why) refused at the next tick
        self.end_reason = ""
        self.lost: set[str] = set()  # robots whose agent is gone: held stopped, out of the formation
        self._presence: list[tuple[str, bool]] = []  # (robot, alive) changes to apply at the next tick
        n = len(self.state.robots)
        self.odometry = odometry.initial(scn, self.state.robots, seed) if self.simulated_odometry else (None,) * n
        self.records_truth = any(o is not None for o in self.odometry)
        self.max_odometry_error_m: dict[str, float] = {}  # per robot, the largest |belief - truth| seen
        self.true_all_metrics = metrics.RunMetrics()
        self.believed_min_clearance_m = self.state.min_clearance_m  # the clearance of the believed poses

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

    @property
    def formation(self) -> Formation:
        """The (first) squad's formation in force."""
        return self.squads[0].formation

    @property
    def metrics(self) -> metrics.RunMetrics:
        """The (first) squad's metrics."""
        return self.squads[0].metrics

    @property
    def waypoints_passed(self) -> int:
        """Waypoints the (first) squad's leader has passed."""
        return self.squads[0].waypoints_passed

    def squad(self, squad_id: str) -> SquadRun | None:
        """The squad of that id (None: no such squad)."""
        return next((sq for sq in self.squads if sq.id == squad_id), None)

    def squad_of(self, robot_id: str) -> SquadRun:
        """The squad robot ``robot_id`` belongs to."""
        return next(sq for sq in self.squads if robot_id in sq.members)

    def agent_lost(self, robot_id: str) -> None:
        """Robot ``robot_id``'s agent is gone: from the next published tick it is out of the formation
        (and a lost leader has a successor)."""
        self._presence.append((robot_id, False))

    def agent_back(self, robot_id: str) -> None:
        """A lost agent is back: at the next published tick it gets a slot again (as a follower)."""
        self._presence.append((robot_id, True))

    @property
    def leader_id(self) -> str:
        """The (first) squad's leader now (after a succession, the robot that took over)."""
        return self.squads[0].formation.leader_id

    def request_formation(self, name: str, squad: str = "") -> None:
        """An operator's switch request for ``squad`` ("" in a world of one squad), applied at the next
        published tick; a request naming no squad of the world is refused then."""
        sq = self.squad(squad)
        if sq is not None:
            sq.pending_switch = name
        elif squad:
            known = ", ".join(s.id for s in self.squads if s.id) or "none: this world has one squad"
            self.bad_requests.append((formation_detail(squad, name), f"no squad {squad!r} (squads: {known})"))
        else:
            known = ", ".join(s.id for s in self.squads)
            self.bad_requests.append((name, f"this world has several squads: name one ({known})"))

    def emit(self, kind: str, robot_id: str = "", detail: str = "") -> tuple[str, Event]:
        """Emit an event into the run: a fault is counted in the run's summary (``schemas.events``
        says which kinds are faults); returns the keyed message, stamped with the current tick, to publish."""
        if is_fault(kind):
            self.faults += 1
            self.faults_by_kind[kind] = self.faults_by_kind.get(kind, 0) + 1
        ev = Event(tick=self.tick, t_ns=self.t_ns, kind=kind, robot_id=robot_id, detail=detail)
        return keys.event_key(self.ns), ev

    def start_event(self, clock: str) -> tuple[str, Event]:
        """The run's start event (clock mode and seed), published just before tick 0."""
        return self.emit("start", detail=json.dumps({"clock": clock, "seed": self.seed}))

    def end_event(self) -> tuple[str, Event]:
        """The run's end event, carrying the summary, published after the last tick."""
        return self.emit("end", detail=json.dumps(self.summary()))

    def _apply_presence(self) -> list[tuple[str, Stamped]]:
        """Losses and returns noted since the last tick: succession, re-forming, events."""
        out: list[tuple[str, Stamped]] = []
        for rid, alive in self._presence:
            sq = self.squad_of(rid)
            if alive and rid in self.lost:
                self.lost.discard(rid)
                out += self._regroup(sq, sq.formation.leader_id)
            elif not alive and rid not in self.lost:
                self.lost.add(rid)
                out += self._on_loss(sq, rid)
        self._presence = []
        return out

    def _on_loss(self, sq: SquadRun, rid: str) -> list[tuple[str, Stamped]]:
        if rid != sq.formation.leader_id:
            return self._regroup(sq, sq.formation.leader_id) if self.scn.failover.follower_loss == "close" else []
        succ = self._successor(sq, rid)
        if succ is None:
            return []
        where = f"{sq.id}: " if sq.id else ""
        ev = self.emit("leader-succession", succ,
                       f"{where}{rid} lost: {succ} leads on from waypoint {sq.waypoints_passed}")
        return [ev, *self._regroup(sq, succ)]

    def _successor(self, sq: SquadRun, lost: str) -> str | None:
        """The squad's succession order, else the squad-mate nearest the lost leader (ties: scenario order)."""
        alive = [r for r in self.robot_ids if r not in self.lost and r in sq.members]
        for rid in sq.spec.succession:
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
        """The robot's pose as it believes it (its odometry's; the truth when that is perfect)."""
        i = self.robot_ids.index(rid)
        return odometry.believed(self.odometry[i], self.state.robots[i])[:3]

    def true_pose_of(self, rid: str) -> tuple[float, float, float]:
        """The robot's true pose (its believed one where the run cannot know the truth)."""
        r = self.state.robots[self.robot_ids.index(rid)]
        true = self._true_pose(r)
        return true if true is not None else (r.x_m, r.y_m, r.theta_rad)

    def _true_pose(self, r: RobotState) -> tuple[float, float, float] | None:
        """Robot ``r``'s true pose, None when unknown (in simulation its state is the truth)."""
        return r.x_m, r.y_m, r.theta_rad

    def _believed_clearance_m(self) -> float:
        """The run's smallest body clearance as the robots believe their poses."""
        return self.believed_min_clearance_m if self.records_truth else self.state.min_clearance_m

    def _true_clearance_m(self) -> float:
        """The run's smallest body clearance in truth."""
        return self.state.min_clearance_m

    def _odometry_errors_m(self) -> dict[str, float]:
        """|belief - truth| now, per robot whose belief can differ from its truth."""
        return {r.id: math.hypot(o.x_m - r.x_m, o.y_m - r.y_m)
                for r, o in zip(self.state.robots, self.odometry, strict=True) if o is not None}

    def _regroup(self, sq: SquadRun, leader: str) -> list[tuple[str, Stamped]]:
        """Re-form the squad's live robots under ``leader``: each follower ramps from where it is."""
        lx, ly, lth = self._pose_of(leader)
        c, s = trig.cos(lth), trig.sin(lth)
        ell = self.scn.follower.offset_m
        members = {}
        for rid in self.robot_ids:
            if rid == leader or rid in self.lost or rid not in sq.members:
                continue
            x, y, th = self._pose_of(rid)
            hx, hy = x + ell * trig.cos(th) - lx, y + ell * trig.sin(th) - ly  # h-point, as slots are
            members[rid] = (c * hx + s * hy, -s * hx + c * hy)
        names = (sq.intended, sq.formation.name, *self.scn.failover.fallback)
        try:
            sq.formation = reform(sq.formation, leader, members, names, self.tick, self.t_ns, sq.waypoints_passed)
        except ValueError as exc:
            return [self.emit("formation-failed", detail=formation_detail(sq.id, str(exc)))]
        sq.dirty = True
        return [self.emit("formation", detail=formation_detail(sq.id, sq.formation.name))]

    def _due(self, sq: SquadRun) -> list[str]:
        """The squad's scheduled switches due now, and its operator's request."""
        lx, ly, _ = self._pose_of(sq.formation.leader_id)
        names = []
        for i, sw in enumerate(sq.spec.schedule):
            if i in sq.schedule_done:
                continue
            if sw.near_m > 0:
                due = math.hypot(lx - sw.x_m, ly - sw.y_m) <= sw.near_m
            else:
                due = self.t_ns >= sw.at_s * NS_PER_S
            if due:
                sq.schedule_done.add(i)
                names.append(sw.formation)
        if sq.pending_switch:
            names.append(sq.pending_switch)
            sq.pending_switch = ""
        return names

    def _switches(self) -> list[tuple[str, Stamped]]:
        out: list[tuple[str, Stamped]] = []
        for name, why in self.bad_requests:
            out.append(self.emit("bad-formation-request", detail=f"{name}: {why}"))
        self.bad_requests = []
        for sq in self.squads:
            for name in self._due(sq):
                try:
                    sq.formation = switch(sq.formation, name, len(sq.formation.slots) + 1, self.tick, self.t_ns)
                except ValueError as exc:
                    out.append(self.emit("bad-formation-request", detail=formation_detail(sq.id, f"{name}: {exc}")))
                    continue
                sq.dirty = True
                sq.intended = name
                out.append(self.emit("formation", detail=formation_detail(sq.id, name)))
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

    def _formation_messages(self) -> list[tuple[str, Stamped]]:
        """The formation in force if it changed: a Formation (one squad) or every squad's (several)."""
        if not any(sq.dirty for sq in self.squads):
            return []
        for sq in self.squads:
            sq.dirty = False
        if not self.multi:
            return [(keys.formation_key(self.ns), self.squads[0].formation)]
        self.squads_tick = self.tick
        return [(keys.squads_key(self.ns), SquadFormations(
            tick=self.tick, t_ns=self.t_ns,
            squads=tuple(SquadFormation(squad=sq.id, formation=sq.formation) for sq in self.squads)))]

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
        out += self._formation_messages()
        ranges = self.sensors.ranges(self.state)
        poses = []
        for r, odo in zip(self.state.robots, self.odometry, strict=True):
            x, y, th, v, w = odometry.believed(odo, r)
            poses.append(Pose(tick=tick, t_ns=t_ns, robot_id=r.id, x_m=x, y_m=y, theta_rad=th, v_mps=v, w_radps=w,
                              stalled=r.stalled))
        scans = [SonarScan(tick=tick, t_ns=t_ns, robot_id=r.id, ranges_m=tuple(rng),
                           max_range_m=self.scn.sonar.max_range_m) for r, rng in zip(self.state.robots, ranges,
                                                                                     strict=True)]
        final = self._close_tick()
        ftick = self.squads_tick if self.multi else self.squads[0].formation.tick
        leaders = {m: sq.formation.leader_id for sq in self.squads for m in sq.members}
        # Each agent's frame first (what it waits for), then every robot's pose and scan (recorded, viewers).
        out += [(keys.inputs_key(self.ns, f.robot_id), f) for f in build_frames(
            poses, scans, leaders, ftick, self.scn.dt_s, final, self.scn.sonar.max_range_m)]
        for p, scan, r in zip(poses, scans, self.state.robots, strict=True):
            if self.publishes_readings(p.robot_id):
                out += [(keys.pose_key(self.ns, p.robot_id), p), (keys.sonar_key(self.ns, p.robot_id), scan)]
            if self.records_truth and (true := self._true_pose(r)) is not None:
                out.append((keys.truth_key(self.ns, r.id), TruePose(tick=tick, t_ns=t_ns, robot_id=r.id, x_m=true[0],
                                                                    y_m=true[1], theta_rad=true[2])))
        out.append((keys.tick_key(self.ns), Tick(tick=tick, t_ns=t_ns, dt_s=self.scn.dt_s, robots=self.robot_ids,
                                                 formation_tick=ftick, final=final)))
        return out

    def world_map(self) -> WorldMap:
        """Ground truth for viewers and metrics."""
        return scenario_map(self.scn, self.tick, self.t_ns)

    def _slot_errors(self, sq: SquadRun, pose_of: Callable[[str], tuple[float, float, float]]) -> list[float]:
        """The squad's followers' slot errors with poses from ``pose_of``; sets ``sq.slot_ids``."""
        lead = pose_of(sq.formation.leader_id)
        offs = current_offsets(sq.formation, self.t_ns)
        errs, sq.slot_ids = [], []
        for r in self.state.robots:
            if r.id in offs and r.id not in self.lost:  # a kept hole is not an error
                errs.append(metrics.slot_error_m(pose_of(r.id), lead, offs[r.id], self.scn.follower.offset_m))
                sq.slot_ids.append(r.id)
        return errs

    def _observe_squad(self, sq: SquadRun) -> tuple[float, ...]:
        """Fold the current tick into one squad's metrics (and, with odometry that errs, the true
        poses into its true metrics); its slot errors as the robots believe them."""
        lead = self._pose_of(sq.formation.leader_id)
        errs = self._slot_errors(sq, self._pose_of)
        gd = math.hypot(lead[0] - sq.spec.goal.x_m, lead[1] - sq.spec.goal.y_m)
        wps = sq.spec.waypoints
        sq.waypoints_passed = passed(wps, sq.waypoints_passed, lead[0], lead[1], self.scn.leader.waypoint_tolerance_m)
        # The goal only counts once the leader has passed every waypoint (a tour may end where it began).
        sq.metrics = metrics.update(
            sq.metrics, tuple(errs), gd, self.scn.leader.goal_tolerance_m, self.scn.follower.slot_tolerance_m,
            self.window_ticks, goal_open=sq.waypoints_passed == len(wps),
        )
        if self.records_truth:
            true_errs = self._slot_errors(sq, self.true_pose_of)
            tl = self.true_pose_of(sq.formation.leader_id)
            sq.true_metrics = metrics.update(
                sq.true_metrics, tuple(true_errs), math.hypot(tl[0] - sq.spec.goal.x_m, tl[1] - sq.spec.goal.y_m),
                self.scn.leader.goal_tolerance_m, self.scn.follower.slot_tolerance_m, self.window_ticks,
                goal_open=sq.waypoints_passed == len(wps),
            )
        if sq.done_tick < 0 and sq.metrics.settled_ticks >= self.settle_ticks:
            sq.done_tick = self.tick
        return tuple(errs)

    def _observe(self) -> None:
        """Fold the current tick into the metrics."""
        errs = [e for sq in self.squads for e in self._observe_squad(sq)]
        if self.multi:
            gd = max(sq.metrics.goal_distance_m for sq in self.squads)
            self.all_metrics = metrics.update(self.all_metrics, tuple(errs), gd, 0.0, 0.0, self.window_ticks,
                                              goal_open=False)
        if self.records_truth:
            for rid, e in self._odometry_errors_m().items():
                self.max_odometry_error_m[rid] = max(self.max_odometry_error_m.get(rid, 0.0), e)
            if self.multi:
                true_errs = [e for sq in self.squads for e in sq.true_metrics.final_slot_errors_m]
                gd = max(sq.true_metrics.goal_distance_m for sq in self.squads)
                self.true_all_metrics = metrics.update(self.true_all_metrics, tuple(true_errs), gd, 0.0, 0.0,
                                                       self.window_ticks, goal_open=False)

    def _close_tick(self) -> bool:
        """Fold the current tick into the metrics (once) and decide whether it is the run's last
        one (every squad's goal settled, or duration), setting ``end_reason``."""
        self._observe_once()
        if all(sq.done_tick >= 0 for sq in self.squads):
            self.end_reason = "goal"
            return True
        if self.tick >= self.max_ticks:
            self.end_reason = "duration"
            return True
        return False

    def _observe_once(self) -> None:
        if self.squads[0].metrics.ticks == self.tick:
            self._observe()

    def advance(self, commands: Mapping[str, VelocityCommand]) -> None:
        """Apply this tick's commands (missing robots get (0, 0)) and step to the next tick."""
        before = self.state
        self.state = world_step(self.state, commands, self.scn, self.obstacles)
        self._step_odometry(before)

    def _step_odometry(self, before: WorldState) -> None:
        """Integrate each robot's odometry over the tick just stepped from ``before``."""
        if self.records_truth:
            self.odometry = odometry.step_all(self.odometry, before.robots, self.state.robots, self.scn, self.seed,
                                              before.tick)
            bel = [odometry.believed(o, r) for o, r in zip(self.odometry, self.state.robots, strict=True)]
            clear = _hull_clearance([b[0] for b in bel], [b[1] for b in bel], self.scn.robot_radius_m,
                                    self.believed_min_clearance_m, self.obstacles)
            self.believed_min_clearance_m = min(self.believed_min_clearance_m, clear)

    def _squad_summary(self, sq: SquadRun) -> dict[str, object]:
        m = sq.metrics
        return {
            "leader": sq.formation.leader_id,
            "robots": list(sq.members),
            "formation": sq.formation.name,
            "success": sq.done_tick >= 0,
            "goal_s": round(sq.done_tick * self.scn.dt_s, 6) if sq.done_tick >= 0 else None,
            "goal_distance_m": round(m.goal_distance_m, 4),
            "waypoints_passed": sq.waypoints_passed,
            "final_slot_errors_m": dict(zip(sq.slot_ids, (round(e, 4) for e in m.final_slot_errors_m), strict=False)),
            "formation_rms_m": round(metrics.formation_rms_m(m), 4),
            "formation_rms_run_m": round(metrics.formation_rms_run_m(m), 4),
        }

    def summary(self) -> dict[str, object]:
        """The world's part of summary.json (a world of squads adds each squad's, under ``squads``)."""
        one = self.squads[0]
        m = self.all_metrics if self.multi else one.metrics
        slot_ids = [r for sq in self.squads for r in sq.slot_ids]
        out: dict[str, object] = {
            "scenario": self.scn.name,
            "seed": self.seed,
            "robots": list(self.robot_ids),
            "ticks": self.tick + 1,
            "sim_s": round(self.tick * self.scn.dt_s, 6),
            "success": all(sq.done_tick >= 0 for sq in self.squads) if self.multi else one.metrics.settled_ticks >= 1,
            "end_reason": self.end_reason,
            "goal_distance_m": round(m.goal_distance_m, 4),
            "final_slot_errors_m": dict(zip(slot_ids, (round(e, 4) for e in m.final_slot_errors_m), strict=False)),
            "leader": one.formation.leader_id,
            "lost": sorted(self.lost),
            "collisions": self.state.contacts,
            "min_clearance_m": round(self._believed_clearance_m(), 4),
            "formation_rms_m": round(metrics.formation_rms_m(m), 4),
            "formation_rms_window_s": round(self.window_ticks * self.scn.dt_s, 6),
            "formation_rms_run_m": round(metrics.formation_rms_run_m(m), 4),
            "faults": self.faults,
            "faults_by_kind": dict(sorted(self.faults_by_kind.items())),
        }
        if self.multi:
            out["squads"] = {sq.id: self._squad_summary(sq) for sq in self.squads}
        if self.records_truth:
            out["truth"] = self._truth_summary()
        return out

    def _truth_summary(self) -> dict[str, object]:
        """What truly happened under odometry that errs: the formation and goal from the true poses,
        and how far each robot's belief was from the truth (at the end, and at worst)."""
        one = self.squads[0]
        m = self.true_all_metrics if self.multi else one.true_metrics
        slot_ids = [r for sq in self.squads for r in sq.slot_ids]
        tol = self.scn.leader.goal_tolerance_m
        err = {rid: round(e, 4) for rid, e in self._odometry_errors_m().items()}
        out: dict[str, object] = {
            "goal_distance_m": round(m.goal_distance_m, 4),
            "goal_reached": all(0.0 <= sq.true_metrics.goal_distance_m <= tol for sq in self.squads),
            "final_slot_errors_m": dict(zip(slot_ids, (round(e, 4) for e in m.final_slot_errors_m), strict=False)),
            "formation_rms_m": round(metrics.formation_rms_m(m), 4),
            "formation_rms_run_m": round(metrics.formation_rms_run_m(m), 4),
            "min_clearance_m": round(self._true_clearance_m(), 4),
            "collisions": self.state.contacts,
            "odometry_error_m": err,
            "odometry_error_max_m": {rid: round(e, 4) for rid, e in sorted(
                self.max_odometry_error_m.items(), key=lambda kv: self.robot_ids.index(kv[0]))},
        }
        if self.multi:
            out["squads"] = {sq.id: {
                "goal_distance_m": round(sq.true_metrics.goal_distance_m, 4),
                "formation_rms_m": round(metrics.formation_rms_m(sq.true_metrics), 4),
                "formation_rms_run_m": round(metrics.formation_rms_run_m(sq.true_metrics), 4),
            } for sq in self.squads}
        return out
