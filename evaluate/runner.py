"""Run a suite's worlds under each variant, in process, in parallel workers: one row per run.

Each run is ``engine.lockstep.run_in_process`` on the generated scenario (or a scenario file's,
``evaluate.paths``) with the variant's overrides and the time limit; a tick observer collects what
the summary lacks (the leader's path length and its behaviour episodes, the followers' behaviours at
the end, when every squad's leader first reached its goal). A failed run leaves its scenario file
and its MCAP (``replay.resim``: the same lockstep run, recorded) under ``failures/``.

Success rules (``fleet eval --success``): ``goal+formation`` (the default, what the built-in suites
count): the goal reached and settled (every follower in its slot, ``settle_s``) with 0 contacts, the
run summary's ``success``; ``goal``: every squad's leader reached its goal (within
``leader.goal_tolerance_m``, after its waypoints) at some tick, with 0 contacts in the whole run.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from multiprocessing import get_context
from pathlib import Path

import msgspec

from engine.lockstep import run_in_process
from evaluate import passability
from evaluate.suites import world_of
from replay.spec import apply_sets, to_toml
from schemas.config import Scenario, decode_scenario
from schemas.errors import FleetError
from schemas.messages import AgentState
from world.geometry import near_shapes, shape_clearance
from world.run import WorldRun

FAR_M = 2.0
"""A follower ending farther than this from its slot is reported with its last behaviour."""
RULES = ("goal+formation", "goal")
"""Success rules: the first is the default."""
NAN = math.nan


class Task(msgspec.Struct, frozen=True):
    suite: str
    seed: int
    index: int
    variant: str
    sets: tuple[str, ...]
    out: str
    artifacts: bool = True
    success: str = RULES[0]
    """The success rule (RULES)."""
    time_limit_s: float = 0.0
    """Overrides each world's duration_s when > 0."""
    file: str = ""
    """A scenario file's world (``evaluate.paths``): the file, "" for a suite's generated world."""
    world_id: str = ""
    """Its world id (the name relative to the PATH's base)."""
    text: str = ""
    """Its text, as the main process read it."""


class _Observer:
    """Per-tick bookkeeping of one run (ground truth from the WorldRun, behaviours from the agents)."""

    def __init__(self) -> None:
        self.path_m = 0.0
        self.last: tuple[float, float] | None = None
        self.prev: dict[str, str] = {}
        self.episodes: dict[str, int] = {}
        self.behaviour: dict[str, str] = {}
        self.arrived_s = math.nan
        self.reached: set[int] = set()
        self.reached_s = math.nan
        self.ticks = 0
        self.role: dict[str, str] = {}
        self.in_contact: tuple[bool, ...] = ()
        self.contacts: list[str] = []
        """Every contact episode as it began: time, robot, its behaviour then, what it touched."""

    def __call__(self, run: WorldRun, reports: dict[str, AgentState]) -> None:
        self.ticks += 1
        x, y, _ = run._pose_of(run.leader_id)
        if self.last is not None:
            self.path_m += math.hypot(x - self.last[0], y - self.last[1])
        self.last = (x, y)
        if math.isnan(self.arrived_s) and math.hypot(x - run.scn.goal.x_m, y - run.scn.goal.y_m) <= \
                run.scn.leader.goal_tolerance_m:
            self.arrived_s = run.tick * run.scn.dt_s
        if math.isnan(self.reached_s):
            self._reach(run)
        # the contact now was driven by the commands of the tick before: the behaviours then (this tick's
        # reports may already be the reaction to it, a stall recovery)
        drove = dict(self.behaviour)
        for rid, st in reports.items():
            b = st.behaviour
            if b != self.prev.get(rid):
                key = f"{st.role}:{b}"
                self.episodes[key] = self.episodes.get(key, 0) + 1
            self.prev[rid] = b
            self.behaviour[rid] = b
            self.role[rid] = st.role
        now = run.state.in_contact
        for i, (was, is_) in enumerate(zip(self.in_contact or (False,) * len(now), now, strict=True)):
            if is_ and not was:  # a contact episode begins (the world counts these as collisions)
                self.contacts.append(self._contact(run, i, drove))
        self.in_contact = now

    def _contact(self, run: WorldRun, i: int, drove: dict[str, str]) -> str:
        """``12.3s r1 (follower:keep) post (4.00, 1.50) 0.002 m`` for robot ``i``'s contact now (``drove``: the
        behaviours whose commands moved the robots into this tick's state)."""
        r, radius = run.state.robots[i], run.scn.robot_radius_m
        best = (math.inf, "nothing within 5 cm")
        for sh in near_shapes(r.x_m, r.y_m, radius + 0.05, run.obstacles):
            d = shape_clearance(sh, r.x_m, r.y_m) - radius
            kind = ("post", "box", "wall")[sh[0]]
            where = f"({sh[5]:.2f}, {sh[6]:.2f})" if sh[0] == 0 else \
                f"({0.5 * (sh[1] + sh[3]):.2f}, {0.5 * (sh[2] + sh[4]):.2f})"
            if d < best[0]:
                best = (d, f"{kind} {where}")
        for o in run.state.robots:
            d = math.hypot(o.x_m - r.x_m, o.y_m - r.y_m) - 2.0 * radius
            if o.id != r.id and d < best[0]:
                best = (d, f"robot {o.id}")
        doing = f"{self.role.get(r.id, '?')}:{drove.get(r.id, self.behaviour.get(r.id, '?'))}"
        gap = f" {best[0]:.3f} m" if math.isfinite(best[0]) else ""
        return f"{run.tick * run.scn.dt_s:.1f}s {r.id} ({doing}) {best[1]}{gap}"

    def _reach(self, run: WorldRun) -> None:
        """Which squads' leaders are at their goal (waypoints passed) now; the time all first were."""
        tol = run.scn.leader.goal_tolerance_m
        for i, sq in enumerate(run.squads):
            m = sq.metrics
            if sq.waypoints_passed == len(sq.spec.waypoints) and 0.0 <= m.goal_distance_m <= tol:
                self.reached.add(i)
        if len(self.reached) == len(run.squads):
            self.reached_s = round(run.tick * run.scn.dt_s, 6)


