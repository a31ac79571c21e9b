"""One bridge per robot (``fleet bridge``) and the world that coordinates them (``--backend bridges``).

Each robot's host runs ``fleet bridge SCENARIO --robot r1=URL``: it owns r1's ARCOS link, folds
its SIPs into a track (world/arcos/track.py) and, at every tick marker of the world, publishes
r1's pose and sonar on r1's own keys (``robot/r1/pose``, ``robot/r1/sonar``), stamped with that
tick; it drives r1 with r1's agent's commands. Its liveliness token ``alive/bridge/r1`` is held
while r1's link is up, so the world sees a dead bridge and a dead link alike.

The world (``BridgesRun``) publishes the map, formation, events and tick marker, and folds the
bridges' readings into its state for the metrics. It publishes no pose or sonar of a robot whose
bridge is up (``BridgeSonar`` returns None for it): only while a bridge is down does it publish
that robot's held pose (v = w = 0) and last sonar, so the other agents' ticks stay complete and a
restarted bridge anchors its odometry where the robot was. A bridge loss is a fault (``link-lost``):
the robot is out of the formation until its bridge is back (``link-up``).

Pure: ``BridgeCore`` (the bridge's state), ``BridgesRun``; the bus side is ``BusReadings``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Protocol

import msgspec

from schemas import keys
from schemas.config import Scenario
from schemas.messages import Pose, SonarScan, Stamped
from world.arcos.bridge import ArcosRun, TrackSonar
from world.arcos.track import N_SONAR, LinkReport, Track, fold, initial_track
from world.run import WorldRun
from world.sim import WorldState, initial_state

log = logging.getLogger("fleet.bridges")

Reading = tuple[Pose | None, SonarScan | None]


class BridgeCore:
    """One bridge's robot: its track, and the readings it publishes per tick (pure)."""

    def __init__(self, scn: Scenario, robot_id: str) -> None:
        robot = next((r for r in scn.robots if r.id == robot_id), None)
        if robot is None:
            raise ValueError(f"no robot {robot_id!r} in scenario {scn.name}")
        r = next(s for s in initial_state(scn).robots if s.id == robot_id)
        self.robot_id, self.sonar = robot_id, scn.sonar
        self.track: Track = initial_track(r.x_m, r.y_m, r.theta_rad, scn.sonar.max_range_m)
        self.adopted = False  # a held pose from the world has placed the track (a bridge joining mid-run)

    def fold(self, report: LinkReport) -> None:
        """Fold what the link delivered since the last call."""
        self.track = fold(self.track, report, self.sonar)

    def adopt(self, pose: Pose) -> None:
        """The world's held pose of this robot (its bridge was down): the track is placed there and
        the link's next sample is anchored at it."""
        self.track = msgspec.structs.replace(self.track, x_m=pose.x_m, y_m=pose.y_m, theta_rad=pose.theta_rad,
                                             session=-1)
        self.adopted = True

    def readings(self, tick: int, t_ns: int) -> tuple[Pose, SonarScan]:
        """This robot's pose and sonar for ``tick``."""
        t, rid = self.track, self.robot_id
        return (Pose(tick=tick, t_ns=t_ns, robot_id=rid, x_m=t.x_m, y_m=t.y_m, theta_rad=t.theta_rad,
                     v_mps=t.v_mps, w_radps=t.w_radps, stalled=t.stalled),
                SonarScan(tick=tick, t_ns=t_ns, robot_id=rid, ranges_m=t.sonar_m, max_range_m=self.sonar.max_range_m))


class ReadingSource(Protocol):
    """The bridges' readings, as the coordinator sees them."""

    def take(self, tick: int) -> dict[str, Reading]: ...  # newest reading per robot, none after ``tick``
    def stats(self) -> dict[str, dict[str, object]]: ...
    def close(self) -> None: ...


class BridgeSonar(TrackSonar):
    """The world's sensor source in bridge mode: nothing for a robot whose bridge publishes its own
    readings; the last sonar for one whose bridge is down."""

    def __init__(self, tracks: dict[str, Track], down: set[str]) -> None:
        super().__init__(tracks)
        self.down = down

    def ranges(self, state: WorldState) -> Sequence[Sequence[float] | None]:
        return [self.tracks[r.id].sonar_m if r.id in self.down else None for r in state.robots]


