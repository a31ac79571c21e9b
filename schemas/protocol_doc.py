"""docs/PROTOCOL.md, written from schemas/: the wire protocol, for people writing an agent in another language.

``python -m schemas.protocol_doc`` rewrites the file; ``--check`` exits 3 when the committed file is
out of date. Key patterns come from the functions of schemas/keys.py (called with placeholders) and
``KEY_TYPES``, message schemas from ``schemas.codec.json_schema`` (the schema every log records), the
decoding examples from the shared decoders themselves, defaults from schemas/config.py. What the code
cannot say (who publishes a key, who reads it, the timing rules of world/barrier.py and nodes/) is
prose in the constants below; tests/test_protocol.py checks those rules against the code that
enforces them. Imports nothing above schemas/ (tests/test_layering.py).
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
from msgspec import inspect as mi

from schemas import keys, messages
from schemas.codec import decode_as, encode, json_schema
from schemas.config import AgentConfig, Scenario
from schemas.errors import SchemaMismatch
from schemas.generated import generator_main
from schemas.messages import MESSAGE_TYPES, Command

OUT = Path(__file__).resolve().parent.parent / "docs" / "PROTOCOL.md"

PLACEHOLDERS = {"ns": "<ns>", "robot_id": "<id>", "tick": "<tick>", "role": "<role>", "name": "<name>",
                "kind": "<kind>"}
"""What each parameter of a key builder is written as in the key table."""


STARTUP_TIMEOUT_S = 60.0
"""nodes/world.py ``WorldOptions.startup_timeout_s`` (and ``fleet world --startup-timeout``): checked by the test."""
CONFIG_TIMEOUT_S = 60.0
"""nodes/agent.py ``run_agent``'s ``config_timeout_s`` (``fleet agent --config-timeout``): checked by the test."""
STALE_S = 0.5
"""world/barrier.py ``STALE_S``: checked by the test."""

WORLD = "world"
RECORDER = "recorder (`fleet record`: every key, byte for byte)"
VIEW = "live view (`fleet view`)"

ROLES: dict[str, tuple[str, str, str]] = {
    "tick_key": ("message", WORLD, f"{RECORDER}; {VIEW}; each `fleet bridge` (paces its robot's link). "
                 "Agents need not: their frame carries the Tick's fields"),
    "map_key": ("message", f"{WORLD}, at tick 0 only", f"{RECORDER}; {VIEW}. Never agents: they sense the world "
                "through their sonar"),
    "config_key": ("query", "world (queryable `<ns>/world/**`; also `fleet replay play`)",
                   "each agent, once, before it declares its liveliness token; the reply is an `AgentConfig`"),
    "run_key": ("query", "world (same queryable)", f"{RECORDER}; {VIEW}; the reply is the `RunInfo` of "
                "schemas/runinfo.py as one JSON object of strings. Agents need not"),
    "formation_query_key": ("query", "world (same queryable): the formation message it published at that tick, "
                            "byte for byte, while it holds it (its last 8)", "an agent whose frames name a "
                            "formation it never received (section 6); the reply is not recorded"),
    "pose_key": ("message", f"{WORLD} (backends `sim`, `arcos`); with `--backend bridges`, the robot's `fleet "
                 "bridge` (the world fills in a missing one)", f"{RECORDER}; {VIEW}; the bridges backend's world "
                 "(`robot/*/pose`); the robot's own bridge. Agents read poses from their frame instead"),
    "sonar_key": ("message", "as the pose", f"{RECORDER}; {VIEW}; the bridges backend's world (`robot/*/sonar`). "
                  "Agents read their sonar from their frame instead"),
    "truth_key": ("message", f"{WORLD}, after its pose: backend `sim`, every robot when any robot's odometry errs; "
                  "backend `arcos`, each robot whose simulator sends its true pose (MobileSim's SIMSTAT)",
                  f"{RECORDER}; {VIEW}; metrics. Never agents: a robot knows only its odometry"),
    "inputs_key": ("message", f"{WORLD}: one frame per robot per tick", f"**that robot's agent**; {RECORDER}"),
    "cmd_key": ("message", "**that robot's agent**: one per tick, answering its frame",
                f"{WORLD} (`robot/*/cmd`, the barrier); the robot's `fleet bridge`; {RECORDER}"),
    "state_key": ("message", "that robot's agent (optional: the world never reads it)",
                  f"`fleet up`'s monitor (`robot/*/state`: the live status line); {RECORDER}; `fleet replay "
                  "check` compares it"),
    "report_key": ("message", "that robot's agent, on the ticks its controller reports values (optional)",
                   f"{RECORDER}; Foxglove plots; `fleet replay check` compares it"),
    "formation_key": ("message", f"{WORLD}, in a tick's group whenever the formation changes (tick 0 included)",
                      f"**every agent**; {RECORDER}; {VIEW}"),
    "squads_key": ("message", f"{WORLD} of `[[squads]]`, instead of the formation key",
                   f"**every agent** of such a world (it takes its own squad's); {RECORDER}; {VIEW}"),
    "formation_request_key": ("message", "operators (`fleet formation set NAME`), with `tick = -1`",
                              f"{WORLD} (applied at its next tick); {RECORDER}"),
    "event_key": ("message", WORLD, f"`fleet up`'s monitor; operators (to see their request accepted); each "
                  f"`fleet bridge`; {RECORDER}. Agents need not"),
    "alive_key": ("token", "world (`world/world`; `fleet replay play`: `world/replay`), **each agent** "
                  "(`agent/<id>`), recorder (`recorder/recorder`), each bridge (`bridge/<id>`)",
                  "the world (all of them); agents, recorder and bridges (`world/*`: they stop when it goes)"),
    "all_alive": ("expression", "-", "the world's presence subscription (`fleet replay play` too)"),
    "world_queryables": ("expression", "-", "the world's one queryable: configs and the run description"),
    "all_key": ("expression", "-", "the recorder and the live view subscribe to it"),
    "all_of": ("expression", "-", "the world subscribes to `robot/*/cmd`, `fleet up`'s monitor to "
               "`robot/*/state`, the bridges backend's world to `robot/*/pose` and `robot/*/sonar`"),
}
"""Per key builder of schemas/keys.py: (what it names, who publishes or serves it, who reads it)."""

