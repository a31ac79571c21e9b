"""An agent process's warm-up: a scratch agent over made-up ticks, before it says it is up, that leaves the
real agent's answers exactly as they would have been."""

from __future__ import annotations

import pytest

from engine.agent import WARM_UP_TICKS, warm_up
from engine.lockstep import Fleet, lockstep
from schemas.codec import encode
from schemas.config import agent_config, load_scenario
from tests.conftest import SCENARIOS
from world.run import WorldRun

NS = "fleet/warm"


@pytest.mark.parametrize("name", ["diamond.toml", "squads_crossing.toml"])
def test_every_agent_answers_every_made_up_tick(name: str) -> None:
    scn = load_scenario(SCENARIOS / name)
    for r in scn.robots:
        assert warm_up(agent_config(scn, r.id), NS) == WARM_UP_TICKS, r.id
    assert len(scn.robots) > 1


def _answers(warm: bool) -> list[bytes]:
    scn = load_scenario(SCENARIOS / "diamond.toml")
    run = WorldRun(scn, scn.seed, NS)
    fleet = Fleet(scn, NS, run.robot_ids, run.seed)
    if warm:  # as every agent process does before its token
        for rid in fleet.agents:
            warm_up(agent_config(scn, rid, run.seed), NS)
    out = []
    for n, step in enumerate(lockstep(run, fleet)):
        out += [encode(m) for _, m in step.messages]
        if n == 40:
            break
    return out


def test_a_warm_up_changes_no_byte_of_the_run() -> None:
    assert _answers(True) == _answers(False)
