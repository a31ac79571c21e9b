"""Named evaluation suites: which generated worlds, how many robots, how long.

A suite is a cycle of entries (kind, robots, duration): world i of the suite is entry
i mod len(entries), generated as world i of that kind with the suite's seed
(``world.generate.generate``). Variants are lists of ``KEY=VALUE`` scenario overrides
(``replay.spec.apply_sets``), applied to every world of the suite.
"""

from __future__ import annotations

import msgspec

from world.generate import World, generate


class Entry(msgspec.Struct, frozen=True):
    kind: str
    robots: int = 1
    duration_s: float = 100.0


SUITES: dict[str, tuple[Entry, ...]] = {
    "dense": (Entry("dense"),),
    "dense-formations": (Entry("dense", 2, 150.0), Entry("dense", 3, 150.0), Entry("dense", 4, 150.0)),
    "open": (Entry("open-sparse"), Entry("open-medium"), Entry("open-dense"),
             Entry("open-sparse", 3, 150.0), Entry("open-medium", 4, 150.0), Entry("open-dense", 2, 150.0)),
    "corridor": (Entry("doorway"), Entry("doorway", 2, 150.0), Entry("doorway", 3, 150.0),
                 Entry("doorway", 4, 150.0), Entry("doorway", 5, 150.0)),
    "traps": (Entry("trap"), Entry("trap", 2, 150.0)),
    "goalwall": (Entry("goalwall"), Entry("goalwall", 3, 150.0)),
    "walled": (Entry("walled"),),
    "walled-pair": (Entry("walled", 2, 150.0),),
    "walled-formations": (Entry("walled", 2, 150.0), Entry("walled", 3, 150.0), Entry("walled", 4, 150.0)),
    "ci": (Entry("dense"), Entry("dense"), Entry("open-medium"), Entry("dense", 2, 150.0), Entry("doorway"),
           Entry("dense"), Entry("trap"), Entry("open-dense", 3, 150.0), Entry("goalwall"), Entry("doorway", 2, 150.0)),
}
"""Suite name -> the entries its worlds cycle through."""

DEFAULT_WORLDS = {"dense": 300, "dense-formations": 300, "ci": 20}
"""Worlds per suite when --worlds is not given (otherwise 100)."""

VARIANTS: dict[str, tuple[str, ...]] = {
    "default": (),
    "paper": ("follower.cbf=false", "leader.planner=false", "follower.breadcrumbs=false"),
}
"""Built-in variants: the default agents, and the paper-literal ones (pure sonar APF leader with its
boundary-following escape, followers with the protected shell alone)."""


def world_of(suite: str, seed: int, i: int) -> World:
    """World i of ``suite`` for ``seed``."""
    entries = SUITES[suite]
    e = entries[i % len(entries)]
    return generate(e.kind, seed, i, e.robots, e.duration_s)


def parse_variant(text: str) -> tuple[str, tuple[str, ...]]:
    """``name=key=value,key=value`` (or a built-in name) -> (name, overrides)."""
    name, sep, rest = text.partition("=")
    if not sep:
        if name not in VARIANTS:
            raise ValueError(f"unknown variant {name!r}: built in are {', '.join(VARIANTS)}; "
                             "or give NAME=KEY=VALUE,KEY=VALUE")
        return name, VARIANTS[name]
    sets = tuple(s.strip() for s in rest.split(",") if s.strip())
    base = VARIANTS.get(name, ())
    return name, (*base, *sets)
