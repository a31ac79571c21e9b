"""A lockstep run of world and agent cores in one process, no zenoh, no log: for sweeps and tests.

The world core (world.run.WorldRun) and every agent core (agents.core.agent_step, fed through the
TickAssembler the agent process uses) step exactly as ``fleet up`` steps them in lockstep, so the
summary is the one ``fleet up`` writes for the same scenario and seed (tests/test_delay.py checks
one). Besides the summary it measures the turn-rate saturation of every robot.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec

from agents.core import TickAssembler, agent_step, initial_state
from schemas.config import Scenario, agent_config
from schemas.messages import AgentState, Command, Formation, Pose, SonarScan, Tick
from world.run import WorldRun

__all__ = ["InProcessResult", "run_in_process"]

SAT_EPS_RADPS = 1e-9


class InProcessResult(msgspec.Struct, frozen=True, kw_only=True):
    """The run's summary (as ``fleet up``'s world part) and the turn-rate saturation figures.

    ``saturated_all`` / ``saturated_window``: per robot, the fraction of its commands with
    |w| at the limit over the whole run / over the last 10 s (the formation RMS window).
    """

    summary: dict[str, object]
    saturated_all: dict[str, float]
    saturated_window: dict[str, float]


TickObserver = Callable[[WorldRun, dict[str, AgentState]], None]
"""Called once per tick, after the agents answered and before the world steps: the run (ground
truth, read only) and each agent's AgentState report of this tick (for evaluation metrics)."""


def run_in_process(
    scn: Scenario, seed: int | None = None, ns: str = "fleet/inprocess", on_tick: TickObserver | None = None
) -> InProcessResult:
    """Run ``scn`` to its end in lockstep, in this process; ``seed`` defaults to the scenario's."""
    run = WorldRun(scn, scn.seed if seed is None else seed, ns)
    cfgs = {rid: agent_config(scn, rid) for rid in run.robot_ids}
    states = {rid: initial_state(c) for rid, c in cfgs.items()}
    asms = {rid: TickAssembler(rid, c.robots) for rid, c in cfgs.items()}
    w_max = scn.limits.w_max_radps
    sat: dict[str, list[bool]] = {rid: [] for rid in run.robot_ids}
    while True:
        outs = run.outputs()
        feed = [m for _, m in outs if isinstance(m, (Pose, SonarScan, Formation, Tick))]
        cmds: dict[str, tuple[float, float]] = {}
        reports: dict[str, AgentState] = {}
        for rid, asm in asms.items():
            for msg in feed:
                for inp, _final in asm.add(msg):
                    states[rid], cmd, reports[rid] = agent_step(states[rid], inp, cfgs[rid])
                    cmds[rid] = _vw(cmd)
                    sat[rid].append(abs(cmd.w_radps) >= w_max - SAT_EPS_RADPS)
        if on_tick is not None:
            on_tick(run, reports)
        final = outs[-1][1].final  # type: ignore[attr-defined]
        if final:
            break
        run.advance(cmds)
    window = run.window_ticks
    return InProcessResult(
        summary=run.summary(),
        saturated_all={r: _frac(s) for r, s in sat.items()},
        saturated_window={r: _frac(s[-window:]) for r, s in sat.items()},
    )


def _vw(cmd: Command) -> tuple[float, float]:
    return cmd.v_mps, cmd.w_radps


def _frac(flags: list[bool]) -> float:
    return sum(flags) / len(flags) if flags else math.nan
