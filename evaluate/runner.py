"""Run a suite's worlds under each variant, in process, in parallel workers: one row per run.

Each run is ``engine.lockstep.run_in_process`` on the generated scenario with the variant's
overrides; a tick observer collects what the summary lacks (the leader's path length and its
behaviour episodes, the followers' behaviours at the end). A failed run leaves its scenario file
and its MCAP (``replay.resim``: the same lockstep run, recorded) under ``failures/``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from multiprocessing import get_context
from pathlib import Path

import msgspec

from engine.lockstep import run_in_process
from evaluate import passability
from evaluate.suites import world_of
from replay.spec import apply_sets, to_toml
from schemas.messages import AgentState
from world.run import WorldRun

FAR_M = 2.0
"""A follower ending farther than this from its slot is reported with its last behaviour."""


class Task(msgspec.Struct, frozen=True):
    suite: str
    seed: int
    index: int
    variant: str
    sets: tuple[str, ...]
    out: str
    artifacts: bool = True


class _Observer:
    """Per-tick bookkeeping of one run (ground truth from the WorldRun, behaviours from the agents)."""

    def __init__(self) -> None:
        self.path_m = 0.0
        self.last: tuple[float, float] | None = None
        self.prev: dict[str, str] = {}
        self.episodes: dict[str, int] = {}
        self.behaviour: dict[str, str] = {}
        self.arrived_s = math.nan
        self.ticks = 0

    def __call__(self, run: WorldRun, reports: dict[str, AgentState]) -> None:
        self.ticks += 1
        x, y, _ = run._pose_of(run.leader_id)
        if self.last is not None:
            self.path_m += math.hypot(x - self.last[0], y - self.last[1])
        self.last = (x, y)
        if math.isnan(self.arrived_s) and math.hypot(x - run.scn.goal.x_m, y - run.scn.goal.y_m) <= \
                run.scn.leader.goal_tolerance_m:
            self.arrived_s = run.tick * run.scn.dt_s
        for rid, st in reports.items():
            b = st.behaviour
            if b != self.prev.get(rid):
                key = f"{st.role}:{b}"
                self.episodes[key] = self.episodes.get(key, 0) + 1
            self.prev[rid] = b
            self.behaviour[rid] = b


def run_task(task: Task) -> dict[str, object]:
    """One run: the generated world, the variant applied, the metrics row."""
    w = world_of(task.suite, task.seed, task.index)
    scn = apply_sets(w.scenario, task.sets)
    t0 = time.perf_counter()
    obs = _Observer()
    res = run_in_process(scn, on_tick=obs)
    wall = time.perf_counter() - t0
    s = res.summary
    ref = passability.check(scn, cell_m=0.1)
    slot_errs = dict(s["final_slot_errors_m"])  # type: ignore[call-overload]
    far = {rid: e for rid, e in slot_errs.items() if e > FAR_M}
    ok = bool(s["success"]) and s["collisions"] == 0
    row: dict[str, object] = {
        "suite": task.suite, "variant": task.variant, "seed": task.seed, "world": task.index, "kind": w.kind,
        "robots": len(scn.robots), "name": scn.name, "passage_m": ref["bottleneck_m"],
        "carved_m": w.passage_m, "density_ppm2": w.density_ppm2,
        "success": ok, "goal_settled": bool(s["success"]), "leader_arrived": not math.isnan(obs.arrived_s),
        "end_reason": s["end_reason"], "collisions": s["collisions"],
        "time_to_goal_s": round(float(s["sim_s"]), 2) if s["success"] else math.nan,
        "leader_arrival_s": obs.arrived_s,
        "goal_distance_m": s["goal_distance_m"],
        "path_ratio": round(obs.path_m / float(ref["shortest_m"]), 4) if math.isfinite(float(ref["shortest_m"]))
        and ref["shortest_m"] > 0 else math.nan,
        "formation_rms_m": s["formation_rms_m"], "formation_rms_run_m": s["formation_rms_run_m"],
        "min_clearance_m": s["min_clearance_m"],
        "stall_recoveries": obs.episodes.get("leader:stall-recover", 0),
        "escape_episodes": obs.episodes.get("leader:escape", 0),
        "trail_episodes": obs.episodes.get("follower:trail", 0),
        "turn_saturation": round(max(res.saturated_all.values()), 4),
        "max_final_slot_error_m": max(slot_errs.values(), default=0.0),
        "far_followers": ";".join(f"{rid}:{e:.2f}m:{obs.behaviour.get(rid, '?')}" for rid, e in sorted(far.items())),
        "wall_s": round(wall, 3),
    }
    if not ok and task.artifacts:
        _artifacts(task, scn)
    return row


def _artifacts(task: Task, scn: object) -> None:
    from replay.resim import resim
    from replay.spec import spec_from_scenario

    d = Path(task.out) / "failures" / task.variant
    d.mkdir(parents=True, exist_ok=True)
    toml = d / f"{scn.name}.toml"  # type: ignore[attr-defined]
    toml.write_text(f"# fleet eval failure: suite {task.suite}, variant {task.variant}, world {task.index}\n"
                    + to_toml(msgspec.json.decode(msgspec.json.encode(scn))))
    spec = spec_from_scenario(toml)
    with open(d / f"{scn.name}.mcap", "wb") as f:  # type: ignore[attr-defined]
        resim(spec, f)


def run_tasks(tasks: list[Task], jobs: int, progress: bool = True) -> Iterator[dict[str, object]]:
    """Rows of ``tasks`` in task order; ``jobs`` worker processes (1: in this process)."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="run", dynamic_ncols=True, leave=True)
    try:
        if jobs <= 1:
            for t in tasks:
                yield run_task(t)
                if bar:
                    bar.update()
            return
        with get_context("fork").Pool(jobs) as pool:
            for row in pool.imap(run_task, tasks, chunksize=1):
                if bar:
                    bar.update()
                yield row
    finally:
        if bar:
            bar.close()
