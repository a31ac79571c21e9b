"""The world's pure timing rules: the lockstep barrier, the realtime stale-command watchdog, and
which agents are present. The world's shell (nodes/world.py) feeds them what arrived and the time
it read; they decide. No I/O, no clock: the tests drive them with arrivals and times.

* **Lockstep** (:class:`Barrier`): tick k waits for a command for tick k from every live robot,
  or until ``tick_timeout_s`` (the scenario's) has passed; a robot still missing then is late
  (a zero command and a ``late-command`` event; the first tick of such a silence also raises
  ``agent-silent``).
* **Realtime** (:class:`Watchdog`): the latest command per robot wins, aged on the world's own
  tick count (the tick it arrived in, not a tick its sender wrote); one older than
  :data:`STALE_S` (in ticks of the scenario's ``dt_s``) is dropped: the robot is held stopped
  until its agent answers again, and an ``agent-silent`` event says so.
* **Admission** (:func:`admit`): a command is used only when its body names the robot of its
  key, a robot of the run, and a tick in the window; anything else is forged or broken.
* **Presence** (:class:`Presence`): liveliness tokens of agents gone (``agent-lost``) and back
  (``agent-back``, only after a fresh config query: the restart path).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

from fleetmath.drive import VelocityCommand
from schemas import keys
from schemas.messages import Command

STALE_S = 0.5
"""Realtime: a robot whose agent sent nothing fresh for this long [s] is held stopped (``agent-silent``)."""
POLL_S = 0.05
"""Lockstep: the longest the shell blocks on its inbox before it services queries and presence [s]."""

Verdict = Literal["use", "straggler", "stale", "foreign"]


def stale_ticks(dt_s: float, stale_s: float = STALE_S) -> int:
    """:data:`STALE_S` in whole ticks of ``dt_s`` [s] (at least one)."""
    return max(1, round(stale_s / dt_s))


def admit(key_robot: str, msg: Command, robots: tuple[str, ...], tick: int, slack: int) -> Verdict:
    """Whether a command received on ``key_robot``'s key may be used for ``tick``.

    ``use``: its body names the robot of its key, a robot of the run, and a tick from ``slack``
    ticks behind ``tick`` up to ``tick``. ``straggler``: the lockstep answer to the last tick,
    normal when the barrier timed out. ``stale``: that robot's own answer to a tick older than
    that, too late to act on (a slow agent, not a forgery). ``foreign``: anything else (forged,
    broken, a future or negative tick): dropped and counted as bad.
    """
    if msg.robot_id != key_robot or key_robot not in robots:
        return "foreign"
    if tick - slack <= msg.tick <= tick:
        return "use"
    if msg.tick == tick - 1:
        return "straggler"
    return "stale" if 0 <= msg.tick < tick else "foreign"


@dataclass
class Barrier:
    """One lockstep tick's wait for the live robots' commands (times in seconds, any origin)."""

    tick: int
    expected: list[str]
    deadline_s: float
    got: dict[str, VelocityCommand] = field(default_factory=dict)

    @classmethod
    def open(cls, tick: int, robots: Iterable[str], lost: Iterable[str], now_s: float,
             timeout_s: float) -> Barrier:
        """The barrier of ``tick`` for every robot not ``lost``, opened at ``now_s``."""
        gone = set(lost)
        return cls(tick=tick, expected=[r for r in robots if r not in gone], deadline_s=now_s + timeout_s)

    def offer(self, robot_id: str, cmd: VelocityCommand) -> None:
        """An admitted command for this tick (one for a robot not expected is ignored)."""
        if robot_id in self.expected:
            self.got[robot_id] = cmd

    def forget(self, lost: Iterable[str]) -> None:
        """Robots whose agent was lost while waiting: no longer waited for."""
        gone = set(lost)
        self.expected = [r for r in self.expected if r not in gone]

    def complete(self) -> bool:
        """Every live robot has answered."""
        return len(self.got) >= len(self.expected)

    def expired(self, now_s: float) -> bool:
        """The timeout has passed."""
        return now_s >= self.deadline_s

    def wait_s(self, now_s: float) -> float:
        """How long the shell may block on its inbox now [s]."""
        return min(POLL_S, max(0.0, self.deadline_s - now_s))

    def late(self) -> list[str]:
        """The robots that did not answer (they get a zero command), in scenario order."""
        return [r for r in self.expected if r not in self.got]


@dataclass
class Watchdog:
    """Realtime: the latest command of each robot, aged in ticks of the world's own clock."""

    stale_after: int
    latest: dict[str, tuple[int, VelocityCommand]] = field(default_factory=dict)

    @classmethod
    def for_dt(cls, dt_s: float) -> Watchdog:
        return cls(stale_after=stale_ticks(dt_s))

    def offer(self, robot_id: str, arrived_tick: int, cmd: VelocityCommand) -> None:
        """A command admitted in tick ``arrived_tick``: it replaces the robot's last one."""
        self.latest[robot_id] = (arrived_tick, cmd)

    def forget(self, robot_id: str) -> None:
        """A lost robot: held stopped from now on."""
        self.latest.pop(robot_id, None)

    def commands(self, tick: int, robots: Iterable[str]) -> tuple[dict[str, VelocityCommand], list[str]]:
        """The commands to apply at ``tick`` and the robots whose agent just fell silent.

        A command that has grown stale is dropped: the robot gets a zero command until its agent's
        next one (each silence is reported once, when it begins).
        """
        out: dict[str, VelocityCommand] = {}
        silent: list[str] = []
        for rid in robots:
            if rid not in self.latest:
                continue
            arrived, cmd = self.latest[rid]
            if tick - arrived >= self.stale_after:
                del self.latest[rid]
                silent.append(rid)
                continue
            out[rid] = cmd
        return out, silent


