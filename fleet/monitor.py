"""The launcher's eye on a running fleet: warnings as they happen, a live status line on a terminal.

It is one more zenoh client of the run, subscribed to the events (always) and, for the live
line only, to the agents' states (sim time, goal distance, formation error). It only reads.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from schemas import keys
from schemas.config import Scenario
from schemas.messages import AgentState, Event
from transport.bus import BusOptions, Inbox, open_session

WARN_KINDS = {"agent-lost", "late-command", "stale-command", "agent-silent", "link-lost", "bad-formation-request",
              "bad-message"}
"""Event kinds printed as warnings the moment they are seen."""
NOTE_KINDS = {"formation", "link-up", "leader-succession"}
"""Event kinds printed as notes."""
LIVE_PERIOD_S = 0.25


class Monitor:
    """Prints a run's warnings and (``live``) a status line to ``out``; ``poll`` from the launcher loop."""

    def __init__(self, endpoint: str, ns: str, scn: Scenario, live: bool, out: TextIO = sys.stderr,
                 config_file: str = "", config_json: str = "") -> None:
        self._cm = open_session(BusOptions(mode="client", connect=(endpoint,), ns=ns, config_file=config_file,
                                           config_json=config_json))
        session = self._cm.__enter__()
        exprs = (keys.event_key(ns), keys.all_of(ns, "state")) if live else (keys.event_key(ns),)
        self.inbox = Inbox(session, ns, exprs)
        self.live, self.out, self.scn = live, out, scn
        self.warnings: list[str] = []
        self.faults = 0
        self.t_s = 0.0
        self.goal_m = -1.0
        self.errors: dict[str, float] = {}
        self._first: tuple[float, float] | None = None  # (wall, sim) at the first state seen
        self._shown = 0.0
        self._line = False

    def poll(self) -> None:
        """Handle everything received since the last call."""
        for _key, msg, _ in self.inbox.drain():
            if isinstance(msg, Event):
                self._event(msg)
            elif isinstance(msg, AgentState):
                self._state(msg)
        if self.live and time.monotonic() - self._shown >= LIVE_PERIOD_S:
            self._show()

    def _event(self, ev: Event) -> None:
        if ev.kind in WARN_KINDS:
            self.faults += 1
            text = f"t={ev.t_ns / 1e9:.1f} s {ev.kind}" + (f" {ev.robot_id}" if ev.robot_id else "") + f": {ev.detail}"
            self.warnings.append(text)
            self._print(f"fleet up: warning: {text}")
        elif ev.kind in NOTE_KINDS:
            self._print(f"fleet up: t={ev.t_ns / 1e9:.1f} s {ev.kind} {ev.robot_id}{ev.detail}".rstrip())

    def _state(self, st: AgentState) -> None:
        self.t_s = max(self.t_s, st.t_ns / 1e9)
        if self._first is None:
            self._first = (time.monotonic(), self.t_s)
        if st.role == "leader":
            self.goal_m = st.goal_distance_m
        else:
            self.errors[st.robot_id] = st.formation_error_m

    def status(self) -> str:
        """The live line: sim time, speed, goal distance, worst formation error, faults."""
        rate = ""
        if self._first is not None:
            wall = time.monotonic() - self._first[0]
            if wall > 0.5:
                rate = f"  {(self.t_s - self._first[1]) / self.scn.dt_s / wall:5.0f} ticks/s"
        worst = max(self.errors.values(), default=0.0)
        return (f"t={self.t_s:6.1f} s{rate}  goal {self.goal_m:5.2f} m  formation err max {worst:4.2f} m"
                f"  faults {self.faults}")

    def _show(self) -> None:
        self._shown = time.monotonic()
        self.out.write("\r\x1b[2K" + self.status())
        self.out.flush()
        self._line = True

    def _print(self, text: str) -> None:
        if self._line:
            self.out.write("\r\x1b[2K")
            self._line = False
        self.out.write(text + "\n")
        self.out.flush()

    def close(self) -> None:
        """Drain the last messages, end the live line, close the session."""
        self.poll()
        if self._line:
            self.out.write("\n")
            self.out.flush()
        self.inbox.close()
        self._cm.__exit__(None, None, None)
