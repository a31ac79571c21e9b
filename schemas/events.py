"""Event kinds: the one table of what the world (and its shell, and its ARCOS links) reports.

``Event.kind`` on the wire is one of :data:`EventKind`. Which kinds are faults, which the pure
run coordinator publishes and which its shell publishes (timing, presence) is decided here only:
``world.run`` counts faults with it, ``replay.resim`` replays the shell's kinds from a log.
"""

from __future__ import annotations

from typing import Literal, get_args

EventKind = Literal[
    "start", "end",  # the run's frame
    "formation", "bad-formation-request", "leader-succession", "formation-failed",  # the run coordinator
    "late-command", "agent-lost", "agent-back", "stale-command",  # the world's shell: agents' timing, presence
    "agent-silent",  # an agent there that stopped answering (realtime: what stale-command was in older logs)
    "link-up", "link-lost", "true-pose", "bad-sip",  # the arcos backend's links
]
EVENT_KINDS: frozenset[str] = frozenset(get_args(EventKind))

NOT_FAULTS: frozenset[str] = frozenset({"start", "end", "formation", "leader-succession", "agent-back",
                                        "link-up", "true-pose"})
"""Kinds that are not faults; every other kind counts in the summary's ``faults``."""

RUN_KINDS: frozenset[str] = frozenset({"formation", "bad-formation-request", "leader-succession", "formation-failed"})
"""Kinds the pure run coordinator (world.run.WorldRun) publishes itself."""

SHELL_KINDS: frozenset[str] = frozenset({"agent-lost", "agent-back", "late-command", "agent-silent"})
"""Kinds the world's shell publishes about the agents' lockstep timing and presence (resim replays them)."""

REPRODUCIBLE: frozenset[str] = frozenset({"start", "end"}) | RUN_KINDS | SHELL_KINDS
"""Kinds a lockstep resimulation reproduces; the others (stale-command, link-*) depend on wall time, as does
agent-silent on the realtime clock."""


def is_fault(kind: str) -> bool:
    """Whether an event of ``kind`` counts as a fault."""
    return kind not in NOT_FAULTS


def formation_detail(squad: str, name: str) -> str:
    """The detail of a formation event (and the head of a refusal's): the formation's name, after its
    squad's id in a world of squads (``A: diamond``)."""
    return f"{squad}: {name}" if squad else name