PARSERS = ("check_ns", "type_for_key", "robot_of", "is_tick_key", "ns_of_tick_key", "formation_query_tick")
"""The functions of schemas/keys.py that check or parse keys rather than build them."""

TICK_ORDER = (("WorldMap",), ("Event",), ("Formation", "SquadFormations"), ("AgentInputs",),
              ("Pose", "SonarScan", "TruePose"), ("Tick",))
"""The order of the message types in one tick's group, as the world publishes it, in ranks (a rank's types
may interleave: each robot's Pose then its SonarScan); tests/test_protocol.py checks it against
world.run.WorldRun."""


def tick_rank(type_name: str) -> int:
    """The rank of a message type in a tick's group (TICK_ORDER)."""
    return next(i for i, rank in enumerate(TICK_ORDER) if type_name in rank)

ADMISSION_ROBOTS = ("r0", "r1")
ADMISSION_TICK = 10
ADMISSION: tuple[tuple[str, str, str, int, str], ...] = (
    ("r0's answer to the tick being collected", "r0", "r0", 10, "use"),
    ("r0's answer to the tick before (after a timeout)", "r0", "r0", 9, "straggler"),
    ("r0's answer to an older tick", "r0", "r0", 7, "stale"),
    ("an answer to a tick the world has not published yet", "r0", "r0", 11, "foreign"),
    ("a negative tick (an operator's -1)", "r0", "r0", -1, "foreign"),
    ("a body naming another robot than its key", "r0", "r1", 10, "foreign"),
    ("a robot the run does not have", "r9", "r9", 10, "foreign"),
)
"""Lockstep admission examples (key robot, body robot, body tick, verdict) while the world collects
tick ADMISSION_TICK of a run of ADMISSION_ROBOTS; tests/test_protocol.py runs world.barrier.admit on each."""

VERDICTS = {
    "use": "applied to the robot for this tick",
    "straggler": "ignored (normal after a barrier timeout)",
    "stale": "ignored, counted in the summary's `stale_commands`",
    "foreign": "dropped, logged, counted in the summary's `bad_messages`",
}

