"""Typed scenario and parameter tree, decoded from TOML with msgspec; errors name file, field, line."""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from schemas.errors import ConfigError
from schemas.messages import Box, Circle, Segment

PosFloat = Annotated[float, Meta(gt=0)]
NonNegFloat = Annotated[float, Meta(ge=0)]


class Base(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every config Struct: frozen, keyword-only, unknown keys rejected."""


class DriveLimits(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The Pioneer 3-DX response model: drive limits, actuation delay and ARCOS firmware behaviour.

    Limits: CONTROL.md section 7, MobileSim p3dx accelerations. The rest after MobileSim 0.9.8
    as measured (PIONEER.md section 9, issue 15); ``fleetmath.drive`` implements it, once, for
    the world (``sim`` backend and ``fleet pioneer-sim``) and the agents.

    Attributes:
        delay_s: command-to-motion delay [s]: the command for tick k is executed over tick
            k + n, n = round(delay_s / dt_s) whole ticks. MobileSim starts moving about 0.2 s
            after a VEL/RVEL and its SIPs show the motion about 0.3 s after it; a command
            delayed 3 ticks reproduces its weave (README, "The robot model"). Agents are told it
            (AgentConfig.limits) and compensate it; on the ``arcos`` backend the robot has it.
        instant_reversal: a command whose sign is opposite to the current speed is reached in
            one tick, with no ramp through zero (MobileSim: +60 -> -60 deg/s within one SIP,
            Stage's ``accelerate()`` skips the deceleration on a sign change). False: decelerate
            to zero, then accelerate (a ramp).
        quantise: commands in ARCOS units: whole mm/s (VEL) and whole deg/s (RVEL).
    """

    v_max_mps: PosFloat = 0.75
    w_max_radps: PosFloat = math.radians(100.0)
    accel_mps2: PosFloat = 0.3
    decel_mps2: PosFloat = 0.6
    w_accel_radps2: PosFloat = 1.74
    w_decel_radps2: PosFloat = 1.74  # ARCOS SETRA -: rotational deceleration
    delay_s: NonNegFloat = 0.3
    instant_reversal: bool = True
    quantise: bool = True


class SonarParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Sonar model: single ray on each transducer axis, optional seeded Gaussian noise."""

    min_range_m: PosFloat = 0.1
    max_range_m: PosFloat = 5.0
    noise_std_m: NonNegFloat = 0.0


class LeaderParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Leader goal seeking and sonar APF (CONTROL.md sections 4 and 7)."""

    cruise_mps: PosFloat = 0.40
    goal_tolerance_m: PosFloat = 0.10
    d_slow_m: PosFloat = 1.0
    rho0_m: PosFloat = 0.8
    eta_m4ps: PosFloat = 0.03
    f_rep_max_mps: PosFloat = 2.0
    rho_min_m: PosFloat = 0.05
    cluster_gap_m: PosFloat = 0.6
    sonar_ids: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 11, 12)
    memory_s: NonNegFloat = 1.0
    goal_scaling: bool = True
    vortex_kappa: NonNegFloat = 1.0
    vortex_release_s: NonNegFloat = 2.0
    k_theta_ps: PosFloat = 1.0
    w_lead_max_radps: PosFloat = math.radians(45.0)
    governor_margin: PosFloat = 0.8
    escape: bool = True
    stuck_window_s: PosFloat = 10.0
    stuck_displacement_m: PosFloat = 0.3
    wall_distance_m: PosFloat = 0.65
    wall_speed_mps: PosFloat = 0.25
    leave_margin_m: PosFloat = 0.3
    stall_recover: bool = True
    waypoint_tolerance_m: PosFloat = 0.3
    compensate_delay: bool = True  # predict over limits.delay_s (agents/predict.py); false: the first wave's law


