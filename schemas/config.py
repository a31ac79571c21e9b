"""Typed scenario and parameter tree, decoded from TOML with msgspec; errors name file, field, line."""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import UNSET, Meta, UnsetType

from schemas.errors import ConfigError
from schemas.messages import Box, Circle, Segment

PosFloat = Annotated[float, Meta(gt=0)]
NonNegFloat = Annotated[float, Meta(ge=0)]


def doc(text: str) -> Meta:
    """A field's meaning, for docs/SCENARIO.md (``python -m schemas.reference``) and the JSON Schema.

    Every field of a config Struct carries one: ``name: Annotated[type, doc("what it does")] = default``.
    The unit is in the name's suffix (_m, _s, _mps, ...), not in the text.
    """
    return Meta(description=text)


class Base(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every config Struct: frozen, keyword-only, unknown keys rejected."""


class DriveLimits(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The Pioneer 3-DX response model: drive limits, actuation delay and ARCOS firmware behaviour.

    Limits: docs/CONTROL.md section 7, MobileSim p3dx accelerations. The rest after MobileSim 0.9.8
    as measured (docs/PIONEER.md section 9); ``fleetmath.drive`` implements it, once, for
    the world (``sim`` backend and ``fleet pioneer-sim``) and the agents.

    Attributes:
        delay_s: command-to-motion delay [s]: the command for tick k is executed over tick
            k + n, n = round(delay_s / dt_s) whole ticks. MobileSim starts moving about 0.2 s
            after a VEL/RVEL and its SIPs show the motion about 0.3 s after it; a command
            delayed 3 ticks reproduces its weave (docs/ROBOT_MODEL.md). Agents are told it
            (AgentConfig.limits) and compensate it; on the ``arcos`` backend the robot has it.
        instant_reversal: a command whose sign is opposite to the current speed is reached in
            one tick, with no ramp through zero (MobileSim: +60 -> -60 deg/s within one SIP,
            Stage's ``accelerate()`` skips the deceleration on a sign change). False: decelerate
            to zero, then accelerate (a ramp).
        quantise: commands in ARCOS units: whole mm/s (VEL) and whole deg/s (RVEL).
    """

    v_max_mps: Annotated[PosFloat, doc(
        "top speed forward and back; a command over a limit is scaled down with w, keeping its curvature")] = 0.75
    w_max_radps: Annotated[PosFloat, doc("top turn rate (100 deg/s, as MobileSim clamps)")] = math.radians(100.0)
    accel_mps2: Annotated[PosFloat, doc("forward acceleration limit (rate limit on v per tick)")] = 0.3
    decel_mps2: Annotated[PosFloat, doc("braking limit (rate limit on v per tick)")] = 0.6
    w_accel_radps2: Annotated[PosFloat, doc("turn acceleration limit (rate limit on w per tick)")] = 1.74
    w_decel_radps2: Annotated[PosFloat, doc("turn deceleration limit (ARCOS SETRA with a negative value)")] = 1.74
    delay_s: Annotated[NonNegFloat, doc(
        "command-to-motion delay: the command for tick k acts over tick k + round(delay_s / dt_s) "
        "(MobileSim: about 0.3 s); agents are told it and compensate it")] = 0.3
    instant_reversal: Annotated[bool, doc(
        "a command of the opposite sign is reached in one tick, no ramp through zero (as MobileSim)")] = True
    quantise: Annotated[bool, doc("commands in ARCOS units: whole mm/s and whole deg/s")] = True


class SonarParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Sonar model: single ray on each transducer axis, optional seeded Gaussian noise."""

    min_range_m: Annotated[PosFloat, doc("shortest range a transducer reports")] = 0.1
    max_range_m: Annotated[PosFloat, doc("longest range; also the 'no echo' value (MobileSim: 5 m)")] = 5.0
    noise_std_m: Annotated[NonNegFloat, doc(
        "standard deviation of the Gaussian range noise (0: none), seeded by the scenario's seed")] = 0.0


class LeaderParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Leader goal seeking and sonar APF (docs/CONTROL.md sections 4 and 7)."""

    cruise_mps: Annotated[PosFloat, doc("cruise speed V of the goal attraction (eq. 1)")] = 0.40
    goal_tolerance_m: Annotated[PosFloat, doc("the goal counts as reached within this distance")] = 0.10
    d_slow_m: Annotated[PosFloat, doc(
        "inside this goal distance the attraction turns into a quadratic well and the leader slows")] = 1.0
    rho0_m: Annotated[PosFloat, doc("obstacle clearance below which sonar returns repel (rho0)")] = 0.8
    eta_m4ps: Annotated[PosFloat, doc("repulsion gain eta [m^4/s] (the force is in m/s)")] = 0.03
    f_rep_max_mps: Annotated[PosFloat, doc("cap on one obstacle's repulsion")] = 2.0
    rho_min_m: Annotated[PosFloat, doc("floor on the clearance in the repulsion formula, so it stays finite")] = 0.05
    cluster_gap_m: Annotated[PosFloat, doc(
        "sonar points closer than this belong to one obstacle (single-linkage clusters)")] = 0.6
    sonar_ids: Annotated[tuple[int, ...], doc(
        "transducers the leader uses (0-7 front, 8-15 rear)")] = (0, 1, 2, 3, 4, 5, 6, 7, 11, 12)
    memory_s: Annotated[NonNegFloat, doc("sonar points are remembered this long in the world frame")] = 1.0
    goal_scaling: Annotated[bool, doc(
        "scale repulsion by min(1, goal distance / rho0)^2 near the goal (goal near an obstacle)")] = True
    vortex_kappa: Annotated[NonNegFloat, doc(
        "circulation gain kappa: pass an obstacle ahead on the goal side (0: off)")] = 1.0
    vortex_release_s: Annotated[NonNegFloat, doc(
        "a head-on circulation side stays latched until no obstacle is within rho0 for this long")] = 2.0
    k_theta_ps: Annotated[PosFloat, doc("heading gain k_theta: w = k_theta * heading error")] = 1.0
    w_lead_max_radps: Annotated[PosFloat, doc("the leader's own turn-rate limit (45 deg/s)")] = math.radians(45.0)
    governor_margin: Annotated[PosFloat, doc(
        "fraction of the drive limits the slowest follower slot may use (leader governor)")] = 0.8
    escape: Annotated[bool, doc("boundary-following escape from APF local minima (U traps)")] = True
    stuck_window_s: Annotated[PosFloat, doc(
        "the leader is stuck when it moved less than stuck_displacement_m in this window")] = 10.0
    stuck_displacement_m: Annotated[PosFloat, doc(
        "net displacement over stuck_window_s below which the leader is stuck")] = 0.3
    wall_distance_m: Annotated[PosFloat, doc(
        "boundary following keeps the nearest obstacle point at this distance")] = 0.65
    wall_speed_mps: Annotated[PosFloat, doc("speed while following a boundary")] = 0.25
    leave_margin_m: Annotated[PosFloat, doc(
        "leave the boundary once this much closer to the goal than where it was hit (Bug2 rule)")] = 0.3
    stall_recover: Annotated[bool, doc("back off and turn when the wheels stall (ARIA's stall recovery)")] = True
    waypoint_tolerance_m: Annotated[PosFloat, doc("a waypoint counts as passed within this distance")] = 0.3
    compensate_delay: Annotated[bool, doc(
        "predict over limits.delay_s (agents/predict.py, a Smith predictor); false: the first wave's law")] = True
    planner: Annotated[bool, doc(
        "remember the sonar in an occupancy grid and head along a grid search to the goal over it, the APF "
        "kept as the reactive layer (agents/mapping.py, agents/planner.py); false: the paper's pure APF")] = True
    planner_rho0_m: Annotated[PosFloat, doc(
        "with the planner: the reactive layer's rho0 (the map keeps the path off obstacles; a full rho0 "
        "would hold the leader in front of every gap the path goes through; 0.15 lets it into a 0.9 m "
        "doorway of the generated worlds)")] = 0.15
    controller: Annotated[str | UnsetType, doc(
        "the controller this role runs: a built-in name (builtin, paper-apf, planner), a name registered by "
        "an installed package (entry point group pioneer_fleet.controllers) or package.module:Name; "
        "absent: builtin, the laws as this table configures them (docs/CONTROLLERS.md)")] = UNSET
    controller_params: Annotated[dict[str, Any] | UnsetType, doc(
        "the parameters of a controller that is not built in, checked against its Params")] = UNSET


class FollowerParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Follower law on the offset point, shell and safety filter (docs/CONTROL.md sections 2, 5, 7)."""

    offset_m: Annotated[PosFloat, doc("offset L of the controlled point h ahead of the axle")] = 0.20
    k1_ps: Annotated[PosFloat, doc("gain k1 of the follower law on the longitudinal slot error (eq. 7)")] = 1.0
    k2_ps: Annotated[PosFloat, doc("gain k2 of the follower law on the lateral slot error (eq. 7)")] = 1.0
    shell: Annotated[bool, doc(
        "protected shell (eq. 13): move the slot away from an obstacle inside shell_radius_m")] = True
    shell_radius_m: Annotated[PosFloat, doc("radius l_d of the protected shell around the robot centre")] = 0.6
    shell_rate_radps: Annotated[PosFloat, doc(
        "how fast the shell may shift the slot around the leader")] = math.radians(60.0)
    cbf: Annotated[bool, doc("control-barrier safety filter on h (false: the paper's shell alone)")] = True
    cbf_d_obs_m: Annotated[PosFloat, doc("distance D_obs the safety filter keeps h from sonar points")] = 0.65
    cbf_d_rob_m: Annotated[PosFloat, doc("distance D_rob the safety filter keeps h from other robots' centres")] = 0.75
    cbf_alpha_ps: Annotated[PosFloat, doc(
        "how fast the safety filter lets h close in on its margin, alpha (docs/CONTROL.md 7 says 0.3; "
        "0.5 keeps formations through passages)")] = 0.5
    cbf_range_m: Annotated[PosFloat, doc("sonar points farther than this from h are not constraints")] = 1.65
    memory_s: Annotated[NonNegFloat, doc("sonar points are remembered this long in the world frame")] = 1.0
    reverse_mode: Annotated[bool, doc("put h behind the axle (-L) while the leader backs up")] = True
    reverse_v_mps: Annotated[PosFloat, doc("the leader backs up when slower than -reverse_v_mps")] = 0.02
    reverse_hold_s: Annotated[NonNegFloat, doc("hysteresis time before entering or leaving reverse mode")] = 0.3
    slot_tolerance_m: Annotated[PosFloat, doc(
        "a follower is in its slot within this distance (for the run's success)")] = 0.10
    compensate_delay: Annotated[bool, doc(
        "predict over limits.delay_s (agents/predict.py, a Smith predictor); false: the first wave's law")] = True
    predict_accel: Annotated[bool, doc(
        "delay compensation: extrapolate the leader with its estimated acceleration")] = True
    breadcrumbs: Annotated[bool, doc(
        "when the way to the slot is blocked, follow the leader's own path (a column) until it is free "
        "(agents/breadcrumbs.py); false: always head for the slot")] = True
    trail_d_obs_m: Annotated[PosFloat, doc(
        "on the leader's trail the safety filter keeps h this far from sonar points instead of cbf_d_obs_m "
        "(the trail is a path the leader's body got through; 2 cbf_d_obs_m would not fit its gaps)")] = 0.32
    sonar_fix: Annotated[bool, doc(
        "correct the other robots' broadcast positions by where the follower's own sonar sees their bodies "
        "(agents/sighting.py): for odometry that errs, whose frames drift apart (docs/ODOMETRY.md)")] = False
    sonar_fix_gain: Annotated[Annotated[float, Meta(gt=0, le=1)], doc(
        "sonar_fix: the share of each tick's circle-fit step taken (0.2 at 10 Hz: about 0.5 s to settle)")] = 0.2
    sonar_fix_gate_m: Annotated[PosFloat, doc(
        "sonar_fix: a return is a robot's when within this of its corrected body surface")] = 0.15
    sonar_fix_max_m: Annotated[PosFloat, doc("sonar_fix: the largest correction of one robot's position")] = 1.0
    sonar_fix_body: Annotated[Literal["circle", "p3dx"], doc(
        "sonar_fix: the other robots' body as the fit sees it: circle (robot_radius_m, the sim backend's and "
        "pioneer-sim's bodies) or p3dx (the P3-DX's 511 x 425 mm box: MobileSim, real robots)")] = "circle"
    controller: Annotated[str | UnsetType, doc(
        "the controller this role runs: a built-in name (builtin, paper-shell, filtered), a name registered by "
        "an installed package (entry point group pioneer_fleet.controllers) or package.module:Name; "
        "absent: builtin, the laws as this table configures them (docs/CONTROLLERS.md)")] = UNSET
    controller_params: Annotated[dict[str, Any] | UnsetType, doc(
        "the parameters of a controller that is not built in, checked against its Params")] = UNSET


class OdometryModel(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How a simulated robot's odometry errs, after MobileSim's odometry error modes.

    The robot knows its pose only by integrating its own wheel motion; each error is a proportion of
    the motion of one axis that the odometry gets wrong: ``x_error`` of the distance driven forward
    [m/m], ``y_error`` of the sideways motion (what little a differential drive has over one arc),
    ``theta_error`` of the turn [rad/rad]. MobileSim's default is random_each_update with 0.0075 on
    each axis. The sonar and the collisions stay on the true pose; the agents see only the odometry.
    """

    mode: Annotated[Literal["none", "random_init", "random_each_update", "constant"], doc(
        "none: perfect odometry; random_init: each error drawn once per robot, uniformly within its bound; "
        "random_each_update: drawn anew every tick; constant: each error at its bound")] = "none"
    x_error: Annotated[Annotated[float, Meta(ge=0, le=0.5)], doc(
        "bound of the forward distance error (proportion, m/m)")] = 0.0075
    y_error: Annotated[Annotated[float, Meta(ge=0, le=0.5)], doc(
        "bound of the sideways motion error (proportion, m/m)")] = 0.0075
    theta_error: Annotated[Annotated[float, Meta(ge=0, le=0.5)], doc(
        "bound of the turn error (proportion, rad/rad)")] = 0.0075


class RobotSpec(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One robot of the scenario: id, role and start pose of its axle centre."""

    id: Annotated[Annotated[str, Meta(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$")], doc(
        "robot id: a letter, then letters, digits or _ (at most 32)")]
    role: Annotated[Literal["leader", "follower"], doc("leader (exactly one) or follower")]
    x_m: Annotated[float, doc("start x of the axle centre in the world frame")]
    y_m: Annotated[float, doc("start y of the axle centre in the world frame")]
    theta_deg: Annotated[float, doc("start heading, counter-clockwise from +x")] = 0.0
    controller: Annotated[str | UnsetType, doc(
        "this robot's controller while it has its scenario role (as [leader] / [follower] controller "
        "say; absent: its role's)")] = UNSET
    controller_params: Annotated[dict[str, Any] | UnsetType, doc(
        "the parameters of this robot's controller")] = UNSET
    odometry: Annotated[OdometryModel | UnsetType, doc(
        "this robot's odometry error model (absent: the scenario's [odometry])")] = UNSET


class Goal(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The leader's goal point (or a waypoint before it) in the world frame."""

    x_m: Annotated[float, doc("x in the world frame")]
    y_m: Annotated[float, doc("y in the world frame")]


class Obstacles(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Obstacles of the world: posts, boxes and thin walls. Known to the world only."""

    circles: Annotated[tuple[Circle, ...], doc("round posts: x_m, y_m, r_m")] = ()
    boxes: Annotated[tuple[Box, ...], doc("axis-aligned boxes: x_min_m, y_min_m, x_max_m, y_max_m")] = ()
    segments: Annotated[tuple[Segment, ...], doc("thin walls: x1_m, y1_m, x2_m, y2_m")] = ()


class FormationSwitch(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A scheduled switch: at sim time ``at_s``, or when the leader comes within
    ``near_m`` of (``x_m``, ``y_m``) when ``near_m`` > 0."""

    formation: Annotated[str, doc("formation to switch to (see the formations below)")]
    at_s: Annotated[NonNegFloat, doc("switch at this sim time (when near_m is 0)")] = 0.0
    x_m: Annotated[float, doc("x of the trigger point (with near_m > 0)")] = 0.0
    y_m: Annotated[float, doc("y of the trigger point (with near_m > 0)")] = 0.0
    near_m: Annotated[NonNegFloat, doc("switch when the leader comes this close to (x_m, y_m) (0: use at_s)")] = 0.0


class FailoverParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the fleet does when an agent is lost (its process dies or its link goes)."""

    succession: Annotated[tuple[str, ...], doc(
        "robot ids in the order they take over a lost leader; empty: the follower nearest the lost "
        "leader (ties: scenario order)")] = ()
    follower_loss: Annotated[Literal["close", "keep"], doc(
        "a lost follower: close (re-form over the robots left) or keep (its slot stays empty)")] = "close"
    fallback: Annotated[tuple[str, ...], doc(
        "formations tried, in order, when the one in force does not take the robots left")] = ("triangle", "line")


SquadId = Annotated[str, Meta(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$")]


class Squad(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One squad of a scenario with ``[[squads]]``: a leader, its followers, their formation and mission.

    Robots of other squads are obstacles to this squad (through their broadcast poses and the sonar).
    """

    id: Annotated[SquadId, doc("squad id: a letter, then letters, digits or _ (at most 32)")]
    leader: Annotated[str, doc("the squad's leader: a robot id with role = \"leader\"")]
    followers: Annotated[tuple[str, ...], doc(
        "the squad's followers (robot ids with role = \"follower\"); they take slots in this order")] = ()
    goal: Annotated[Goal, doc("the squad leader's final goal, [squads.goal]")]
    waypoints: Annotated[tuple[Goal, ...], doc(
        "points the squad's leader visits in order before its goal, [[squads.waypoints]]")] = ()
    formation: Annotated[str, doc("the squad's formation at the start")] = "line"
    spacing_m: Annotated[PosFloat, doc("neighbour spacing d of the squad's slots")] = 1.0
    schedule: Annotated[tuple[FormationSwitch, ...], doc(
        "the squad's scheduled formation switches, [[squads.schedule]] (near_m: its leader near the point)")] = ()
    succession: Annotated[tuple[str, ...], doc(
        "squad members in the order they take over a lost squad leader; empty: the squad-mate nearest it")] = ()


class Scenario(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A whole run: robots, goal, obstacles, formation, parameters, clock and seed.

    ``waypoints`` are visited by the leader in order before the final ``goal`` (each counts as
    reached within ``leader.waypoint_tolerance_m``); the run ends on the final goal only.
    """

    name: Annotated[str, doc(
        "scenario name, the default output folder runs/NAME: letters, digits, '.', '_' and '-', up to 100")]
    robots: Annotated[tuple[RobotSpec, ...], doc("the robots, [[robots]] tables; followers take slots in this order")]
    goal: Annotated[Goal, doc("the leader's final goal")]
    waypoints: Annotated[tuple[Goal, ...], doc(
        "points the leader visits in order before the goal, [[waypoints]] tables")] = ()
    description: Annotated[str, doc("free text")] = ""
    duration_s: Annotated[PosFloat, doc("the run ends after this sim time if the goal was not reached")] = 120.0
    seed: Annotated[Annotated[int, Meta(ge=0)], doc("seed of every random draw (sonar noise)")] = 0
    clock: Annotated[Literal["lockstep", "realtime"], doc(
        "lockstep (deterministic, as fast as the processes go) or realtime (10 Hz wall clock)")] = "lockstep"
    dt_s: Annotated[PosFloat, doc("control period: one tick")] = 0.1
    substeps: Annotated[Annotated[int, Meta(ge=1, le=100)], doc(
        "exact kinematic sub-steps of the simulator per tick")] = 10
    tick_timeout_s: Annotated[PosFloat, doc(
        "lockstep: a robot silent this long gets a zero command and a late-command event")] = 5.0
    formation: Annotated[str, doc("formation at the start")] = "line"
    spacing_m: Annotated[PosFloat, doc("neighbour spacing d of the formation slots")] = 1.0
    settle_s: Annotated[NonNegFloat, doc(
        "the goal counts once leader and followers stay within tolerance this long")] = 1.0
    robot_radius_m: Annotated[PosFloat, doc("body radius R of every robot (P3-DX: 0.25 m)")] = 0.25
    obstacles: Annotated[Obstacles, doc(
        "the world's obstacles, known to the world only ([obstacles] with circles, boxes, segments)")] = Obstacles()
    schedule: Annotated[tuple[FormationSwitch, ...], doc("scheduled formation switches, [[schedule]] tables")] = ()
    limits: Annotated[DriveLimits, doc("drive limits, [limits]")] = DriveLimits()
    sonar: Annotated[SonarParams, doc("sonar model, [sonar]")] = SonarParams()
    leader: Annotated[LeaderParams, doc("leader parameters, [leader]")] = LeaderParams()
    follower: Annotated[FollowerParams, doc("follower parameters, [follower]")] = FollowerParams()
    failover: Annotated[FailoverParams, doc("leader succession and lost followers, [failover]")] = FailoverParams()
    squads: Annotated[tuple[Squad, ...] | UnsetType, doc(
        "several formations in one world, [[squads]] tables: each robot in exactly one squad, each squad "
        "with its own leader, goal and formation (the top-level goal, waypoints, formation, spacing_m and "
        "schedule are then not used); absent: one squad of every robot, as the top level says")] = UNSET
    odometry: Annotated[OdometryModel | UnsetType, doc(
        "the robots' odometry error model in simulation, [odometry] (absent: perfect odometry); a robot's "
        "own odometry table replaces it for that robot")] = UNSET

    def odometry_of(self, index: int) -> OdometryModel:
        """The odometry error model of robot ``index`` (scenario order): its own, the scenario's, or none."""
        own = self.robots[index].odometry
        if not isinstance(own, UnsetType):
            return own
        return self.odometry if not isinstance(self.odometry, UnsetType) else OdometryModel(mode="none")

    @property
    def odometry_errs(self) -> bool:
        """Whether any robot's odometry errs (then the world records each robot's true pose beside it)."""
        return any(self.odometry_of(i).mode != "none" for i in range(len(self.robots)))

    @property
    def has_squads(self) -> bool:
        """Whether the scenario has ``[[squads]]`` tables."""
        return self.squads is not UNSET

    @property
    def squad_list(self) -> tuple[Squad, ...]:
        """The squads: the ``[[squads]]`` tables, or one squad of id "" made of the top-level keys."""
        if not isinstance(self.squads, UnsetType):
            return self.squads
        return (Squad(id="", leader=self.leader_id, followers=self.follower_ids, goal=self.goal,
                      waypoints=self.waypoints, formation=self.formation, spacing_m=self.spacing_m,
                      schedule=self.schedule, succession=self.failover.succession),)

    def squad_of(self, robot_id: str) -> Squad:
        """The squad robot ``robot_id`` belongs to (the single squad without ``[[squads]]``).

        Raises:
            ConfigError: no squad has that robot.
        """
        for sq in self.squad_list:
            if robot_id == sq.leader or robot_id in sq.followers:
                return sq
        raise ConfigError(f"robot {robot_id!r} is in no squad of scenario {self.name!r}")

    @property
    def leader_id(self) -> str:
        """Id of the leader robot (with ``[[squads]]``: the first squad's)."""
        if not isinstance(self.squads, UnsetType) and self.squads:
            return self.squads[0].leader
        return next(r.id for r in self.robots if r.role == "leader")

    @property
    def follower_ids(self) -> tuple[str, ...]:
        """Ids of the followers, in scenario order (slot order of the formation table)."""
        return tuple(r.id for r in self.robots if r.role == "follower")


class ControllerSpec(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A controller by name with its parameters (not yet checked against its Params)."""

    name: str = "builtin"
    params: dict[str, Any] = {}


def controller_specs(scn: Scenario, robot_id: str) -> tuple[ControllerSpec, ControllerSpec]:
    """Robot ``robot_id``'s controller as (leader, follower): its own ``controller`` for its scenario
    role, the role table's otherwise."""
    robot = next(r for r in scn.robots if r.id == robot_id)
    out = []
    for role, table in (("leader", scn.leader), ("follower", scn.follower)):
        src = robot if robot.role == role and not isinstance(robot.controller, UnsetType) else table
        name = src.controller if isinstance(src.controller, str) else "builtin"
        params = src.controller_params if isinstance(src.controller_params, dict) else {}
        out.append(ControllerSpec(name=name, params=params))
    return out[0], out[1]


class AgentConfig(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the world tells an agent that asks for its configuration: never the map."""

    robot_id: str
    role: Literal["leader", "follower"]
    leader_id: str
    robots: tuple[str, ...]
    dt_s: float
    goal: Goal
    robot_radius_m: float
    limits: DriveLimits
    sonar: SonarParams
    leader: LeaderParams
    follower: FollowerParams
    waypoints: tuple[Goal, ...] = ()
    squad: str = ""
    squad_robots: tuple[str, ...] = ()
    """The robots of this agent's squad (leader first), with ``[[squads]]``; empty: every robot."""
    seed: int = 0
    """The run's seed (controllers draw from a generator seeded with it)."""
    controllers: tuple[ControllerSpec, ControllerSpec] = (ControllerSpec(), ControllerSpec())
    """This robot's controller as leader and as follower (``controller_specs``)."""


def agent_config(scn: Scenario, robot_id: str, seed: int | None = None) -> AgentConfig:
    """The configuration the world hands to agent ``robot_id`` (``seed``: the run's, default the scenario's).

    Raises:
        ConfigError: if the scenario has no such robot.
    """
    roles = {r.id: r.role for r in scn.robots}
    if robot_id not in roles:
        raise ConfigError(f"no robot {robot_id!r} in scenario {scn.name!r} (robots: {', '.join(roles)})")
    sq = scn.squad_of(robot_id)
    return AgentConfig(
        robot_id=robot_id,
        role=roles[robot_id],
        leader_id=sq.leader,
        robots=tuple(roles),
        dt_s=scn.dt_s,
        goal=sq.goal,
        robot_radius_m=scn.robot_radius_m,
        limits=scn.limits,
        sonar=scn.sonar,
        leader=scn.leader,
        follower=scn.follower,
        waypoints=sq.waypoints,
        squad=sq.id,
        squad_robots=(sq.leader, *sq.followers) if scn.has_squads else (),
        seed=scn.seed if seed is None else seed,
        controllers=controller_specs(scn, robot_id),
    )


_ENUMS = {"role": ("leader", "follower"), "clock": ("lockstep", "realtime")}
_PATH_RE = re.compile(r"at `\$(?P<path>[^`]*)`")


def _nested(name: str, counts: dict[str, int]) -> str:
    """``squads.goal`` inside the second ``[[squads]]`` is ``squads[1].goal`` (msgspec's path)."""
    head, dot, rest = name.partition(".")
    if dot and head in counts and "[" not in head:
        return f"{head}[{counts[head]}].{rest}"
    return name


def _key_lines(text: str) -> dict[str, int]:
    """Map each dotted key path of a TOML text (``robots[1].x_m``) to its 1-based line.

    A plain line scanner: it understands tables, arrays of tables and ``key = value`` lines,
    enough to point a user at the line of a bad field.
    """
    lines: dict[str, int] = {}
    counts: dict[str, int] = {}
    prefix = ""
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if m := re.fullmatch(r"\[\[\s*([A-Za-z0-9_.\-]+)\s*\]\]", line):
            name = _nested(m.group(1), counts)
            counts[name] = counts.get(name, -1) + 1
            prefix = f"{name}[{counts[name]}]"
            lines.setdefault(prefix, no)
        elif m := re.fullmatch(r"\[\s*([A-Za-z0-9_.\-]+)\s*\]", line):
            prefix = _nested(m.group(1), counts)
            lines.setdefault(prefix, no)
        elif m := re.match(r"([A-Za-z0-9_\-\"]+)\s*=", line):
            key = m.group(1).strip('"')
            lines.setdefault(f"{prefix}.{key}" if prefix else key, no)
    return lines


def _line_of(text: str, path: str) -> int | None:
    """Best line for a msgspec error path like ``.robots[1].x_m`` (or its nearest parent)."""
    table = _key_lines(text)
    path = path.lstrip(".")
    # msgspec writes nested arrays of tables as `obstacles.circles[0]`; so does the scanner.
    while path:
        if path in table:
            return table[path]
        cut = max(path.rfind("."), path.rfind("["))
        path = path[:cut] if cut > 0 else ""
    return None


def field_location(text: str, source: str, path: str) -> str:
    """``FILE:LINE`` of a field path in a scenario text (``FILE`` alone when the line is not found)."""
    line = _line_of(text, path) if text else None
    return f"{source}:{line}" if line else source


def _all_fields() -> set[str]:
    names: set[str] = set()
    for typ in (Scenario, DriveLimits, SonarParams, LeaderParams, FollowerParams, RobotSpec, Goal, Obstacles,
                FormationSwitch, Circle, Box, Segment, Squad):
        names |= {f.encode_name for f in msgspec.structs.fields(typ)}
    return names


def _suggest(field: str) -> str:
    """A did-you-mean hint; a name without its unit suffix (``k1`` for ``k1_ps``) finds the full name."""
    names = sorted(_all_fields())
    prefixed = sorted((n for n in names if n.startswith(field + "_")), key=len)
    close = prefixed[:1] or difflib.get_close_matches(field, names, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _validate(scn: Scenario) -> list[tuple[str, str]]:
    """Cross-field checks msgspec cannot express: (field path, message) pairs."""
    errs: list[tuple[str, str]] = []
    roles = [r.role for r in scn.robots]
    if not scn.has_squads and roles.count("leader") != 1:
        errs.append(("robots", f"expected exactly one robot with role = \"leader\", found {roles.count('leader')}"))
    seen: set[str] = set()
    for i, r in enumerate(scn.robots):
        if r.id in seen:
            errs.append((f"robots[{i}].id", f"duplicate robot id {r.id!r}"))
        seen.add(r.id)
    errs += _check_squads(scn)
    for i, c in enumerate(scn.obstacles.circles):
        if c.r_m <= 0:
            errs.append((f"obstacles.circles[{i}].r_m", f"expected a radius > 0, got {c.r_m}"))
    for i, b in enumerate(scn.obstacles.boxes):
        if b.x_max_m <= b.x_min_m or b.y_max_m <= b.y_min_m:
            errs.append((f"obstacles.boxes[{i}]", "expected x_max_m > x_min_m and y_max_m > y_min_m"))
    for i, rid in enumerate(scn.failover.succession):
        if rid not in seen:
            errs.append((f"failover.succession[{i}]", f"no robot {rid!r} (robots: {', '.join(seen)})"))
    return errs


def _check_squad_members(scn: Scenario, i: int, sq: Squad, owner: dict[str, str]) -> list[tuple[str, str]]:
    """One squad's leader and followers: known robots of the right role, in no other squad."""
    errs: list[tuple[str, str]] = []
    roles = {r.id: r.role for r in scn.robots}
    members = [(f"squads[{i}].leader", sq.leader, "leader")] + [
        (f"squads[{i}].followers[{j}]", rid, "follower") for j, rid in enumerate(sq.followers)]
    for path, rid, role in members:
        if rid not in roles:
            errs.append((path, f"no robot {rid!r} (robots: {', '.join(roles)})"))
        elif rid in owner:
            errs.append((path, f"robot {rid!r} is already in squad {owner[rid]!r}: a robot is in one squad only"))
        elif roles[rid] != role:
            errs.append((path, f"robot {rid!r} has role = \"{roles[rid]}\", expected \"{role}\" in a squad's {role}s"
                         if role == "follower" else f"robot {rid!r} has role = \"{roles[rid]}\", a squad's leader "
                         "must have role = \"leader\""))
        else:
            owner[rid] = sq.id
    for j, rid in enumerate(sq.succession):
        if rid != sq.leader and rid not in sq.followers:
            errs.append((f"squads[{i}].succession[{j}]", f"robot {rid!r} is not in squad {sq.id!r}"))
    return errs


def _check_squads(scn: Scenario) -> list[tuple[str, str]]:
    """``[[squads]]``: unique ids, every robot in exactly one squad, no top-level mission beside them."""
    if isinstance(scn.squads, UnsetType):
        return []
    if not scn.squads:
        return [("squads", "expected at least one [[squads]] table")]
    errs: list[tuple[str, str]] = []
    ids: set[str] = set()
    owner: dict[str, str] = {}
    for i, sq in enumerate(scn.squads):
        if sq.id in ids:
            errs.append((f"squads[{i}].id", f"duplicate squad id {sq.id!r}"))
        ids.add(sq.id)
        errs += _check_squad_members(scn, i, sq, owner)
    for i, r in enumerate(scn.robots):
        if r.id not in owner and not errs:
            errs.append((f"robots[{i}].id", f"robot {r.id!r} is in no squad (each robot is in exactly one [[squads]])"))
    for key in ("waypoints", "schedule"):
        if getattr(scn, key):
            errs.append((f"{key}[0]", f"with [[squads]], {key} belong to each squad ([[squads.{key}]]), "
                         "not the top level"))
    if scn.failover.succession:
        errs.append(("failover.succession", "with [[squads]], succession belongs to each squad (squads.succession)"))
    return errs


def _check_formations(scn: Scenario) -> list[tuple[str, str]]:
    from fleetmath.formations import FORMATIONS, slot_offsets  # pure table; imported late

    errs: list[tuple[str, str]] = []
    if scn.has_squads:
        names = [(f"squads[{i}].formation", sq.formation, 1 + len(sq.followers), sq.spacing_m)
                 for i, sq in enumerate(scn.squad_list)] + [
            (f"squads[{i}].schedule[{j}].formation", sw.formation, 1 + len(sq.followers), sq.spacing_m)
            for i, sq in enumerate(scn.squad_list) for j, sw in enumerate(sq.schedule)]
    else:
        n = len(scn.robots)
        names = [("formation", scn.formation, n, scn.spacing_m)] + [
            (f"schedule[{i}].formation", s.formation, n, scn.spacing_m) for i, s in enumerate(scn.schedule)
        ]
    for i, name in enumerate(scn.failover.fallback):
        if name not in FORMATIONS:
            errs.append((f"failover.fallback[{i}]", f"unknown formation {name!r}"))
    for path, name, n, spacing in names:
        if name not in FORMATIONS:
            errs.append((path, f"unknown formation {name!r}; expected one of {', '.join(sorted(FORMATIONS))}"))
            continue
        try:
            slot_offsets(name, n, spacing)
        except ValueError as exc:
            errs.append((path, str(exc)))
    return errs


def _start_clearance(x: float, y: float, o: Obstacles) -> float:
    """Clearance of a start position from the scenario's obstacles (``fleetmath.shapes``, as the world)."""
    from fleetmath.shapes import box_clearance, circle_clearance, segment_clearance  # pure math; imported late

    best = math.inf
    for c in o.circles:
        best = min(best, circle_clearance(x, y, c.x_m, c.y_m, c.r_m))
    for b in o.boxes:
        best = min(best, box_clearance(x, y, b.x_min_m, b.y_min_m, b.x_max_m, b.y_max_m))
    for sg in o.segments:
        best = min(best, segment_clearance(x, y, sg.x1_m, sg.y1_m, sg.x2_m - sg.x1_m, sg.y2_m - sg.y1_m))
    return best


def _check_starts(scn: Scenario) -> list[tuple[str, str]]:
    """A robot starting inside an obstacle or another robot could never move (stall rule)."""
    r = scn.robot_radius_m
    for i, rb in enumerate(scn.robots):
        c = _start_clearance(float(rb.x_m), float(rb.y_m), scn.obstacles)
        if c < r:
            what = f"robot {rb.id} starts {c:.3f} m from an obstacle, closer than its radius {r} m"
            return [(f"robots[{i}].x_m", what)]
        for j, other in enumerate(scn.robots[:i]):
            d = math.hypot(rb.x_m - other.x_m, rb.y_m - other.y_m)
            if d < 2 * r:
                return [(f"robots[{i}].x_m", f"robot {rb.id} starts {d:.3f} m from robot {other.id} (index {j}), "
                         f"closer than two radii {2 * r} m")]
    return []


MAX_NAME = 100
NAME_RE = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._-]{{0,{MAX_NAME - 1}}}")
"""A scenario name: it names the run's folder (runs/NAME/...), so a safe file name of one path part,
never ``..``, a separator or a control character."""

MAX_MAGNITUDE = 1e6
"""No number in a scenario may be larger than this (1000 km, 10^6 s, ...): it must cross the wire
as JSON and stay meaningful; NaN and infinity are refused for the same reason."""
RANGES: dict[str, tuple[float, float]] = {
    "dt_s": (0.01, 1.0), "duration_s": (0.0, 1e5), "robot_radius_m": (0.05, 5.0), "spacing_m": (0.1, 100.0),
    "tick_timeout_s": (0.05, 600.0), "settle_s": (0.0, 600.0),
}
"""Sane bounds [lo, hi] of top-level quantities (besides the types' own constraints)."""


def _walk(node: object, path: str) -> list[tuple[str, object]]:
    """Every leaf value of a decoded config tree, with its field path (robots[1].x_m, ...)."""
    if isinstance(node, msgspec.Struct):
        out = []
        for f in msgspec.structs.fields(node):
            out += _walk(getattr(node, f.name), f"{path}.{f.name}" if path else f.name)
        return out
    if isinstance(node, tuple | list):
        return [leaf for i, v in enumerate(node) for leaf in _walk(v, f"{path}[{i}]")]
    if isinstance(node, dict):  # a controller's own params: free-form, but they too cross the wire as JSON
        return [leaf for k, v in node.items() for leaf in _walk(v, f"{path}.{k}")]
    return [(path, node)]


def _check_values(scn: Scenario) -> list[tuple[str, str]]:
    """Numbers the wire can carry and a run can use: finite, bounded, in range; names not empty."""
    errs: list[tuple[str, str]] = []
    for path, v in _walk(scn, ""):
        if isinstance(v, float) and not (math.isfinite(v) and abs(v) <= MAX_MAGNITUDE):
            errs.append((path, f"expected a finite number of magnitude <= {MAX_MAGNITUDE:g}, got {v!r}"))
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > 2**53:
            errs.append((path, f"expected an integer of magnitude <= 2^53, got {v}"))
    for name, (lo, hi) in RANGES.items():
        v = getattr(scn, name)
        if not lo <= v <= hi:
            errs.append((name, f"expected {lo:g} <= {name} <= {hi:g}, got {v!r}"))
    if scn.sonar.min_range_m >= scn.sonar.max_range_m:
        errs.append(("sonar.min_range_m", f"expected min_range_m < max_range_m ({scn.sonar.max_range_m}), "
                                          f"got {scn.sonar.min_range_m}"))
    for i, sid in enumerate(scn.leader.sonar_ids):
        if not 0 <= sid <= 15:
            errs.append((f"leader.sonar_ids[{i}]", f"expected a transducer id 0-15, got {sid}"))
    if not NAME_RE.fullmatch(scn.name):
        errs.append(("name", f"expected a name of 1-{MAX_NAME} letters, digits, '.', '_' or '-', starting with a "
                             f"letter or digit (it names the run's folder runs/NAME), got {scn.name[:80]!r}"))
    return errs


def decode_scenario(data: bytes | str, source: str = "<scenario>") -> Scenario:
    """Decode and validate a scenario TOML text.

    Raises:
        ConfigError: ``FILE:LINE: field PATH: what was expected``, for the first problem found.
    """
    try:
        text = data.decode() if isinstance(data, bytes) else data
    except UnicodeDecodeError as exc:
        bad = exc.object[exc.start]
        raise ConfigError(f"{source}: not UTF-8 text: byte 0x{bad:02x} at offset {exc.start}") from None
    try:
        scn = msgspec.toml.decode(text.encode(), type=Scenario)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        m = _PATH_RE.search(msg)
        path = m.group("path") if m else ""
        what = _PATH_RE.sub("", msg).strip().rstrip("-").strip()
        if what.startswith("Object contains unknown field"):
            field = what.split("`")[1] if "`" in what else ""
            path = f"{path}.{field}" if field else path
            what = f"unknown field {field!r}" + _suggest(field)
        if what.startswith("Invalid enum value"):
            choices = _ENUMS.get(path.rsplit(".", 1)[-1])
            what += f"; expected one of {', '.join(choices)}" if choices else ""
        line = _line_of(text, path) if path else None
        where = f"{source}:{line}" if line else source
        field = path.lstrip(".") or "(top level)"
        raise ConfigError(f"{where}: field {field}: {what}") from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    errs = _check_values(scn) or _validate(scn) or _check_formations(scn) or _check_starts(scn)
    if errs:
        path, what = errs[0]
        line = _line_of(text, path)
        where = f"{source}:{line}" if line else source
        raise ConfigError(f"{where}: field {path}: {what}")
    return scn


def load_scenario(path: str | Path) -> Scenario:
    """Read and decode a scenario file.

    Raises:
        ConfigError: the file cannot be read or is not a valid scenario.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read scenario file: {exc.strerror}") from None
    return decode_scenario(data, str(p))