_CMD = '"tick":12,"t_ns":1200000000,"robot_id":"r0"'
DECODING: tuple[tuple[str, str], ...] = (
    ("as msgspec writes it", '{"type":"cmd",' + _CMD + ',"v_mps":0.4,"w_radps":-0.1}'),
    ("fields in another order, spaces", '{"w_radps": -0.1, "v_mps": 0.4, "robot_id": "r0", "t_ns": 1200000000, '
     '"tick": 12, "type": "cmd"}'),
    ("integers for floats, another float spelling", '{"type":"cmd",' + _CMD + ',"v_mps":0,"w_radps":-1e-01}'),
    ("the tag left out", "{" + _CMD + ',"v_mps":0.4,"w_radps":-0.1}'),
    ("an unknown field", '{"type":"cmd",' + _CMD + ',"v_mps":0.4,"w_radps":-0.1,"note":"hi"}'),
    ("the wrong tag", '{"type":"pose",' + _CMD + ',"v_mps":0.4,"w_radps":-0.1}'),
    ("a float where an integer belongs", '{"type":"cmd","tick":12.0,"t_ns":1200000000,"robot_id":"r0",'
     '"v_mps":0.4,"w_radps":-0.1}'),
    ("a required field missing", '{"type":"cmd","tick":12,"robot_id":"r0","v_mps":0.4,"w_radps":-0.1}'),
    ("NaN (what Python's `json.dumps(float('nan'))` writes)", '{"type":"cmd",' + _CMD + ',"v_mps":NaN,"w_radps":0}'),
    ("null (what msgspec writes for NaN or infinity)", '{"type":"cmd",' + _CMD + ',"v_mps":null,"w_radps":0}'),
    ("a number beyond float64", '{"type":"cmd",' + _CMD + ',"v_mps":1e400,"w_radps":0}'),
)
"""Command payloads and how the receivers' decoder (schemas.codec) takes them: rendered by running it."""


def _default(struct: type, name: str) -> Any:
    """The default of field ``name`` of a config Struct."""
    return next(f.default for f in mi.type_info(struct).fields if f.name == name)  # type: ignore[union-attr]


def key_functions() -> dict[str, Callable[..., Any]]:
    """Every public function of schemas/keys.py, in source order."""
    return {n: o for n, o in vars(keys).items() if callable(o) and not isinstance(o, type) and not n.startswith("_")
            and getattr(o, "__module__", "") == keys.__name__}


def unexplained() -> list[str]:
    """Functions of schemas/keys.py this page says nothing about (a test keeps this empty)."""
    return [n for n in key_functions() if n not in ROLES and n not in PARSERS]


def pattern(name: str) -> str:
    """The key a builder makes, with placeholders for its arguments."""
    fn = key_functions()[name]
    return fn(*(PLACEHOLDERS[p] for p in inspect.signature(fn).parameters))


def _carries(name: str) -> str:
    kind = ROLES[name][0]
    if kind == "query":
        return {"config_key": "reply: `AgentConfig`", "run_key": "reply: `RunInfo`",
                "formation_query_key": "reply: `Formation` (`SquadFormations` in a world of squads)"}.get(name, "reply")
    if kind == "token":
        return "liveliness token (no payload)"
    if kind == "expression":
        return "key expression (wildcards)"
    typ = keys.type_for_key(PLACEHOLDERS["ns"], pattern(name))
    return f"`{typ.__name__}`" if typ is not None else "?"


def key_rows() -> list[str]:
    """The key table: every builder of schemas/keys.py."""
    rows = ["| builder (schemas/keys.py) | key | carries | published / served by | read by |", "|---|---|---|---|---|"]
    for name in key_functions():
        if name in ROLES:
            _kind, pub, sub = ROLES[name]
            rows.append(f"| `{name}` | `{pattern(name)}` | {_carries(name)} | {pub} | {sub} |")
    return rows


def parser_rows() -> list[str]:
    """The functions that check or parse keys, with the first line of their docstring."""
    fns = key_functions()
    return [f"- `{n}`: {inspect.getdoc(fns[n]).splitlines()[0]}" for n in fns if n in PARSERS]  # type: ignore[union-attr]


