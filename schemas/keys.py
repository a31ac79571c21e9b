"""The only place key expressions are built and parsed, and which message type each key carries."""

from __future__ import annotations

import functools
import re

from schemas.messages import (
    AgentInputs,
    AgentState,
    Command,
    ControllerReport,
    Event,
    Formation,
    FormationRequest,
    Pose,
    SonarScan,
    SquadFormations,
    Stamped,
    Tick,
    TruePose,
    WorldMap,
)

DEFAULT_NS = "fleet/default"
_NS_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_ns(ns: str) -> str:
    """Return ``ns`` if it is a plain key prefix (no wildcards, no empty chunks).

    Raises:
        ValueError: ``ns`` is not a usable namespace.
    """
    if not _NS_RE.fullmatch(ns):
        raise ValueError(f"bad namespace {ns!r}: expected chunks of [A-Za-z0-9_-] separated by '/'")
    return ns


def tick_key(ns: str) -> str:
    """Key of the world's tick marker."""
    return f"{ns}/world/tick"


def map_key(ns: str) -> str:
    """Key of the ground-truth map (viewers and metrics only)."""
    return f"{ns}/world/map"


def config_key(ns: str, robot_id: str) -> str:
    """Queryable key where an agent asks the world for its configuration."""
    return f"{ns}/world/config/{robot_id}"


def formation_query_key(ns: str, tick: int) -> str:
    """Queryable key where an agent asks the world again for the formation it published at ``tick``
    (the one its input frames name): a restarted agent whose subscription was not yet routed when the
    world published it would otherwise wait for it forever."""
    return f"{ns}/world/formation/{tick}"


def formation_query_tick(ns: str, key: str) -> int:
    """The tick a formation query's key asks for; -1 when ``key`` is no such query (or names no tick)."""
    prefix = f"{ns}/world/formation/"
    tick = key[len(prefix):] if key.startswith(prefix) else ""
    return int(tick) if tick.isdigit() else -1


def run_key(ns: str) -> str:
    """Queryable key with the whole run description (scenario, seed, clock), for the recorder."""
    return f"{ns}/world/run"


def pose_key(ns: str, robot_id: str) -> str:
    """Key of one robot's pose."""
    return f"{ns}/robot/{robot_id}/pose"


def truth_key(ns: str, robot_id: str) -> str:
    """Key of one robot's true pose (recorded beside its odometric pose when its odometry errs)."""
    return f"{ns}/robot/{robot_id}/truth"


def sonar_key(ns: str, robot_id: str) -> str:
    """Key of one robot's sonar scan."""
    return f"{ns}/robot/{robot_id}/sonar"


def inputs_key(ns: str, robot_id: str) -> str:
    """Key of one robot's per-tick input frame (its sonar, the poses it needs, the tick)."""
    return f"{ns}/robot/{robot_id}/inputs"


def cmd_key(ns: str, robot_id: str) -> str:
    """Key of one robot's velocity command."""
    return f"{ns}/robot/{robot_id}/cmd"


def state_key(ns: str, robot_id: str) -> str:
    """Key of one agent's state report."""
    return f"{ns}/robot/{robot_id}/state"


def report_key(ns: str, robot_id: str) -> str:
    """A controller's recorded values (``ControllerReport``), when it reports any."""
    return f"{ns}/robot/{robot_id}/report"


def formation_key(ns: str) -> str:
    """Key of the formation in force."""
    return f"{ns}/formation"


def squads_key(ns: str) -> str:
    """Key of every squad's formation in force (a world with several squads)."""
    return f"{ns}/squads"


def formation_request_key(ns: str) -> str:
    """Key where operators request a formation switch."""
    return f"{ns}/formation/request"


def event_key(ns: str) -> str:
    """Key of events (faults, run start and end)."""
    return f"{ns}/event"


def alive_key(ns: str, role: str, name: str) -> str:
    """Liveliness token key of one process."""
    return f"{ns}/alive/{role}/{name}"


def all_alive(ns: str) -> str:
    """Every liveliness token of the namespace."""
    return f"{ns}/alive/**"


def world_queryables(ns: str) -> str:
    """Every key the world answers queries on (configs, the run description)."""
    return f"{ns}/world/**"


def is_tick_key(key: str) -> bool:
    """Whether ``key`` is some namespace's tick key (``<ns>/world/tick``)."""
    return key.endswith("/world/tick")


def ns_of_tick_key(key: str) -> str:
    """The namespace of a tick key."""
    return key[: -len("/world/tick")]


def all_key(ns: str) -> str:
    """Every key of the namespace."""
    return f"{ns}/**"


def all_of(ns: str, kind: str) -> str:
    """Every robot's key of one kind (``pose``, ``sonar``, ``inputs``, ``cmd``, ``state``)."""
    return f"{ns}/robot/*/{kind}"


# Relative key patterns (after the namespace) and the type each carries.
KEY_TYPES: dict[str, type[Stamped]] = {
    "world/tick": Tick,
    "world/map": WorldMap,
    "robot/*/pose": Pose,
    "robot/*/sonar": SonarScan,
    "robot/*/truth": TruePose,
    "robot/*/inputs": AgentInputs,
    "robot/*/cmd": Command,
    "robot/*/state": AgentState,
    "robot/*/report": ControllerReport,
    "formation": Formation,
    "formation/request": FormationRequest,
    "squads": SquadFormations,
    "event": Event,
}


@functools.lru_cache(maxsize=4096)
def type_for_key(ns: str, key: str) -> type[Stamped] | None:
    """The message type carried on ``key`` of namespace ``ns``, or None for a key we do not know."""
    if not key.startswith(ns + "/"):
        return None
    rel = key[len(ns) + 1 :].split("/")
    for pattern, typ in KEY_TYPES.items():
        parts = pattern.split("/")
        if len(parts) == len(rel) and all(p == "*" or p == r for p, r in zip(parts, rel, strict=True)):
            return typ
    return None


def robot_of(key: str) -> str:
    """Robot id of a ``.../robot/<id>/...`` key, or '' when the key is not about one robot."""
    parts = key.split("/")
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "robot":
            return parts[i + 1]
    return ""
