"""world/barrier.py: the lockstep barrier, the realtime watchdog, admission and presence, driven by
arrivals and times passed in (no process, no clock)."""

from __future__ import annotations

from fleetmath.drive import VelocityCommand
from schemas import keys
from schemas.messages import Command
from world.barrier import STALE_S, Barrier, Presence, Watchdog, admit, stale_ticks

NS = "fleet/t"
ROBOTS = ("r0", "r1", "r2")
GO = VelocityCommand(0.3, 0.1)


def _cmd(rid: str, tick: int) -> Command:
    return Command(tick=tick, t_ns=0, robot_id=rid, v_mps=0.3, w_radps=0.1)


def test_the_barrier_waits_for_every_live_robot_and_names_the_late_one() -> None:
    b = Barrier.open(7, ROBOTS, lost=(), now_s=100.0, timeout_s=2.0)
    b.offer("r0", GO)
    b.offer("r2", GO)
    assert not b.complete()
    assert not b.expired(101.9)
    assert b.expired(102.0)  # tick_timeout_s after opening
    assert b.late() == ["r1"]  # the shell publishes late-command for it, and it gets a zero command
    assert b.got == {"r0": GO, "r2": GO}


def test_the_barrier_blocks_at_most_a_poll_and_never_past_its_deadline() -> None:
    b = Barrier.open(0, ROBOTS, lost=(), now_s=0.0, timeout_s=2.0)
    assert 0.0 < b.wait_s(0.0) <= 0.05
    assert abs(b.wait_s(1.99) - 0.01) < 1e-9
    assert b.wait_s(5.0) == 0.0


def test_a_lost_agent_is_not_waited_for_nor_late() -> None:
    b = Barrier.open(3, ROBOTS, lost=("r2",), now_s=0.0, timeout_s=2.0)
    assert b.expected == ["r0", "r1"]
    b.offer("r0", GO)
    b.forget({"r1"})  # lost while the world waited
    assert b.complete()
    assert b.late() == []
    b.offer("r2", GO)  # a lost robot's command is not taken
    assert "r2" not in b.got


def test_admission_of_commands() -> None:
    assert admit("r1", _cmd("r1", 5), ROBOTS, 5, 0) == "use"
    assert admit("r1", _cmd("r1", 4), ROBOTS, 5, 0) == "straggler"  # the answer to a timed-out tick
    assert admit("r1", _cmd("r0", 5), ROBOTS, 5, 0) == "foreign"  # body names another robot than its key
    assert admit("r9", _cmd("r9", 5), ROBOTS, 5, 0) == "foreign"  # a robot the run lacks
    assert admit("r1", _cmd("r1", 10**12), ROBOTS, 5, 5) == "foreign"  # far future: never fresh
    assert admit("r1", _cmd("r1", 2), ROBOTS, 5, 5) == "use"  # realtime: within the staleness window
    assert admit("r1", _cmd("r1", -1), ROBOTS, 5, 5) == "foreign"  # no tick is negative
    assert admit("r1", _cmd("r1", -1), ROBOTS, 5, 0) == "foreign"
    assert admit("r1", _cmd("r1", 3), ROBOTS, 5, 0) == "stale"  # its own answer, two ticks late: not a forgery
    assert admit("r1", _cmd("r1", 0), ROBOTS, 6, 5) == "stale"  # realtime: older than the staleness window
    assert admit("r9", _cmd("r9", 4), ROBOTS, 5, 0) == "foreign"  # a robot the run lacks is never a straggler
    assert admit("r1", _cmd("r0", 3), ROBOTS, 5, 0) == "foreign"


def test_stale_ticks_come_from_dt() -> None:
    assert STALE_S == 0.5
    assert stale_ticks(0.1) == 5
    assert stale_ticks(0.05) == 10
    assert stale_ticks(1.0) == 1  # at least one tick


def test_watchdog_holds_a_robot_whose_agent_fell_silent_and_says_so_once() -> None:
    w = Watchdog.for_dt(0.1)
    w.offer("r0", 10, GO)
    w.offer("r1", 10, VelocityCommand(0.0, 0.0))
    for tick in range(10, 15):
        cmds, silent = w.commands(tick, ROBOTS)
        assert cmds == {"r0": GO, "r1": (0.0, 0.0)} and silent == []
    cmds, silent = w.commands(15, ROBOTS)  # 0.5 s on the world's clock after they arrived
    assert cmds == {} and silent == ["r0", "r1"]  # agent-silent for both, moving or not
    assert w.commands(16, ROBOTS) == ({}, [])  # held, said once
    w.offer("r1", 17, GO)  # it answers again: driven again, and a later silence is said again
    assert w.commands(17, ROBOTS) == ({"r1": GO}, []) and w.commands(22, ROBOTS) == ({}, ["r1"])


def test_watchdog_ages_on_arrival_not_on_the_tick_the_sender_wrote() -> None:
    """A far-future tick in a command body cannot keep a robot moving: age counts from arrival."""
    w = Watchdog.for_dt(0.1)
    w.offer("r0", 20, GO)
    assert w.commands(24, ROBOTS)[0] == {"r0": GO}
    assert w.commands(25, ROBOTS) == ({}, ["r0"])
    w.offer("r1", 30, GO)
    w.forget("r1")  # its agent was lost: held stopped at once
    assert w.commands(30, ROBOTS) == ({}, [])


def test_a_token_back_without_a_fresh_config_query_is_not_the_agent() -> None:
    """Someone else declares a dead agent's token: the robot stays held; once the real agent asks for its
    config (its token may be there already), it is back; a forged return after that needs another query."""
    p = Presence(NS, ROBOTS)
    tok = keys.alive_key(NS, "agent", "r1")
    p.asked_config("r1")
    p.update(came=(), went=(tok,))
    assert p.update(came=(tok,), went=()) == ([], []) and p.lost == {"r1"} and p.refused == 1
    assert p.update(came=(tok,), went=()) == ([], []) and p.refused == 1  # counted once while it waits
    assert p.asked_config("r1") is True and p.lost == set()  # the restarted agent asked: back
    p.update(came=(), went=(tok,))
    assert p.update(came=(tok,), went=()) == ([], []) and p.refused == 2  # one query, one return
    p.update(came=(), went=(tok,))  # the forged token goes: nothing waits any more
    assert p.waiting == set() and p.asked_config("r1") is False and p.lost == {"r1"}
    assert p.update(came=(tok,), went=()) == ([], ["r1"])


def test_presence_reports_lost_and_back_agents_once() -> None:
    p = Presence(NS, ROBOTS)
    tok = keys.alive_key(NS, "agent", "r1")
    p.asked_config("r1")  # its first life asked for its config
    assert p.update(came=(), went=(tok,)) == (["r1"], [])
    assert p.update(came=(), went=(tok,)) == ([], [])  # once
    assert p.lost == {"r1"}
    assert p.asked_config("r1") is False  # the restarted process asks first (nothing was waiting)...
    assert p.update(came=(tok,), went=()) == ([], ["r1"])  # ...then declares its token: back
    assert p.lost == set() and p.refused == 0
    # the recorder's token, another namespace's agent, a robot the run lacks: not agents of this run
    others = (keys.alive_key(NS, "recorder", "recorder"), keys.alive_key("fleet/x", "agent", "r0"),
              keys.alive_key(NS, "agent", "r9"))
    assert p.update(came=(), went=others) == ([], [])