def _decoded(payload: str) -> str:
    try:
        return "accepted, as `" + encode(decode_as(payload.encode(), Command)).decode() + "`"
    except SchemaMismatch:
        return f"**refused**: {VERDICTS['foreign'].replace('dropped', 'dropped as malformed')}"


def decoding_rows() -> list[str]:
    """Each example Command payload and what the shared decoder makes of it."""
    rows = ["| payload on `<ns>/robot/r0/cmd` | | the world's decoder |", "|---|---|---|"]
    return rows + [f"| {what} | `{p}` | {_decoded(p)} |" for what, p in DECODING]


def admission_rows() -> list[str]:
    """The admission examples as a table."""
    rows = ["| command | on the key of | body `robot_id` | body `tick` | verdict | so |", "|---|---|---|---|---|---|"]
    return rows + [f"| {what} | `{kr}` | `{br}` | {t} | **{v}** | {VERDICTS[v]} |" for what, kr, br, t, v in ADMISSION]


def _nested(typ: type) -> list[str]:
    """Names of the Structs nested in a message type (fields, tuples of Structs), depth first."""
    out: list[str] = []

    def walk(t: Any) -> None:
        if isinstance(t, mi.Metadata):
            walk(t.type)
        elif isinstance(t, mi.VarTupleType | mi.ListType):
            walk(t.item_type)
        elif isinstance(t, mi.StructType):
            if t.cls is not typ and t.cls.__name__ not in out:
                out.append(t.cls.__name__)
            for f in t.fields:
                walk(f.type)

    walk(mi.type_info(typ))
    return out


def schema_block(typ: type) -> str:
    """A type's JSON Schema (schemas.codec.json_schema, keys sorted as logs store them) in a fenced block."""
    return "```json\n" + json.dumps(json_schema(typ), indent=2, sort_keys=True, ensure_ascii=False) + "\n```\n"


def message_section(typ: type) -> str:
    """One message type: its key(s), meaning, nested Structs and JSON Schema."""
    on = [f"`<ns>/{p}`" for p, t in keys.KEY_TYPES.items() if t is typ]
    tag = msgspec.inspect.type_info(typ).tag  # type: ignore[union-attr]
    doc = inspect.cleandoc(typ.__doc__ or "")
    nested = _nested(typ)
    parts = [f"### {typ.__name__}\n", f"On {', '.join(on)}; tag `\"type\": \"{tag}\"`; recorded as schema "
             f"`fleet.{typ.__name__}`." + (f" Nested: {', '.join(f'`{n}`' for n in nested)}." if nested else ""),
             "", doc, "", schema_block(typ)]
    return "\n".join(parts)


def _struct_names() -> list[str]:
    """Every Struct class of schemas/messages.py."""
    return [n for n, o in vars(messages).items() if isinstance(o, type) and issubclass(o, msgspec.Struct)
            and o.__module__ == messages.__name__]


def messages_intro() -> str:
    """The head of section 4: the base Struct and the nested ones."""
    tops = {"Stamped", *(t.__name__ for t in MESSAGE_TYPES)}
    nested = ", ".join(f"`{n}`" for n in _struct_names() if n not in tops)
    return (f"## 4. Messages\n\nEvery message is based on `Stamped` (`tick`, `t_ns`); the Structs nested in them "
            f"({nested}) appear inlined in their schemas.\n")


HEADER = """# Wire protocol

<!-- Generated by `python -m schemas.protocol_doc` from schemas/: do not edit by hand;
tests/test_protocol.py fails when this file is out of date. -->

For people writing an agent in another language: what a robot's agent process must say, on which
keys, in which bytes, and when. Everything here is read from the code of `schemas/` (keys, messages,
codec, config) or checked against the code that enforces it (`world/barrier.py`, `nodes/world.py`,
`nodes/agent.py`, `agents/core.py`) by `tests/test_protocol.py`. The architecture around it:
[ARCHITECTURE.md](ARCHITECTURE.md) sections 1-3 and 5.

**A whole agent, in order** (`tests/bare_agent.py` does this in 70 lines of Python with zenoh and `json`
alone, for a leader alone, which needs no formation; `tests/test_protocol.py` drives a real lockstep run
with it):

1. Open a Zenoh **client** session connected to the world's endpoint (section 1).
2. **Query** `<ns>/world/config/<id>` until the world answers: your `AgentConfig` (section 6).
3. **Subscribe** to `<ns>/robot/<id>/inputs` and `<ns>/formation` (and `<ns>/squads` in a world of
   squads), and to the world's liveliness `<ns>/alive/world/*`; declare the publisher of
   `<ns>/robot/<id>/cmd`.
4. Only then **declare the liveliness token** `<ns>/alive/agent/<id>` (section 5): the world starts
   ticking once every robot's token is up, and publishes what you have not subscribed to yet into the void.
5. For each tick k: once you hold your `AgentInputs` frame for k (and the `Formation` it names),
   publish **one** `Command` for tick k (section 7).
6. **Stop** when the world's liveliness token goes or your session loses its router; not on a
   message flag (section 7.5).
"""