@dataclass
class Presence:
    """Which robots' agents are gone, from the liveliness tokens that went and came.

    A token that comes back for a lost robot is that robot's agent again only if its process asked
    the world for its config since (a restarted agent asks first, then declares its token): each
    life of an agent asks once, so a return needs one more config query than the returns accepted
    before. A token back without that (declared by someone else) is ``waiting``: the robot stays
    held, until a query comes (``asked_config``) or the token goes again.
    """

    ns: str
    robots: tuple[str, ...]
    lost: set[str] = field(default_factory=set)
    asked: dict[str, int] = field(default_factory=dict)  # config queries served, per robot
    returned: dict[str, int] = field(default_factory=dict)  # returns accepted, per robot
    waiting: set[str] = field(default_factory=set)  # lost robots whose token is back without a fresh query
    refused: int = 0  # returns not accepted (a token back without a fresh config query)

    def _robot(self, key: str) -> str:
        rid = key.rsplit("/", 1)[-1]
        return rid if rid in self.robots and key == keys.alive_key(self.ns, "agent", rid) else ""

    def _fresh(self, rid: str) -> bool:
        return self.asked.get(rid, 0) >= 2 + self.returned.get(rid, 0)

    def _back(self, rid: str) -> None:
        self.lost.discard(rid)
        self.waiting.discard(rid)
        self.returned[rid] = self.returned.get(rid, 0) + 1

    def update(self, came: Iterable[str], went: Iterable[str]) -> tuple[list[str], list[str]]:
        """Tokens that ``went`` and ``came`` since the last call: (robots lost now, robots back now)."""
        lost_now, back_now = [], []
        for key in went:
            rid = self._robot(key)
            self.waiting.discard(rid)
            if rid and rid not in self.lost:
                self.lost.add(rid)
                lost_now.append(rid)
        for key in came:
            rid = self._robot(key)
            if rid and rid in self.lost:
                if self._fresh(rid):
                    self._back(rid)
                    back_now.append(rid)
                elif rid not in self.waiting:
                    self.waiting.add(rid)
                    self.refused += 1
        return lost_now, back_now

    def asked_config(self, rid: str) -> bool:
        """A config query for ``rid`` was served; True when it brings back an agent whose token was waiting."""
        self.asked[rid] = self.asked.get(rid, 0) + 1
        if rid in self.waiting and self._fresh(rid):
            self._back(rid)
            return True
        return False