def _limited(scn: Scenario, task: Task) -> Scenario:
    """``scn`` with the task's time limit as its duration (when one is set)."""
    return msgspec.structs.replace(scn, duration_s=task.time_limit_s) if task.time_limit_s > 0 else scn


def _success(task: Task, s: dict[str, object], obs: _Observer) -> tuple[bool, float]:
    """(success under the task's rule, time to goal [s] or NaN)."""
    if task.success == "goal":
        return not math.isnan(obs.reached_s) and s["collisions"] == 0, obs.reached_s
    return bool(s["success"]) and s["collisions"] == 0, round(float(s["sim_s"]), 2) if s["success"] else math.nan


def _measure(task: Task, scn: Scenario) -> tuple[dict[str, object], bool]:
    """Run ``scn``: the metrics every row has, and whether the run succeeded."""
    t0 = time.perf_counter()
    obs = _Observer()
    res = run_in_process(scn, on_tick=obs)
    wall = time.perf_counter() - t0
    s = res.summary
    big = bool(task.file) and passability.work(scn, 0.1) > passability.MAX_WORK  # a large imported map
    ref = {"bottleneck_m": math.nan, "shortest_m": math.nan} if big else passability.check(scn, cell_m=0.1)
    slot_errs = dict(s["final_slot_errors_m"])  # type: ignore[call-overload]
    far = {rid: e for rid, e in slot_errs.items() if e > FAR_M}
    ok, time_to_goal = _success(task, s, obs)
    row: dict[str, object] = {
        "robots": len(scn.robots), "name": scn.name, "passage_m": ref["bottleneck_m"],
        "success": ok, "goal_settled": bool(s["success"]), "leader_arrived": not math.isnan(obs.arrived_s),
        "end_reason": s["end_reason"], "collisions": s["collisions"],
        "time_to_goal_s": time_to_goal,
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
        "contacts": "; ".join(obs.contacts),
        "far_followers": ";".join(f"{rid}:{e:.2f}m:{obs.behaviour.get(rid, '?')}" for rid, e in sorted(far.items())),
        "wall_s": round(wall, 3),
        "sim_s": s["sim_s"],
        **_truth_columns(s, scn),
    }
    return row, ok


def _truth_columns(s: dict[str, object], scn: Scenario) -> dict[str, object]:
    """The run in truth (summary.json's ``truth`` block); the believed figures when odometry is perfect."""
    t = s.get("truth")
    if not isinstance(t, dict):
        t = {"goal_distance_m": s["goal_distance_m"], "formation_rms_m": s["formation_rms_m"],
             "formation_rms_run_m": s["formation_rms_run_m"], "min_clearance_m": s["min_clearance_m"],
             "odometry_error_max_m": {},
             "goal_reached": 0.0 <= float(s["goal_distance_m"]) <= scn.leader.goal_tolerance_m}  # type: ignore[arg-type]
    worst = dict(t["odometry_error_max_m"])  # type: ignore[call-overload]
    return {"goal_reached": 0.0 <= float(s["goal_distance_m"]) <= scn.leader.goal_tolerance_m,  # type: ignore[arg-type]
            "goal_reached_true": bool(t["goal_reached"]), "true_goal_distance_m": t["goal_distance_m"],
            "true_formation_rms_m": t["formation_rms_m"], "true_formation_rms_run_m": t["formation_rms_run_m"],
            "true_min_clearance_m": t["min_clearance_m"], "odometry_error_max_m": max(worst.values(), default=0.0)}