class BridgesRun(ArcosRun):
    """One run whose robots are each served by their own ``fleet bridge`` process."""

    backend = "bridges"

    def __init__(self, scn: Scenario, seed: int, ns: str, source: ReadingSource) -> None:
        self.down: set[str] = {r.id for r in scn.robots}  # bridges not alive now (all, until they come)
        super().__init__(scn, seed, ns, source)  # type: ignore[arg-type]
        self.readings: ReadingSource = source
        self.seen: set[str] = set()  # bridges that were alive once
        self.agents_down: set[str] = set()
        self.losses = dict.fromkeys(self.robot_ids, 0)

    def sensing(self, tracks: dict[str, Track]) -> TrackSonar:
        return BridgeSonar(tracks, self.down)

    @property
    def wait_alive(self) -> tuple[tuple[str, str], ...]:
        """(role, name) of the liveliness tokens the world waits for besides the agents': every bridge."""
        return tuple(("bridge", rid) for rid in self.robot_ids)

    def attach(self, session: object) -> None:
        """The world's session is open: the readings' subscriber can be declared."""
        attach = getattr(self.readings, "attach", None)
        if attach is not None:
            attach(session)

    def on_presence(self, came: set[str], went: set[str]) -> list[tuple[str, Stamped]]:
        """Bridges that came or went (liveliness keys): events, and the robot out of or back in the formation."""
        out: list[tuple[str, Stamped]] = []
        for rid in self.robot_ids:
            key = keys.alive_key(self.ns, "bridge", rid)
            if key in went and rid not in self.down:
                self.down.add(rid)
                self.losses[rid] += 1
                log.warning("bridge %s lost (liveliness token gone): robot held stopped", rid)
                out.append(self.event("link-lost", rid, "bridge gone (liveliness token): robot held stopped, "
                                                        "out of the formation until its bridge is back"))
                self._membership(rid)
            elif key in came and rid in self.down:
                self.down.discard(rid)
                if rid in self.seen:
                    log.info("bridge %s is back: it rejoins", rid)
                    out.append(self.event("link-up", rid, "bridge back (liveliness token): rejoins the formation"))
                self.seen.add(rid)
                self._membership(rid)
        return out

    def agent_lost(self, robot_id: str) -> None:
        self.agents_down.add(robot_id)
        self._membership(robot_id)

    def agent_back(self, robot_id: str) -> None:
        self.agents_down.discard(robot_id)
        self._membership(robot_id)

    def _membership(self, rid: str) -> None:
        """Out of the formation while its agent or its (once seen) bridge is gone; back when both are."""
        if rid in self.agents_down or (rid in self.down and rid in self.seen):
            WorldRun.agent_lost(self, rid)
        else:
            WorldRun.agent_back(self, rid)

    def _fold(self, reports: object) -> list[tuple[str, Stamped]]:
        """Fold the bridges' newest readings into the tracks; a robot whose bridge is down is held."""
        for rid, (pose, scan) in self.readings.take(self.tick).items():
            if rid in self.down:
                continue
            t = self.tracks[rid]
            if pose is not None:
                t = msgspec.structs.replace(t, x_m=pose.x_m, y_m=pose.y_m, theta_rad=pose.theta_rad, v_mps=pose.v_mps,
                                            w_radps=pose.w_radps, stalled=pose.stalled, up=True)
            if scan is not None and len(scan.ranges_m) == N_SONAR:
                t = msgspec.structs.replace(t, sonar_m=tuple(scan.ranges_m))
            self.tracks[rid] = t
        for rid in self.down:
            self.tracks[rid] = msgspec.structs.replace(self.tracks[rid], v_mps=0.0, w_radps=0.0, stalled=False,
                                                       up=False)
        self.state = self._world_state()
        return []

    def outputs(self) -> list[tuple[str, Stamped]]:
        self._fold(None)
        return WorldRun.outputs(self)

    def advance(self, commands: dict[str, tuple[float, float]]) -> None:
        """Next tick: the bridges take their robots' commands from the agents themselves."""
        self.state = msgspec.structs.replace(self.state, tick=self.state.tick + 1)

    def summary(self) -> dict[str, object]:
        out = WorldRun.summary(self)
        out["backend"] = self.backend
        stats = self.readings.stats()
        out["links"] = {rid: {**stats.get(rid, {}), "bridge_losses": self.losses[rid], "up": rid not in self.down}
                        for rid in self.robot_ids}
        return out

    def close(self) -> None:
        self.readings.close()