class FollowerParams(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Follower law on the offset point, shell and safety filter (CONTROL.md sections 2, 5, 7)."""

    offset_m: PosFloat = 0.20
    k1_ps: PosFloat = 1.0
    k2_ps: PosFloat = 1.0
    shell: bool = True
    shell_radius_m: PosFloat = 0.6
    shell_rate_radps: PosFloat = math.radians(60.0)
    cbf: bool = True
    cbf_d_obs_m: PosFloat = 0.65
    cbf_d_rob_m: PosFloat = 0.75
    cbf_alpha_ps: PosFloat = 0.5  # CONTROL.md 7: 0.3; 0.5 keeps formations through passages
    cbf_range_m: PosFloat = 1.65
    memory_s: NonNegFloat = 1.0
    reverse_mode: bool = True
    reverse_v_mps: PosFloat = 0.02
    reverse_hold_s: NonNegFloat = 0.3
    slot_tolerance_m: PosFloat = 0.10
    compensate_delay: bool = True  # predict over limits.delay_s (agents/predict.py); false: the first wave's law
    predict_accel: bool = True  # delay compensation: extrapolate the leader with its estimated acceleration


class RobotSpec(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One robot of the scenario: id, role and start pose of its axle centre."""

    id: Annotated[str, Meta(pattern=r"^[A-Za-z][A-Za-z0-9_]{0,31}$")]
    role: Literal["leader", "follower"]
    x_m: float
    y_m: float
    theta_deg: float = 0.0


class Goal(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The leader's goal point (or a waypoint before it) in the world frame."""

    x_m: float
    y_m: float


class Obstacles(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Obstacles of the world: posts, boxes and thin walls. Known to the world only."""

    circles: tuple[Circle, ...] = ()
    boxes: tuple[Box, ...] = ()
    segments: tuple[Segment, ...] = ()


class FormationSwitch(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A scheduled switch: at sim time ``at_s``, or when the leader comes within
    ``near_m`` of (``x_m``, ``y_m``) when ``near_m`` > 0."""

    formation: str
    at_s: NonNegFloat = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    near_m: NonNegFloat = 0.0


class Scenario(Base, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A whole run: robots, goal, obstacles, formation, parameters, clock and seed.

    ``waypoints`` are visited by the leader in order before the final ``goal`` (each counts as
    reached within ``leader.waypoint_tolerance_m``); the run ends on the final goal only.
    """

    name: str
    robots: tuple[RobotSpec, ...]
    goal: Goal
    waypoints: tuple[Goal, ...] = ()
    description: str = ""
    duration_s: PosFloat = 120.0
    seed: Annotated[int, Meta(ge=0)] = 0
    clock: Literal["lockstep", "realtime"] = "lockstep"
    dt_s: PosFloat = 0.1
    substeps: Annotated[int, Meta(ge=1, le=100)] = 10
    tick_timeout_s: PosFloat = 5.0
    formation: str = "line"
    spacing_m: PosFloat = 1.0
    settle_s: NonNegFloat = 1.0
    robot_radius_m: PosFloat = 0.25
    obstacles: Obstacles = Obstacles()
    schedule: tuple[FormationSwitch, ...] = ()
    limits: DriveLimits = DriveLimits()
    sonar: SonarParams = SonarParams()
    leader: LeaderParams = LeaderParams()
    follower: FollowerParams = FollowerParams()

    @property
    def leader_id(self) -> str:
        """Id of the (single) leader robot."""
        return next(r.id for r in self.robots if r.role == "leader")

    @property
    def follower_ids(self) -> tuple[str, ...]:
        """Ids of the followers, in scenario order (slot order of the formation table)."""
        return tuple(r.id for r in self.robots if r.role == "follower")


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


def agent_config(scn: Scenario, robot_id: str) -> AgentConfig:
    """The configuration the world hands to agent ``robot_id``.

    Raises:
        ConfigError: if the scenario has no such robot.
    """
    roles = {r.id: r.role for r in scn.robots}
    if robot_id not in roles:
        raise ConfigError(f"no robot {robot_id!r} in scenario {scn.name!r} (robots: {', '.join(roles)})")
    return AgentConfig(
        robot_id=robot_id,
        role=roles[robot_id],
        leader_id=scn.leader_id,
        robots=tuple(roles),
        dt_s=scn.dt_s,
        goal=scn.goal,
        robot_radius_m=scn.robot_radius_m,
        limits=scn.limits,
        sonar=scn.sonar,
        leader=scn.leader,
        follower=scn.follower,
        waypoints=scn.waypoints,
    )


_ENUMS = {"role": ("leader", "follower"), "clock": ("lockstep", "realtime")}
_PATH_RE = re.compile(r"at `\$(?P<path>[^`]*)`")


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
            name = m.group(1)
            counts[name] = counts.get(name, -1) + 1
            prefix = f"{name}[{counts[name]}]"
            lines.setdefault(prefix, no)
        elif m := re.fullmatch(r"\[\s*([A-Za-z0-9_.\-]+)\s*\]", line):
            prefix = m.group(1)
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


def _all_fields() -> set[str]:
    names: set[str] = set()
    for typ in (Scenario, DriveLimits, SonarParams, LeaderParams, FollowerParams, RobotSpec, Goal, Obstacles,
                FormationSwitch, Circle, Box, Segment):
        names |= {f.encode_name for f in msgspec.structs.fields(typ)}
    return names


def _suggest(field: str) -> str:
    close = difflib.get_close_matches(field, sorted(_all_fields()), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _validate(scn: Scenario) -> list[tuple[str, str]]:
    """Cross-field checks msgspec cannot express: (field path, message) pairs."""
    errs: list[tuple[str, str]] = []
    roles = [r.role for r in scn.robots]
    if roles.count("leader") != 1:
        errs.append(("robots", f"expected exactly one robot with role = \"leader\", found {roles.count('leader')}"))
    seen: set[str] = set()
    for i, r in enumerate(scn.robots):
        if r.id in seen:
            errs.append((f"robots[{i}].id", f"duplicate robot id {r.id!r}"))
        seen.add(r.id)
    for i, c in enumerate(scn.obstacles.circles):
        if c.r_m <= 0:
            errs.append((f"obstacles.circles[{i}].r_m", f"expected a radius > 0, got {c.r_m}"))
    for i, b in enumerate(scn.obstacles.boxes):
        if b.x_max_m <= b.x_min_m or b.y_max_m <= b.y_min_m:
            errs.append((f"obstacles.boxes[{i}]", "expected x_max_m > x_min_m and y_max_m > y_min_m"))
    return errs


def _check_formations(scn: Scenario) -> list[tuple[str, str]]:
    from agents.formations import FORMATIONS, slot_offsets  # pure table; imported late

    errs: list[tuple[str, str]] = []
    n = len(scn.robots)
    names = [("formation", scn.formation)] + [
        (f"schedule[{i}].formation", s.formation) for i, s in enumerate(scn.schedule)
    ]
    for path, name in names:
        if name not in FORMATIONS:
            errs.append((path, f"unknown formation {name!r}; expected one of {', '.join(sorted(FORMATIONS))}"))
            continue
        try:
            slot_offsets(name, n, scn.spacing_m)
        except ValueError as exc:
            errs.append((path, str(exc)))
    return errs


def _check_starts(scn: Scenario) -> list[tuple[str, str]]:
    """A robot starting inside an obstacle or another robot could never move (stall rule)."""
    import numpy as np

    from world.geometry import ObstacleSet, clearance  # pure geometry; imported late

    obs = ObstacleSet.from_map(scn.obstacles.circles, scn.obstacles.boxes, scn.obstacles.segments)
    r = scn.robot_radius_m
    for i, rb in enumerate(scn.robots):
        c = clearance(np.array([rb.x_m, rb.y_m]), obs)
        if c < r:
            what = f"robot {rb.id} starts {c:.3f} m from an obstacle, closer than its radius {r} m"
            return [(f"robots[{i}].x_m", what)]
        for j, other in enumerate(scn.robots[:i]):
            d = math.hypot(rb.x_m - other.x_m, rb.y_m - other.y_m)
            if d < 2 * r:
                return [(f"robots[{i}].x_m", f"robot {rb.id} starts {d:.3f} m from robot {other.id} (index {j}), "
                         f"closer than two radii {2 * r} m")]
    return []


def decode_scenario(data: bytes | str, source: str = "<scenario>") -> Scenario:
    """Decode and validate a scenario TOML text.

    Raises:
        ConfigError: ``FILE:LINE: field PATH: what was expected``, for the first problem found.
    """
    text = data.decode() if isinstance(data, bytes) else data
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
    errs = _validate(scn) or _check_formations(scn) or _check_starts(scn)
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