def run_task(task: Task) -> dict[str, object]:
    """One run: the generated world (or the scenario file), the variant applied, the metrics row."""
    if task.file:
        return _run_file(task)
    w = world_of(task.suite, task.seed, task.index)
    scn = _limited(apply_sets(w.scenario, task.sets), task)
    m, ok = _measure(task, scn)
    del m["sim_s"]  # the suites' results.csv keeps its columns
    row: dict[str, object] = {"suite": task.suite, "variant": task.variant, "seed": task.seed, "world": task.index,
                              "kind": w.kind, "carved_m": w.passage_m, "density_ppm2": w.density_ppm2, **m}
    if not ok and task.artifacts:
        _artifacts(task, scn, Path(task.out) / "failures" / task.variant / f"{scn.name}.toml",
                   f"suite {task.suite}, variant {task.variant}, world {task.index}")
    return row


FILE_COLUMNS = ("sim_s", "file", "error")
"""Columns a scenario file's row adds to results.csv (a suite-only evaluation does not have them)."""


def error_row(suite: str, world: str, variant: str, file: str, error: str) -> dict[str, object]:
    """The row of a world that did not run: a file that does not load (variant ""), or a run that could not."""
    row: dict[str, object] = dict.fromkeys(
        ("passage_m", "carved_m", "density_ppm2", "time_to_goal_s", "leader_arrival_s", "goal_distance_m",
         "path_ratio", "formation_rms_m", "formation_rms_run_m", "min_clearance_m", "stall_recoveries",
         "escape_episodes", "trail_episodes", "turn_saturation", "max_final_slot_error_m", "sim_s",
         "true_goal_distance_m", "true_formation_rms_m", "true_formation_rms_run_m", "true_min_clearance_m",
         "odometry_error_max_m"), NAN)
    row.update(suite=suite, variant=variant, seed="", world=world, kind="file", robots=0, name="", success=False,
               goal_settled=False, leader_arrived=False, goal_reached=False, goal_reached_true=False,
               end_reason="error", collisions=0, far_followers="", contacts="",
               wall_s=0.0, file=file, error=error)
    return row


def _run_file(task: Task) -> dict[str, object]:
    """A scenario file's run; a variant it does not take, or a run that fails, is a row with its error."""
    try:
        base = decode_scenario(task.text, task.file)
        scn = _limited(apply_sets(base, task.sets), task)
        m, ok = _measure(task, scn)
    except FleetError as exc:
        return error_row(task.suite, task.world_id, task.variant, task.file, f"variant {task.variant}: {exc}")
    except Exception as exc:  # a user's world must not stop the other runs; the row says what happened
        return error_row(task.suite, task.world_id, task.variant, task.file, f"run failed: {type(exc).__name__}: "
                         f"{exc}")
    row: dict[str, object] = {"suite": task.suite, "variant": task.variant, "seed": scn.seed,
                              "world": task.world_id, "kind": "file", "carved_m": NAN, "density_ppm2": NAN, **m,
                              "file": task.file, "error": ""}
    if not ok and task.artifacts:
        _artifacts(task, scn, Path(task.out) / "failures" / task.variant / slug(task.suite) / task.world_id,
                   f"{task.file}, variant {task.variant}")
    return row


def slug(text: str) -> str:
    """A PATH argument as one directory name (``worlds/*.toml`` -> ``worlds_toml``)."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "path"


def _artifacts(task: Task, scn: Scenario, toml: Path, what: str) -> None:
    from replay.resim import resim
    from replay.spec import spec_from_scenario

    toml = toml.with_suffix(".toml")
    toml.parent.mkdir(parents=True, exist_ok=True)
    toml.write_text(f"# fleet eval failure: {what}\n" + to_toml(msgspec.json.decode(msgspec.json.encode(scn))))
    spec = spec_from_scenario(toml)
    with open(toml.with_suffix(".mcap"), "wb") as f:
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
