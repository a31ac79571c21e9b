"""The ``sim`` backend's world behind ARCOS sessions, one per robot, as MobileSim serves its robots.

Pure core of ``fleet pioneer-sim`` (the sockets are in arcos/sim_server.py): every robot of
the scenario has a ServerSession (MobileSim identity and quantisation: heading in whole degrees,
rotational velocity in whole deg/s, motors enabled for the first session, disabled after every
disconnect, odometry reset to 0 on disconnect while the true pose persists). ``step()`` is one
sim update: the sessions' commands go through world/sim.py's ``world_step`` (the scenario's
limits, collisions, Stage-like stall) and ``sense`` (16 single-ray sonars), and each streaming
session gets its SIP: odometric pose, wheel and rotational velocities, both stall bits when
stalled, all 16 sonar readings in mm (5000 = no echo). E-STOP zeroes the robot's velocity at once
(and the commands in flight).

As MobileSim: the response model is the scenario's (``[limits]``, with its actuation delay);
MOVE/HEAD/DHEAD run as position control in the session (arcos/session.py); a client's
SETA/SETRA change that robot's accelerations until it disconnects, and CONFIG reports the current
values; SIM_SET_POSE moves the true pose (odometry goes on unchanged); with SIM_STAT 2 the SIMSTAT
packet goes out just before each SIP, as MobileSim sends it. A scenario's odometry error model
(``[odometry]``, ``robots[i].odometry``: MobileSim's ``--odom-error-mode``) runs as in the sim
backend (world/odometry.py, the same seeded draws): the SIP's pose and velocities are the erring
odometry's, SIMSTAT tells the true pose and the errors in force; without one, odometry is exact.
"""

from __future__ import annotations

import math

import msgspec

from arcos.session import NO_ECHO_MM, ServerSession
from fleetmath.drive import STOP, VelocityCommand
from schemas.config import DriveLimits, Scenario
from world import odometry
from world.geometry import wrap_angle
from world.sim import WorldState, initial_state, obstacles_of, sense, world_step

IDENT = ("MobileSim", "Pioneer", "p3dx")  # SYNC2 strings MobileSim sends, so ARIA programs treat us alike


def sonar_mm(ranges_m: tuple[float, ...], max_range_m: float) -> list[int]:
    """Ranges in metres -> SIP readings in mm; max range (no echo) reads 5000."""
    return [NO_ECHO_MM if r >= max_range_m else min(NO_ECHO_MM, round(r * 1000.0)) for r in ranges_m]