TRANSPORT = """## 1. Transport

The bus is [Zenoh](https://zenoh.io) 1.x (`eclipse-zenoh` in Python; any Zenoh 1.x binding speaks to
it). By default the world's session is a **router** listening on one endpoint (`fleet world
--listen tcp/127.0.0.1:7447`; `fleet up` picks a free loopback port) and every other process is a
**client** connected to it (`mode: "client"`, `connect/endpoints: ["tcp/127.0.0.1:PORT"]`). Multicast
scouting is off everywhere (`scouting/multicast/enabled: false`): nothing is discovered, only the
endpoints given are used. A client fails at once if nothing listens yet: connect once the world's
port accepts connections, or give the client a connect timeout (`connect/timeout_ms`; the project's
clients wait 2 s). A fleet spread over hosts runs `fleet router` and connects everything to it;
a secured one hands each process a JSON5 config file with TLS and credentials (`fleet secure init`),
which a foreign agent loads as its Zenoh config.

A message is a plain Zenoh `put` of the UTF-8 JSON bytes (section 3) on its key: no attachment, no
Zenoh encoding field needed. The project declares its publishers with congestion control `BLOCK`
(nothing dropped under load), reliable (Zenoh's default), before its token says it is ready; a foreign agent should do
the same, since a dropped command costs the whole fleet a barrier timeout (section 7). Keys are
case-sensitive; every one starts with the namespace `<ns>`, `{default_ns}` unless `--ns` says
otherwise (chunks of `[A-Za-z0-9_-]` separated by `/`, no wildcards). In the Python binding a
subscriber, publisher or token whose object is garbage-collected is undeclared: keep a reference to
each for as long as the agent runs.
"""

KEYS_TEXT = """## 2. Keys

Every key is built by one function of `schemas/keys.py` (nothing else builds or parses keys). `<id>` is a
robot id of the scenario (`r0`), `<role>/<name>` a liveliness identity. The agent's own keys are in bold
in the last two columns.

**Identity comes from the key.** A `Command`, `Pose`, `SonarScan` or `AgentInputs` whose body's
`robot_id` is not the robot of its key is dropped and counted, by the world and by agents alike. An agent
publishes only on its own robot's keys.

**Types come from the key** (`KEY_TYPES`): receivers decode a key's payload as that key's type only, and
count anything else as a bad message.
"""

