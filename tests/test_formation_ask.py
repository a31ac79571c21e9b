"""A formation that never reached an agent is asked for again, and the world answers with what it sent.

The world publishes a formation once, when it changes; a restarted agent whose subscription was not yet
routed when its return made the world publish one would hold every later frame, which names it, and
serve no tick again. Real processes on loopback: a real ``fleet agent`` against a session of the test's
that plays the world's part from a real WorldRun's messages but withholds the formation; and a real
``fleet world``, asked for a formation it published.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from queue import Empty, SimpleQueue

import pytest
import zenoh

from schemas import keys
from schemas.codec import decode_as, encode
from schemas.config import agent_config, load_scenario
from schemas.messages import Command, Formation
from tests.conftest import ROOT, SCENARIOS, wait_listening, wait_until
from transport.bus import BusOptions, Presence, Publishers, fetch, free_port, open_session
from world.run import WorldRun

SCENARIO = SCENARIOS / "two_robot_line.toml"


def _fleet(log: Path, *args: str) -> subprocess.Popen:
    """``python -m fleet ARGS``, its log (stderr) into ``log``."""
    with log.open("w") as err:
        return subprocess.Popen([sys.executable, "-m", "fleet", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=err)


def _world_queries(ns: str, config: bytes, formation: Formation, has_it: bool, asked: SimpleQueue):
    """The world's queryable, played by the test: the config; the formation when ``has_it``, else a refusal."""

    def answer(query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if key == keys.config_key(ns, "r1"):
            query.reply(key, config)
        elif (tick := keys.formation_query_tick(ns, key)) >= 0:
            asked.put(tick)
            if has_it and tick == formation.tick:
                query.reply(key, encode(formation))
            else:
                query.reply_err(f"no formation of tick {tick} held")

    return answer


def _drive(session, ns: str, run: WorldRun, cmds: SimpleQueue, refused: Callable[[], bool]) -> list[Command]:
    """Publish the run's ticks one at a time, all but the formation, until the agent answers one (its
    commands) or says it was refused (none); 30 s at most."""
    pubs, msgs, got = Publishers(session), run.tick_group().messages, []
    deadline = time.monotonic() + 30.0
    while not got and not refused() and time.monotonic() < deadline:
        for key, msg in msgs:
            if key != keys.formation_key(ns):  # the formation never reaches the agent
                pubs.put(key, msg)
        try:
            got.append(decode_as(cmds.get(timeout=0.1), Command))
        except Empty:
            run.advance({})
            msgs = run.tick_group().messages
    return got


@pytest.mark.parametrize("world_has_it", [True, False], ids=["answered", "refused"])
def test_an_agent_asks_for_a_formation_it_never_received(tmp_path: Path, world_has_it: bool) -> None:
    ns = f"test/ask{int(world_has_it)}"
    scn = load_scenario(SCENARIO)
    run = WorldRun(scn, scn.seed, ns)
    formation = next(m for k, m in run.tick_group().messages if k == keys.formation_key(ns))
    run = WorldRun(scn, scn.seed, ns)  # afresh: publishing a tick is a step of the run
    asked: SimpleQueue = SimpleQueue()
    answer = _world_queries(ns, encode(agent_config(scn, "r1", scn.seed)), formation, world_has_it, asked)
    endpoint, log = f"tcp/127.0.0.1:{free_port()}", tmp_path / "agent.log"
    cmds: SimpleQueue = SimpleQueue()
    with open_session(BusOptions(mode="router", listen=(endpoint,), connect=(), ns=ns)) as session:
        wait_listening(endpoint)
        keep = [session.declare_queryable(keys.world_queryables(ns), answer),
                session.declare_subscriber(keys.cmd_key(ns, "r1"), lambda s: cmds.put(s.payload.to_bytes())),
                session.liveliness().declare_token(keys.alive_key(ns, "world", "world"))]
        agent = _fleet(log, "agent", "--id", "r1", "--connect", endpoint, "--ns", ns)
        try:
            up = Presence(session, keys.alive_key(ns, "agent", "r1"))
            wait_until(lambda: up.poll()[0], 60.0, "the agent never declared its token")
            got = _drive(session, ns, run, cmds, lambda: not world_has_it and "asked the world for the formation"
                         in log.read_text())
        finally:
            agent.kill()
            agent.wait()
            for k in keep:
                k.undeclare()
    text = log.read_text()
    assert not asked.empty() and asked.get() == formation.tick, text  # it asked for the one its frames name
    if world_has_it:
        assert got and got[0].tick == 0, text  # tick 0 answered, with the formation of tick 0
        assert "the formation of tick 0 never came; the world sent it again" in text
    else:
        assert not got, text  # without it, no tick is complete: the agent answers nothing, and says why
        assert "asked the world for the formation of tick 0: no formation of tick 0 held" in text


def test_the_world_answers_a_formation_query_with_the_bytes_it_published(tmp_path: Path) -> None:
    ns = "test/worldask"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    world = _fleet(tmp_path / "world.log", "world", str(SCENARIO), "--listen", endpoint, "--ns", ns,
                   "--clock", "lockstep")
    published: SimpleQueue = SimpleQueue()
    try:
        wait_listening(endpoint)
        with open_session(BusOptions(mode="client", connect=(endpoint,), ns=ns)) as session:
            sub = session.declare_subscriber(keys.formation_key(ns), lambda s: published.put(s.payload.to_bytes()))
            # the agents' tokens: the world starts its first tick (and publishes its formation)
            tokens = [session.liveliness().declare_token(keys.alive_key(ns, "agent", r.id)) for r in
                      load_scenario(SCENARIO).robots]
            sent = published.get(timeout=60.0)
            tick = decode_as(sent, Formation).tick
            assert fetch(session, keys.formation_query_key(ns, tick), timeout_s=10.0) == sent
            with pytest.raises(Exception, match=f"no formation of tick {tick + 7} held"):
                fetch(session, keys.formation_query_key(ns, tick + 7), timeout_s=10.0)
            for t in tokens:
                t.undeclare()
            sub.undeclare()
    finally:
        world.kill()
        world.wait()
