"""Wire messages of the fleet: one frozen, tagged msgspec Struct per message.

Conventions: world frame x right, y up, angles CCW positive (radians). Units are in the
field names (_m, _rad, _mps, _radps, _s, _ns). Every message carries the lockstep ``tick``
and the simulation time ``t_ns``. No Optional fields (Foxglove's JSON Schema parser does not
take ``anyOf``): absent values use defaults and documented sentinels.
"""

from __future__ import annotations

from typing import Literal

import msgspec

from schemas.events import EventKind

Role = Literal["leader", "follower"]
"""A robot's role in its formation."""

Behaviour = Literal[
    "goal", "avoid", "escape", "stall-recover", "done",  # the leader
    "follow", "shell", "filter", "reverse", "trail",  # a follower
    "idle",  # an agent that lacks an input
]
"""What an agent did on a tick (AgentState.behaviour)."""


class Stamped(msgspec.Struct, frozen=True, kw_only=True):
    """Base of every message: the tick it belongs to and its simulation time."""

    tick: int
    t_ns: int


class Tick(Stamped, frozen=True, kw_only=True, tag="tick"):
    """Tick marker, published by the world after every pose and sonar of this tick.

    ``robots`` lists the robots expected to answer with a Command for this tick; a pose and
    a sonar scan of each is published for the tick. ``formation_tick`` is the tick of the
    Formation message in force (-1: none). Zenoh keeps order per subscriber only, so an agent
    starts its step when it holds all of these, whatever order they arrived in.
    ``final`` is true on the last tick of a run: agents answer it and may then exit.
    """

    dt_s: float
    robots: tuple[str, ...]
    formation_tick: int = -1
    final: bool = False


class Pose(Stamped, frozen=True, kw_only=True, tag="pose"):
    """Pose of a robot's axle centre in the world frame, with its measured velocities.

    ``v_mps`` and ``w_radps`` are what the robot actually executed over the last tick
    (after the world's speed and acceleration limits). ``stalled`` is the motor stall flag.
    """

    robot_id: str
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float
    stalled: bool = False


class TruePose(Stamped, frozen=True, kw_only=True, tag="truth"):
    """Where a robot truly is (axle centre, world frame), beside the ``Pose`` its odometry reports.

    Published by the world of the ``sim`` backend for every robot when any robot's odometry errs (a
    scenario's ``[odometry]``), and of the ``arcos`` backend for each robot whose simulator sends its
    true pose (MobileSim's SIMSTAT); no agent reads it: it is there for metrics, viewers and the log.
    """

    robot_id: str
    x_m: float
    y_m: float
    theta_rad: float


class SonarScan(Stamped, frozen=True, kw_only=True, tag="sonar"):
    """The 16 P3-DX sonar ranges, indexed by transducer id (0-7 front, 8-15 rear).

    A transducer with no echo reports ``max_range_m`` (5.0 m), as MobileSim does.
    """

    robot_id: str
    ranges_m: tuple[float, ...]
    max_range_m: float = 5.0


class Command(Stamped, frozen=True, kw_only=True, tag="cmd"):
    """Velocity command of one robot for ``tick``: held over the interval [tick, tick + 1)."""

    robot_id: str
    v_mps: float
    w_radps: float


class AgentState(Stamped, frozen=True, kw_only=True, tag="state"):
    """What an agent did on this tick and why.

    ``behaviour`` is, for the leader, one of goal, avoid, escape, stall-recover, done; for a
    follower one of follow, shell, filter, reverse; idle when the agent lacks an input.
    ``nearest_obstacle_m`` is the nearest sensed obstacle point from the robot centre
    (-1 when nothing is sensed). ``formation_error_m`` is the follower's slot error (0 for
    the leader).
    """

    robot_id: str
    role: Role
    behaviour: Behaviour
    formation_error_m: float = 0.0
    nearest_obstacle_m: float = -1.0
    goal_distance_m: float = -1.0
    shell_active: bool = False
    filter_active: bool = False


class Slot(msgspec.Struct, frozen=True, kw_only=True):
    """A follower's slot: offset of its h-point in the leader frame (forward, left).

    During a switch the slot moves from (from_forward_m, from_left_m) to (forward_m, left_m)
    along a quintic ramp (CONTROL.md section 3.3).
    """

    robot_id: str
    forward_m: float
    left_m: float
    from_forward_m: float = 0.0
    from_left_m: float = 0.0