ENCODING = """## 3. Encoding

Every payload is one JSON object, as msgspec writes it (`schemas/codec.py: encode`): compact (no
spaces), fields in their declaration order, `Stamped`'s `tick` and `t_ns` first after the tag. A message
is **tagged**: its first member is `"type"` with the tag of section 4 (`"cmd"` for a `Command`). **Field
names** are exactly those of the schemas, snake case with the unit in the suffix (`_m` metres, `_rad`
radians, `_mps` m/s, `_radps` rad/s, `_s` seconds, `_ns` nanoseconds); there are no Optional fields, a
field with a default may be left out (receivers fill the default in). Frames: world x right, y up,
angles counter-clockwise, in radians. Time is `tick` (an integer from 0) and `t_ns`, the sim time in
integer nanoseconds, `tick * round(dt_s * 1e9)`; nothing on the wire is wall time.

The world decodes what it receives with the key's type (msgspec, not a JSON Schema validator). This is
what its decoder makes of some `Command` payloads (the table is made by running it):

{decoding}

**Float formatting and determinism.** msgspec writes a float as the *shortest* decimal that reads back as
the same float64 (`0.30000000000000004`, `0.00001`, `1e22`, `-0.0`); integers as integers. Any other
spelling of the same double (Python's `repr`, `1e-05`, `1.0e-5`, 17 significant digits) decodes to the
same bit pattern, so the world executes exactly the value the agent computed; what a foreign agent must
not do is *round* (`%.3f`, `float32`): the world would then execute a different value from the one the
agent believes it sent (and predicts its motion with). Lockstep runs are reproducible byte for byte
because each tick's inputs are complete before anyone steps and the project's agents compute with a
deterministic float path (docs/NUMERICS.md): a foreign agent is reproducible if its own arithmetic is.
The recorder stores every payload as the bytes that were sent, so a log holds the foreign agent's own
spelling. Non-finite values cannot be sent: NaN and infinities are refused (rows above), the command is
lost and the robot gets a zero command after the barrier's timeout. The world also limits what it
executes whatever is sent: saturation, whole mm/s and deg/s (ARCOS units), acceleration limits and a
command-to-motion delay of `round(delay_s / dt_s)` ticks, all in `AgentConfig.limits`
(`fleetmath/drive.py`).

**Every message's JSON Schema** is below, as `schemas.codec.json_schema` writes it: the very schema each
log records for the channel (as `json.dumps(schema, sort_keys=True, separators=(",", ":"))`, schema name
`fleet.<Type>`), self-contained (`$ref` inlined), every `enum` and `const` typed, no `anyOf`. The schema
lists `type` (the tag) as required: send it, although the world's decoder does not insist.
"""

LIVELINESS = """## 5. Liveliness

Presence is Zenoh liveliness, not messages. Each process holds one token `<ns>/alive/<role>/<name>`
(`alive_key`) for as long as it runs: the world `world/world` (`fleet replay play`, standing in for a world,
`world/replay`), **an agent `agent/<id>`**, the recorder `recorder/recorder`, a bridge `bridge/<id>`.
Only the exact key `<ns>/alive/agent/<id>` of a robot of the run counts as that robot's agent.

- **Declare it last**: after the config reply, your subscribers and your publishers. The world waits
  (`fleet world --startup-timeout`, {startup:g} s by default) until every robot's agent token (and, under
  `fleet up`, the recorder's) is alive, then publishes the `start` event and tick 0. A token declared
  before the subscriptions races tick 0's frame.
- **While it is up**, the world waits for your command every tick (section 7).
- **When it goes** (the process exits, is killed, or loses its session), the world publishes an
  `agent-lost` event (a fault), stops waiting for that robot (also in the middle of a tick's wait),
  holds the robot stopped (zero commands) and, from the next tick, takes it out of the formation: a
  lost follower's slot is closed or kept (`[failover] follower_loss`); a lost leader gets a successor
  (`[failover] succession`, else the nearest squad-mate), with a `leader-succession` event and a new
  `Formation` naming it in `leader_id` and the mission's progress in `mission_waypoint`.
- **When it comes back**: an `agent-back` event, and at the next tick the squad is re-formed with it
  under the leader in force (a new `Formation`, or a `formation-failed` event if no formation fits): it
  is a follower now, unless nobody took over from it. A restarted agent starts afresh: config, subscriptions,
  token, then the first frame it receives.

An agent watches the world the same way: subscribe to liveliness `<ns>/alive/world/*` with history (you
see the token already there) and stop when it is deleted (section 7.5).
"""