class PioneerSim:
    """N ARCOS robots over one simulated world. No I/O, no clock: ``step()`` is one SIP cycle."""

    def __init__(self, scn: Scenario, seed: int) -> None:
        self.scn, self.seed = scn, seed
        self.obstacles = obstacles_of(scn)
        self.state: WorldState = initial_state(scn, self.obstacles)
        self.odometry = odometry.initial(scn, self.state.robots, seed)  # None per robot: exact odometry
        lim = scn.limits
        rot_acc = round(math.degrees(lim.w_accel_radps2))
        config = {"trans_vel_max": round(lim.v_max_mps * 1000), "rot_vel_max": round(math.degrees(lim.w_max_radps)),
                  "trans_accel": round(lim.accel_mps2 * 1000), "trans_decel": round(lim.decel_mps2 * 1000),
                  "rot_accel": rot_acc, "rot_decel": rot_acc, "sip_cycle_ms": round(scn.dt_s * 1000)}
        self.config = config
        self.sessions: tuple[ServerSession, ...] = tuple(
            ServerSession(*IDENT, motors_enabled=True, mobilesim_units=True) for _ in scn.robots
        )
        for session, r in zip(self.sessions, self.state.robots, strict=True):
            session.config_values = dict(config)
            session.observe((r.x_m, r.y_m, r.theta_rad), 0.0, 0.0)  # odometry starts at the start pose

    @property
    def robot_ids(self) -> tuple[str, ...]:
        """Robot ids in scenario order (robot i is served on port + i)."""
        return tuple(r.id for r in self.scn.robots)

    def handle(self, index: int, pid: int, payload: bytes) -> list[bytes]:
        """One client packet for robot ``index``; returns the replies (SYNC echoes, CONFIG, SIMSTAT).
        A SIM_SET_POSE takes effect at once, as on MobileSim (a SIM_STAT right after it sees it)."""
        replies = self.sessions[index].handle(pid, payload)
        if self.sessions[index].set_pose is not None:
            self._apply_set_poses()
        return replies

    def disconnect(self, index: int) -> None:
        """Robot ``index``'s client went away (or sent CLOSE): stop, motors off, odometry reset."""
        session = self.sessions[index]
        session.disconnect()
        session.closed = False
        session.limits, session.config_values = {}, dict(self.config)  # a new session starts from the model

    def _commands(self) -> dict[str, VelocityCommand]:
        out = {}
        for session, r in zip(self.sessions, self.state.robots, strict=True):
            active = session.streaming and session.motors_enabled
            out[r.id] = session.velocity_command() if active else STOP
        return out

    def _limits(self) -> tuple[DriveLimits, ...]:
        """Each robot's response model: the scenario's, with its client's SETA/SETRA."""
        base = self.scn.limits
        out = []
        for s in self.sessions:
            lim = s.limits
            out.append(base if not lim else msgspec.structs.replace(
                base, accel_mps2=lim.get("accel", base.accel_mps2), decel_mps2=lim.get("decel", base.decel_mps2),
                w_accel_radps2=lim.get("rot_accel", base.w_accel_radps2),
                w_decel_radps2=lim.get("rot_decel", base.w_decel_radps2)))
        return tuple(out)

    def _apply_set_poses(self) -> None:
        robots = []
        for s, r in zip(self.sessions, self.state.robots, strict=True):
            if s.set_pose is not None:
                x, y, th = s.set_pose
                r = msgspec.structs.replace(r, x_m=x, y_m=y, theta_rad=wrap_angle(th))
                s.moved_to((r.x_m, r.y_m, r.theta_rad))
                s.set_pose = None
            robots.append(r)
        self.state = msgspec.structs.replace(self.state, robots=tuple(robots))

    def _apply_estops(self) -> None:
        robots = tuple(
            msgspec.structs.replace(r, v_mps=0.0, w_radps=0.0, queue=((0.0, 0.0),) * len(r.queue))
            if s.halt_pending else r
            for s, r in zip(self.sessions, self.state.robots, strict=True)
        )
        for s in self.sessions:
            s.halt_pending = False
        self.state = msgspec.structs.replace(self.state, robots=robots)

    def step(self) -> list[bytes]:
        """One sim update; returns per robot the bytes to send (SIP, SIMSTAT) or b"" if not streaming."""
        self._apply_estops()
        self._apply_set_poses()
        before = self.state
        self.state = world_step(self.state, self._commands(), self.scn, self.obstacles, self._limits())
        self.odometry = odometry.step_all(self.odometry, before.robots, self.state.robots, self.scn, self.seed,
                                          before.tick)
        ranges = sense(self.state, self.scn, self.obstacles, self.seed)
        out = []
        for session, r, odo, rng in zip(self.sessions, self.state.robots, self.odometry, ranges, strict=True):
            x, y, th, v, w = odometry.believed(odo, r)
            session.observe((r.x_m, r.y_m, r.theta_rad), r.v_mps, r.w_radps, None if odo is None else (x, y, th),
                            (0.0, 0.0, 0.0) if odo is None else (odo.ex, odo.ey, odo.eth))
            data = b""
            if session.streaming:
                if session.sim_stat_mode == 2:  # MobileSim sends it just before the SIP
                    data += session.sim_stat_packet()
                data += session.make_sip(v, w, r.stalled, sonar_mm(rng, self.scn.sonar.max_range_m))
            out.append(data)
        return out