class Formation(Stamped, frozen=True, kw_only=True, tag="formation"):
    """The formation in force: its name, the leader and which follower holds which slot.

    A switch starts at sim time ``t_ns`` and lasts ``ramp_s`` (0: no ramp, slots are fixed at
    their target). ``spacing_m`` is the neighbour spacing the slots were built with.
    ``leader_id`` is the leader now: after a leader succession, the robot that took over.
    ``mission_waypoint`` is the index of the next waypoint of the mission (the number passed so
    far): a successor carries on from there.
    """

    name: str
    leader_id: str
    slots: tuple[Slot, ...]
    ramp_s: float = 0.0
    spacing_m: float = 1.0
    mission_waypoint: int = 0


class SquadFormation(msgspec.Struct, frozen=True, kw_only=True):
    """One squad's formation in force (see Formation)."""

    squad: str
    formation: Formation


class SquadFormations(Stamped, frozen=True, kw_only=True, tag="squads"):
    """Every squad's formation in force, in scenario order, in a world with several squads.

    Published (instead of a Formation) at each tick where a squad's formation changes; the
    Tick's ``formation_tick`` names the latest. Each inner Formation keeps the tick and time
    its switch started at; an agent takes its own squad's.
    """

    squads: tuple[SquadFormation, ...]


class Event(Stamped, frozen=True, kw_only=True, tag="event"):
    """Something that happened: a fault, a run start or end, a role change.

    ``kind`` is one of ``schemas.events.EventKind`` (start, end, formation, late-command, agent-lost, ...).
    ``robot_id`` is empty when the event is not about one robot.
    """

    kind: EventKind
    robot_id: str = ""
    detail: str = ""


class Circle(msgspec.Struct, frozen=True, kw_only=True):
    """A round obstacle (post)."""

    x_m: float
    y_m: float
    r_m: float


class Box(msgspec.Struct, frozen=True, kw_only=True):
    """An axis-aligned box obstacle given by its corners."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float


class Segment(msgspec.Struct, frozen=True, kw_only=True):
    """A thin wall from (x1, y1) to (x2, y2)."""

    x1_m: float
    y1_m: float
    x2_m: float
    y2_m: float


class Point(msgspec.Struct, frozen=True, kw_only=True):
    """A point in the world frame."""

    x_m: float
    y_m: float


class WorldMap(Stamped, frozen=True, kw_only=True, tag="map"):
    """Ground-truth obstacles, waypoints and goal, for viewers and metrics only: agents never read it."""

    circles: tuple[Circle, ...] = ()
    boxes: tuple[Box, ...] = ()
    segments: tuple[Segment, ...] = ()
    goal_x_m: float = 0.0
    goal_y_m: float = 0.0
    robot_radius_m: float = 0.25
    waypoints: tuple[Point, ...] = ()


class FormationRequest(Stamped, frozen=True, kw_only=True, tag="formation_request"):
    """An operator's request to switch formation (``fleet formation set NAME [--squad S]``).

    Operators have no tick: they send ``tick = -1`` and the world applies the request at its
    next tick. ``squad`` names the squad of a world with several (empty: the only one).
    """

    name: str
    squad: str = ""


class AgentInputs(Stamped, frozen=True, kw_only=True, tag="inputs"):
    """One robot's inputs for a tick, in one message: the tick's fields, its own sonar scan and the
    poses of the robots it needs (``world.frames.needed_robots``: its own, its leader's and every
    robot near enough to matter), in scenario order.

    The world publishes one per robot per tick (beside every robot's Pose, SonarScan and the Tick,
    which viewers, metrics and ``replay check`` read), so an agent takes one message per tick
    whatever the fleet's size. ``formation_tick`` and ``final`` are the Tick's.
    """

    robot_id: str
    dt_s: float
    poses: tuple[Pose, ...]
    sonar: SonarScan
    formation_tick: int = -1
    final: bool = False


class NamedValue(msgspec.Struct, frozen=True, kw_only=True):
    """One value a controller reports, by name."""

    name: str
    value: float


class ControllerReport(Stamped, frozen=True, kw_only=True, tag="report"):
    """What a controller chose to record on this tick beyond its AgentState: named values (a gain
    schedule, an internal error, a mode as a number), in the order it gave them; plotted in Foxglove
    (``values[:]{name=="e_l"}.value``) and compared by replay.

    Published only by controllers that report values (the built-ins do not).
    """

    robot_id: str
    controller: str
    values: tuple[NamedValue, ...]


MESSAGE_TYPES: tuple[type[Stamped], ...] = (
    Tick,
    Pose,
    SonarScan,
    Command,
    AgentState,
    Formation,
    Event,
    WorldMap,
    FormationRequest,
    AgentInputs,
    SquadFormations,
    ControllerReport,
    TruePose,
)
