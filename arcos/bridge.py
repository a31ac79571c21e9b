"""The ``arcos`` world backend's run coordinator: WorldRun's interface, robots behind ARCOS links.

``ArcosRun`` is a WorldRun whose ground truth is what the robots report: each tick it folds the
links' reports (arcos/track.py) into the world state, then publishes exactly the messages
the ``sim`` backend publishes (map, formation, pose and sonar of every robot, tick marker), plus
link events. ``advance`` hands each robot's command to its link instead of integrating physics.
Agents cannot tell the difference. Metrics (goal, formation, clearance) come from the odometric
world poses and the scenario's map; a collision is a stall episode (the robot's own report of
being blocked: MobileSim stalls on contact, a real P3-DX when its motors are blocked). When the
robots' simulator tells its truth (MobileSim's SIMSTAT stream, arcos/links.py), each robot's true
pose is recorded on ``robot/<id>/truth`` and the summary's ``truth`` block measures the run on
it, as the sim backend does under odometry that errs; a real robot has none.

No I/O here: the links are behind the ``LinkSource`` protocol (arcos/links.py's LinkPool
in the world process, a fake in tests); WorldShell drives this on the realtime clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import msgspec

from arcos.track import LinkReport, Track, fold, hull_clearance, initial_track
from fleetmath.drive import VelocityCommand
from schemas.config import Scenario
from schemas.messages import Stamped
from world.run import WorldRun
from world.sim import RobotState, WorldState


class LinkSource(Protocol):
    """The robots' links, as the coordinator sees them."""

    def take(self) -> dict[str, LinkReport]: ...  # what each link delivered since the last call
    def command(self, robot_id: str, v_mps: float, w_radps: float) -> None: ...  # drive
    def hold(self, robot_id: str) -> None: ...  # stop and keep the session alive with PULSEs
    def stats(self) -> dict[str, dict[str, object]]: ...  # per robot counters for the summary
    def close(self) -> None: ...  # E-STOP and CLOSE every link


class TrackSonar:
    """The run's sensor source on ARCOS robots: each robot's own sonar, as its track holds it
    (no ray casting). ``tracks`` is the run's dict, read at every tick."""

    def __init__(self, tracks: dict[str, Track]) -> None:
        self.tracks = tracks

    def ranges(self, state: WorldState) -> Sequence[Sequence[float] | None]:
        return [self.tracks[r.id].sonar_m for r in state.robots]


class ArcosRun(WorldRun):
    """One run of a scenario on ARCOS robots (real P3-DX, MobileSim or ``fleet pioneer-sim``)."""

    backend = "arcos"
    simulated_odometry = False  # a robot's pose is its own odometry's, errors and all

    def __init__(self, scn: Scenario, seed: int, ns: str, source: LinkSource) -> None:
        tracks: dict[str, Track] = {}
        super().__init__(scn, seed, ns, sensors=self.sensing(tracks))
        self.source = source
        self.tracks = tracks  # filled in place: the sensor source reads the same dict
        tracks.update({r.id: initial_track(r.x_m, r.y_m, r.theta_rad, scn.sonar.max_range_m)
                       for r in self.state.robots})
        self.true_min_clearance_m = math.inf  # from the true poses the robots' simulator sends, if it does

    def sensing(self, tracks: dict[str, Track]) -> TrackSonar:
        """The sensor source over the run's tracks."""
        return TrackSonar(tracks)

    def _fold(self, reports: dict[str, LinkReport]) -> list[tuple[str, Stamped]]:
        """Fold the links' reports into the tracks and the world state; returns the link events."""
        events: list[tuple[str, Stamped]] = []
        for rid in self.robot_ids:
            report = reports.get(rid)
            if report is None:
                continue
            before = self.tracks[rid].implausible
            self.tracks[rid] = fold(self.tracks[rid], report, self.scn.sonar)
            events += [self.emit(kind, rid, detail) for kind, detail in report.events]
            if self.tracks[rid].implausible > before:  # a fault: junk or jumping SIPs, never taken as poses
                events.append(self.emit("bad-sip", rid, f"{self.tracks[rid].implausible - before} implausible "
                                                        f"SIP(s) dropped ({self.tracks[rid].implausible} in all)"))
        self.state = self._world_state()
        if not self.records_truth and any(t.truth is not None for t in self.tracks.values()):
            self.records_truth = True  # a simulator that tells its truth (MobileSim's SIMSTAT stream)
        if self.records_truth:
            at = [t.truth[:2] if t.truth is not None else (t.x_m, t.y_m) for t in self.tracks.values()]
            clear = hull_clearance(at, self.scn.robot_radius_m, self.obstacles)  # the belief where truth is unknown
            self.true_min_clearance_m = min(self.true_min_clearance_m, clear)
        return events

    def _true_pose(self, r: RobotState) -> tuple[float, float, float] | None:
        """The true pose the robot's simulator last sent (MobileSim's SIMSTAT), None without one."""
        return self.tracks[r.id].truth

    def _believed_clearance_m(self) -> float:
        return self.state.min_clearance_m  # the tracks are the odometry's

    def _true_clearance_m(self) -> float:
        return self.true_min_clearance_m

    def _odometry_errors_m(self) -> dict[str, float]:
        return {rid: math.hypot(t.x_m - t.truth[0], t.y_m - t.truth[1])
                for rid, t in self.tracks.items() if t.truth is not None}

    def _world_state(self) -> WorldState:
        tracks = [self.tracks[rid] for rid in self.robot_ids]
        robots = tuple(
            RobotState(id=rid, x_m=t.x_m, y_m=t.y_m, theta_rad=t.theta_rad, v_mps=t.v_mps, w_radps=t.w_radps,
                       stalled=t.stalled)
            for rid, t in zip(self.robot_ids, tracks, strict=True)
        )
        prev = self.state.in_contact or (False,) * len(robots)
        rising = sum(1 for t, p in zip(tracks, prev, strict=True) if t.stalled and not p)
        clear = hull_clearance([(t.x_m, t.y_m) for t in tracks], self.scn.robot_radius_m, self.obstacles)
        return WorldState(tick=self.state.tick, robots=robots, contacts=self.state.contacts + rising,
                          min_clearance_m=min(self.state.min_clearance_m, clear),
                          in_contact=tuple(t.stalled for t in tracks))

    def outputs(self) -> list[tuple[str, Stamped]]:
        """This tick's messages: link events, then WorldRun's messages (poses from the tracks,
        sonar from the robots themselves through ``TrackSonar``)."""
        events = self._fold(self.source.take())
        return events + super().outputs()

    def advance(self, commands: Mapping[str, VelocityCommand]) -> None:
        """Send each robot its command (a missing or non-finite one holds it stopped); next tick."""
        for rid in self.robot_ids:
            v, w = commands.get(rid, (math.nan, math.nan))
            if math.isfinite(v) and math.isfinite(w):
                self.source.command(rid, float(v), float(w))
            else:
                self.source.hold(rid)
        self.state = msgspec.structs.replace(self.state, tick=self.state.tick + 1)

    def summary(self) -> dict[str, object]:
        """WorldRun's summary plus the backend and each link's counters."""
        out = super().summary()
        out["backend"] = self.backend
        out["links"] = self.source.stats()
        return out

    def close(self) -> None:
        """Stop every robot (E-STOP) and close its session."""
        self.source.close()