CONFIG = """## 6. The config query

`<ns>/world/config/<id>` is served by the world's queryable on `<ns>/world/**` (`world_queryables`), from
the moment its session listens until it closes: while it waits for the agents and between ticks. A
Zenoh `get` on it has one reply:

- **ok**: the JSON of your `AgentConfig` (schema below, `schemas/config.py: agent_config`): your
  `robot_id`; your `role` and `leader_id` at the start; every robot of the run (`robots`, scenario
  order); `dt_s`; your squad's `goal` and `waypoints` (visited in order before the goal); the body
  radius; the drive `limits` (the world applies the same ones: section 3); the `sonar`, `leader` and
  `follower` parameters of the scenario; with `[[squads]]`, your `squad` and its robots. Never the map:
  obstacles are sensed through the sonar only.
- **error**: the world does not know that robot id (the reply's payload is the reason, one line).
- **no reply**: the world is not serving yet (its port accepts connections a moment before its
  queryable is declared), or your session is new: for a moment after it opens, a client does not know
  the world's queryable yet, and a `get` returns *at once* with no reply. Ask again after a pause; the
  project's agent asks every 0.2 s (each `get` with a 1 s timeout) for up to {config_timeout:g} s.

The role in `AgentConfig` is the role at the start only: the **formation in force** decides who leads
(`Formation.leader_id`), and it changes on a leader's loss (section 5). `<ns>/world/run` answers, the
same way, the run description (`RunInfo`: scenario text, seed, clock, versions), which agents do not need.

**A formation that never came.** The world publishes a formation once, when it changes, and every frame
after names it (`formation_tick`). An agent that never received it (a restarted agent whose subscription
the router had not yet routed when the agent's return made the world publish one) cannot complete a tick.
`<ns>/world/formation/<tick>` answers with the formation message the world published at that tick, the
same bytes (a `Formation`, or `SquadFormations` in a world of squads), for the last 8 it published; an
error reply names a tick it does not hold. The project's agent asks once two frames wait behind a
formation it lacks, and again every 0.5 s while they do (at most one ask per 0.5 s, whatever tick the
frames name). The reply is not recorded: the recording holds the message as the world published it, so
a replay answers the same.

"""

LOCKSTEP = """## 7. The lockstep barrier

The world's is the only clock; on the lockstep clock (`fleet world --clock lockstep`, the default of the
`sim` backend) tick k runs:

### 7.1 The world publishes tick k's group

In this order ({order}): the ground-truth map (tick 0 only), the events of presence changes and
formation switches, the formation if it changed (a `Formation`, or `SquadFormations` in a world of
squads), one `AgentInputs` frame per robot, every robot's `Pose` and `SonarScan`, then the `Tick`. Every
message of the group carries `tick = k`; the formation message carries the tick it was published in,
which later frames name in `formation_tick`. The project's agents do not rely on the order across keys
(`agents/core.py: TickAssembler` takes a frame and its formation in either order): neither should yours.

### 7.2 The agent answers tick k

Your frame `AgentInputs` for k holds your own `SonarScan`, the `Pose` of yourself, of your leader and of
every robot within `sonar.max_range_m` + 2 m of you (scenario order), `dt_s`, `formation_tick` and `final`. When you
hold **both** the frame for k and the formation message whose `tick` equals the frame's `formation_tick`
(-1: none; they may arrive in either order), compute and publish exactly **one** `Command` with
`tick = k`, `t_ns` = the frame's `t_ns`, `robot_id` = your id. It is held over [k, k + 1) (and acts
`delay_s` later). Publishing an `AgentState` for k too (on `<ns>/robot/<id>/state`), or a
`ControllerReport`, is optional: the world does not read them.

- **Not before**: a command for a tick the world has not published yet is *foreign* (table below).
- **Only one**: until every live robot has answered k, a robot's later command for k replaces its
  earlier one; once they all have, the world moves on, and a command for k read during k + 1 is a
  straggler, ignored. Which of two commands counts depends on timing: send one.
- **Formation only on change**: the world publishes the formation when it changes, not every tick, and
  nobody can be asked for it. Subscribe before declaring your token (section 5) or you will miss tick
  0's, and keep the last one you received: later frames keep naming it. The project's agent holds a
  frame until its formation arrives; it keeps frames of at most 64 ticks ahead of the last it answered.
It follows the world's frames, not the first to arrive: a frame for a tick it answered that differs from
the one it answered (frames for later ticks, published by someone else, had pushed it on) is answered
again, from its state before that tick; and frames waiting behind a tick that never came are taken
once three of them are there.

### 7.3 The world waits, then steps

The world waits for a command for k from every robot whose agent token is alive, for at most the
scenario's `tick_timeout_s` ({timeout:g} s by default) of wall time; a robot still missing then gets a zero
command for k and a `late-command` event (a fault; the first tick of such a silence also raises
`agent-silent`, and the robot is held until its agent answers again). Then it steps its physics with exactly those
commands and publishes tick k + 1. A slow agent therefore slows the whole fleet (everybody waits for
it), and a silent one costs {timeout:g} s per tick. Each received command is sorted (`world/barrier.py:
admit`; here while the world collects tick {adm_tick} of a run of robots {adm_robots}):

{admission}

### 7.4 The last tick

The last tick's `Tick` and frames carry `final = true` (the goal was reached and held for `settle_s`, or
the duration ran out). **Answer it** like any other: the world still waits for its commands (a missing
one is a `late-command` fault in the summary), but never executes them. Then the world publishes an
`Event` of kind `end`, whose `detail` is the summary as Python's `json.dumps` writes it (not strict
JSON when a value is infinite: `min_clearance_m` is `Infinity` in a world with no obstacle), keeps
its session open 0.2 s so the last messages leave, and closes: its liveliness token goes.

### 7.5 How an agent knows to stop

**When the world's liveliness token (`<ns>/alive/world/*`) is deleted, or the agent's session has lost
its router** (a world killed outright cannot withdraw its token; when it was the router, its clients see
the router go instead: `session.info.routers_zid()` is empty). The project's agent checks both about 5
times a second. `final` and the `end` event say the run is over, and the `Tick` docstring allows an agent
to exit once it has answered `final`; but anyone on the bus could forge a frame with `final = true`,
so the project's processes never stop on a message, and neither should yours. After the world has
gone, withdraw your token and close the session.

### 7.6 The realtime clock

With `--clock realtime` (and always with the `arcos` and `bridges` backends) the world does not wait:
it ticks every `dt_s` of wall time and uses each robot's latest admitted command, from up to the stale
age ({stale:g} s) behind. A command older than that (counted in world ticks from the tick it *arrived*
in) is dropped and the robot held stopped until its agent answers again, with an `agent-silent` event
(a fault) when that silence begins; logs recorded before had a `stale-command` event instead, and only
for a moving robot. The rules of 7.2 are the same; answering late just costs you the tick.
"""

