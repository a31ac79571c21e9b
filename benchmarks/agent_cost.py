"""An agent's cost per tick against the fleet's size: callbacks and CPU per agent per tick for N robots.

In one process, no zenoh: the world core runs the generated N-robot field (scale_realtime's
``fleet_scenario``) in lockstep; each tick's messages are encoded once, and every agent is handed
what its process subscribes to, decoded as its Inbox decodes it (schemas.codec.decode), through
its AgentRunner. Per agent per tick (mean over all agents, over the followers, and the leader,
whose planner costs more) it reports: callbacks (messages delivered to the agent), bytes
received, CPU of receiving (decode + assemble) and of stepping the core [ms, process time].

It runs against either message shape: with per-agent input frames (``schemas.keys.inputs_key``)
an agent subscribes to its frame and the formation; without (the tree before frames) to every
pose, its sonar, the tick and the formation. To measure the tree before, put that tree first on
the path: ``PYTHONPATH=/path/to/old/tree python benchmarks/agent_cost.py``.
Usage: python benchmarks/agent_cost.py [--n 4,16,60] [--ticks 100] [--warmup 10]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scale_realtime import fleet_scenario

from engine.agent import AgentRunner
from fleetmath.drive import VelocityCommand
from schemas import keys
from schemas.codec import decode, encode
from schemas.config import agent_config, decode_scenario
from world.run import WorldRun

NS = "fleet/bench"
FRAMES = hasattr(keys, "inputs_key")


def subscribed(key: str, rid: str) -> bool:
    """Whether agent ``rid``'s process receives a message on ``key``."""
    if key == keys.formation_key(NS):
        return True
    if FRAMES:
        return key == keys.inputs_key(NS, rid)
    return key in (keys.tick_key(NS), keys.sonar_key(NS, rid)) or (
        keys.robot_of(key) != "" and key.endswith("/pose"))


def measure(n: int, ticks: int, warmup: int) -> dict[str, object]:
    """Figures of ``ticks`` ticks of an N-robot run, after ``warmup`` ticks not counted (first calls, caches)."""
    scn = decode_scenario(fleet_scenario(n, (ticks + warmup) * 0.1 + 1.0))
    run = WorldRun(scn, scn.seed, NS)
    agents = {rid: AgentRunner(agent_config(scn, rid), NS) for rid in run.robot_ids}
    zero = {"calls": 0, "bytes": 0, "recv_s": 0.0, "step_s": 0.0}
    acc = {rid: dict(zero) for rid in agents}
    for i in range(ticks + warmup):
        if i == warmup:
            acc = {rid: dict(zero) for rid in agents}
        group = run.tick_group()
        wire = [(k, encode(m)) for k, m in group.messages]
        cmds: dict[str, VelocityCommand] = {}
        for rid, agent in agents.items():
            a = acc[rid]
            for key, data in wire:
                if not subscribed(key, rid):
                    continue
                a["calls"] += 1
                a["bytes"] += len(data)
                t0 = time.process_time()
                inps = agent.inputs(decode(NS, key, data))
                t1 = time.process_time()
                a["recv_s"] += t1 - t0
                for inp in inps:
                    ans = agent.step(inp)
                    cmds[rid] = VelocityCommand(ans.cmd.v_mps, ans.cmd.w_radps)
                a["step_s"] += time.process_time() - t1
        if group.final:
            break
        run.advance(cmds)
    out: dict[str, object] = {"n": n, "ticks": ticks, "shape": "frames" if FRAMES else "per-robot"}
    for role, rids in (("all", list(agents)), ("followers", [r for r in agents if r != scn.leader_id]),
                       ("leader", [scn.leader_id])):
        if rids:
            out[role] = _per_agent_tick([acc[r] for r in rids], ticks)
    return out


def _per_agent_tick(accs: list[dict[str, float]], ticks: int) -> dict[str, float]:
    per = len(accs) * ticks
    recv, step = sum(a["recv_s"] for a in accs), sum(a["step_s"] for a in accs)
    return {"callbacks": round(sum(a["calls"] for a in accs) / per, 2),
            "bytes": round(sum(a["bytes"] for a in accs) / per),
            "receive_ms": round(1000 * recv / per, 4), "step_ms": round(1000 * step / per, 4),
            "cpu_ms": round(1000 * (recv + step) / per, 4)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="4,16,60", help="fleet sizes (default 4,16,60)")
    ap.add_argument("--ticks", type=int, default=100, help="ticks measured per size (default 100)")
    ap.add_argument("--warmup", type=int, default=10, help="ticks run first, not measured (default 10)")
    a = ap.parse_args(argv)
    out = [measure(int(n), a.ticks, a.warmup) for n in a.n.split(",")]
    print(json.dumps({"load_1min": os.getloadavg()[0], "results": out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