CHECKLIST = """## 8. Pitfalls

- Answer every frame, including the `final` one, and answer it once.
- Subscribe before declaring the token; the formation is not re-sent.
- Never send NaN or an infinity (Python's `json` writes `NaN`, which is not JSON): the command is lost.
- Integers for `tick` and `t_ns` (`12`, not `12.0`).
- Your own robot's key, with your own id in the body.
- Stop on the world's liveliness, not on `final` or the `end` event.
- `fleet replay check` and `fleet replay resim` rebuild the *project's* agents from a log's scenario:
  a log of a run with a foreign agent plays and validates, but `check` reports a divergence at the
  first command that differs from what the project's agent would have sent, and `resim` runs the
  project's agent in its place.
"""


def render() -> str:
    """The whole of docs/PROTOCOL.md."""
    scn_timeout = _default(Scenario, "tick_timeout_s")
    parts = [
        HEADER,
        TRANSPORT.format(default_ns=keys.DEFAULT_NS),
        KEYS_TEXT + "\n" + "\n".join(key_rows()) + "\n\nThe helpers that check and parse keys:\n\n"
        + "\n".join(parser_rows()) + "\n",
        ENCODING.format(decoding="\n".join(decoding_rows())),
        messages_intro(),
        *(message_section(t) for t in MESSAGE_TYPES),
        LIVELINESS.format(startup=STARTUP_TIMEOUT_S),
        CONFIG.format(config_timeout=CONFIG_TIMEOUT_S) + "### AgentConfig\n\n" + schema_block(AgentConfig),
        LOCKSTEP.format(order=" < ".join(" / ".join(f"`{t}`" for t in rank) for rank in TICK_ORDER),
                        timeout=scn_timeout, adm_tick=ADMISSION_TICK, adm_robots=", ".join(ADMISSION_ROBOTS),
                        admission="\n".join(admission_rows()), stale=STALE_S),
        CHECKLIST,
    ]
    return "\n".join(parts)




def main(argv: list[str] | None = None) -> int:
    """Write docs/PROTOCOL.md (or, with --check, exit 3 if it differs from what would be written)."""
    return generator_main(argv, "schemas.protocol_doc", __doc__, OUT, render)


if __name__ == "__main__":
    raise SystemExit(main())
