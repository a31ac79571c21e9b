"""``fleet replay compare-sim``: a log's recorded commands through the response model, against its poses.

Per robot, from the recorded start pose (and the commands already in flight there), every recorded
command goes through the world's own functions, ``fleetmath.drive.execute`` (saturation,
quantisation, rate limits, instant reversal) after the delay FIFO of ``fleetmath.drive.delay_ticks``
and ``world.kinematics.unicycle_step`` (the exact arc), as ``world.sim.world_step`` applies them to
a robot that touches nothing. On a ``sim`` log recorded with the same limits the model's poses are
the log's, bit for bit (0 divergence); on a log of another robot (``fleet pioneer-sim``, MobileSim,
a real P3-DX) the divergence says where the model and the robot part ways. Optionally the model is
re-anchored on the log's pose and speeds every ``reanchor`` ticks, so the figures are those of a
prediction that far ahead.

Also here, for ``fleet calibrate`` and this command: reading a log's poses and commands per robot
(:func:`read_robot_logs`) and a ``[limits]`` file (:func:`load_limits`). Units: m, rad, s.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

import msgspec

from fleetmath.drive import STOP, VelocityCommand, delay_ticks, execute
from replay.mcapio import read_log
from replay.spec import RunSpec, load_spec
from schemas import keys
from schemas.codec import decode_as
from schemas.config import DriveLimits
from schemas.errors import FleetError
from schemas.messages import Command, Pose
from world.geometry import wrap_angle
from world.kinematics import unicycle_step

__all__ = ["PATH_TICKS", "Divergence", "RobotLog", "RobotReport", "compare", "load_limits", "path_ticks",
           "plot_compare", "read_robot_logs", "replay_robot"]

PATH_TICKS = {"sim": 0, "arcos": 1, "bridges": 1}
"""Whole ticks a world backend's path adds between a command and the pose that shows it, over the ``sim``
backend's, where the command for tick k enters the robot's delay FIFO in that tick's step. On the realtime
``arcos`` (and ``bridges``) world the command for tick k leaves for the robot at the end of tick k, when
the world has collected it, and the pose of a tick is the robot's last SIP before the tick: a robot that
acts n ticks after a command reaches it (``fleet pioneer-sim`` with ``delay_s`` = n ticks) shows it in
the world's pose n + 1 ticks later than the ``sim`` backend's would show it n ticks later
(docs/CALIBRATION.md, measured). The ``[limits]`` delay is the robot's, without the path."""


def path_ticks(meta: dict[str, str]) -> int:
    """The path ticks (:data:`PATH_TICKS`) of a log's run metadata (its ``backend``; a log without one: sim)."""
    return PATH_TICKS.get(meta.get("backend", "sim"), 0)


class RobotLog(NamedTuple):
    """One robot's recorded poses and commands, by tick."""

    robot_id: str
    poses: dict[int, Pose]
    cmds: dict[int, VelocityCommand]

    @property
    def ticks(self) -> list[int]:
        """The ticks with a pose, ascending."""
        return sorted(self.poses)


def read_robot_logs(log: str | Path, robots: Iterable[str] = ()) -> tuple[RunSpec, dict[str, RobotLog]]:
    """The log's run and, per robot (scenario order; ``robots``: only those), its poses and commands.

    Raises:
        FleetError: an unreadable log, a log without its run, or an unknown robot.
    """
    spec = load_spec(log)
    ids = [r.id for r in spec.scenario.robots]
    wanted = list(robots) or ids
    unknown = [r for r in wanted if r not in ids]
    if unknown:
        raise FleetError(f"{log}: no robot {', '.join(unknown)} in its run (robots: {', '.join(ids)})")
    ns = spec.ns
    out = {r: RobotLog(r, {}, {}) for r in wanted}
    topics = {keys.pose_key(ns, r): r for r in wanted} | {keys.cmd_key(ns, r): r for r in wanted}
    for m in read_log(log, topics=list(topics)):
        rid = topics[m.topic]
        if m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            out[rid].poses.setdefault(p.tick, p)
        else:
            c = decode_as(m.data, Command)
            out[rid].cmds[c.tick] = VelocityCommand(c.v_mps, c.w_radps)
    return spec, out


def load_limits(path: str | Path) -> DriveLimits:
    """The ``[limits]`` table of a TOML file (what ``fleet calibrate`` writes, or a scenario).

    Fields it leaves out take their defaults, as in a scenario.

    Raises:
        FleetError: an unreadable file, no ``[limits]`` table, or a bad field.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise FleetError(f"{path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise FleetError(f"{path}: not TOML: {exc}") from None
    table = data.get("limits")
    if not isinstance(table, dict):
        raise FleetError(f"{path}: no [limits] table")
    try:
        return msgspec.convert(table, DriveLimits)
    except msgspec.ValidationError as exc:
        raise FleetError(f"{path}: [limits]: {exc}") from None


class Divergence(NamedTuple):
    """Model against log after one tick: the poses at ``tick`` and their differences (log - model)."""

    tick: int
    model: tuple[float, float, float, float, float]
    """x [m], y [m], theta [rad], v [m/s], w [rad/s] of the model."""
    log: tuple[float, float, float, float, float]
    """The same of the log's pose."""
    position_m: float
    heading_rad: float
    speed_mps: float
    turn_radps: float
    stalled: bool


def _in_flight(rlog: RobotLog, t0: int, n: int) -> tuple[VelocityCommand, ...]:
    """The commands in flight at tick ``t0``: those recorded for the ``n`` ticks before it (else a stop)."""
    return tuple(rlog.cmds.get(t0 - n + i, STOP) for i in range(n))


def replay_robot(rlog: RobotLog, limits: DriveLimits, dt_s: float, reanchor_ticks: int = 0,
                 path: int = 0) -> list[Divergence]:
    """The model's motion under the log's commands from its first pose, tick by tick, against the log.

    Args:
        rlog: the robot's poses and commands.
        limits: the response model to replay with.
        dt_s: the tick [s].
        reanchor_ticks: every this many ticks (0: never) the model takes the log's pose and speeds.
        path: ticks the log's backend adds to the model's delay (:func:`path_ticks`).

    Returns:
        One :class:`Divergence` per tick that has a pose after it (the replay stops at a gap).
    """
    ticks = rlog.ticks
    if not ticks:
        return []
    t0 = ticks[0]
    p = rlog.poses[t0]
    x, y, th, v, w = p.x_m, p.y_m, p.theta_rad, p.v_mps, p.w_radps
    queue = _in_flight(rlog, t0, delay_ticks(limits, dt_s) + path)
    out: list[Divergence] = []
    k = t0
    while k + 1 in rlog.poses:
        if reanchor_ticks and k > t0 and (k - t0) % reanchor_ticks == 0:
            q = rlog.poses[k]
            x, y, th, v, w = q.x_m, q.y_m, q.theta_rad, q.v_mps, q.w_radps
        cmd = rlog.cmds.get(k, STOP)
        due = cmd
        if queue:
            due, queue = queue[0], (*queue[1:], cmd)
        v, w = execute(v, w, due[0], due[1], dt_s, limits)
        x, y, th = unicycle_step(x, y, th, v, w, dt_s)
        k += 1
        q = rlog.poses[k]
        out.append(Divergence(
            tick=k, model=(x, y, th, v, w), log=(q.x_m, q.y_m, q.theta_rad, q.v_mps, q.w_radps),
            position_m=math.hypot(q.x_m - x, q.y_m - y), heading_rad=wrap_angle(q.theta_rad - th),
            speed_mps=q.v_mps - v, turn_radps=q.w_radps - w, stalled=q.stalled))
    return out


class RobotReport(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's divergence summary [m, rad, m/s]."""

    robot_id: str
    ticks: int
    final_position_m: float
    max_position_m: float
    rms_position_m: float
    max_heading_rad: float
    max_speed_mps: float
    max_turn_radps: float
    first_over_tick: int
    """The first tick whose position divergence is over the threshold (-1: none)."""
    stalled_ticks: int
    """Ticks the log's robot was stalled (the model does not collide: expect divergence there)."""


def _rms(values: list[float]) -> float:
    return math.sqrt(math.fsum(e * e for e in values) / len(values)) if values else 0.0


def summarise(robot_id: str, rows: list[Divergence], threshold_m: float) -> RobotReport:
    """The summary of one robot's per-tick divergences."""
    pos = [r.position_m for r in rows]
    over = next((r.tick for r in rows if r.position_m > threshold_m), -1)
    return RobotReport(
        robot_id=robot_id, ticks=len(rows), final_position_m=pos[-1] if pos else 0.0,
        max_position_m=max(pos, default=0.0), rms_position_m=_rms(pos),
        max_heading_rad=max((abs(r.heading_rad) for r in rows), default=0.0),
        max_speed_mps=max((abs(r.speed_mps) for r in rows), default=0.0),
        max_turn_radps=max((abs(r.turn_radps) for r in rows), default=0.0),
        first_over_tick=over, stalled_ticks=sum(1 for r in rows if r.stalled))


class Comparison(NamedTuple):
    """What compare-sim found: the limits used, per robot the rows and the summary."""

    limits: DriveLimits
    dt_s: float
    rows: dict[str, list[Divergence]]
    reports: dict[str, RobotReport]
    path: int = 0
    """Ticks the log's backend added to the model's delay (:func:`path_ticks`)."""


def compare(log: str | Path, limits: DriveLimits | None = None, reanchor_s: float = 0.0, threshold_m: float = 0.05,
            robots: Iterable[str] = ()) -> Comparison:
    """Replay every robot of ``log`` through the model (``limits``; default: the log's own ``[limits]``),
    with the delay its backend's path adds (:func:`path_ticks`).

    Raises:
        FleetError: an unreadable log or an unknown robot.
    """
    spec, logs = read_robot_logs(log, robots)
    dt = spec.scenario.dt_s
    lim = limits if limits is not None else spec.scenario.limits
    every = max(0, round(reanchor_s / dt)) if reanchor_s > 0 else 0
    path = path_ticks(spec.meta)
    rows = {rid: replay_robot(rl, lim, dt, every, path) for rid, rl in logs.items()}
    return Comparison(lim, dt, rows, {rid: summarise(rid, r, threshold_m) for rid, r in rows.items()}, path)


def report_lines(cmp: Comparison, per_tick: bool = False) -> list[str]:
    """The comparison as text: per robot its summary (and with ``per_tick`` every tick's row)."""
    out = []
    for rid, rep in cmp.reports.items():
        if per_tick:
            out.append(f"{rid}: tick  t_s  dpos_m  dheading_deg  dv_mps  dw_degps")
            out += [f"{rid}: {r.tick} {r.tick * cmp.dt_s:.1f} {r.position_m:.4f} {math.degrees(r.heading_rad):.3f} "
                    f"{r.speed_mps:.4f} {math.degrees(r.turn_radps):.3f}{' stalled' if r.stalled else ''}"
                    for r in cmp.rows[rid]]
        over = f"over the threshold from t = {rep.first_over_tick * cmp.dt_s:.1f} s" if rep.first_over_tick >= 0 \
            else "never over the threshold"
        out.append(f"{rid}: {rep.ticks} ticks, position divergence final {rep.final_position_m:.4f} m, max "
                   f"{rep.max_position_m:.4f} m, RMS {rep.rms_position_m:.4f} m; heading max "
                   f"{math.degrees(rep.max_heading_rad):.2f} deg; speed max {rep.max_speed_mps:.4f} m/s, turn rate "
                   f"max {math.degrees(rep.max_turn_radps):.2f} deg/s; {over}"
                   + (f"; stalled {rep.stalled_ticks} ticks in the log" if rep.stalled_ticks else ""))
    return out


def plot_compare(cmp: Comparison, out: Path, title: str = "") -> Path:
    """Both trajectories per robot (log solid, model dashed) and the position divergence over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5))
    for i, (rid, rows) in enumerate(cmp.rows.items()):
        color = f"C{i % 10}"
        ax.plot([r.log[0] for r in rows], [r.log[1] for r in rows], "-", color=color, label=f"{rid} log")
        ax.plot([r.model[0] for r in rows], [r.model[1] for r in rows], "--", color=color, label=f"{rid} model")
        bx.plot([r.tick * cmp.dt_s for r in rows], [r.position_m for r in rows], color=color, label=rid)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize="small")
    ax.set_title(title or "trajectories: log (solid) and model (dashed)")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("position divergence [m]")
    bx.legend(fontsize="small")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def cmd_compare_sim(a: argparse.Namespace) -> int:
    """Replay the log's commands through the model; exit 3 when a robot's final or maximum position
    divergence is over the threshold."""
    from schemas.errors import EXIT_FAILED

    if a.threshold <= 0 or a.reanchor < 0:
        raise FleetError("--threshold must be > 0 and --reanchor >= 0")
    limits = load_limits(a.limits) if a.limits else None
    cmp = compare(a.log, limits, a.reanchor, a.threshold, a.robot)
    source = a.limits or "the log's own [limits]"
    anchor = f", re-anchored every {a.reanchor} s" if a.reanchor else ""
    path = f", + {cmp.path} tick of delay on the log's backend's path" if cmp.path else ""
    print(f"compare-sim: {a.log} against the model of {source}{anchor}{path} (threshold {a.threshold} m)")
    print("\n".join(report_lines(cmp, a.per_tick)))
    if not a.no_plot:
        out = Path(a.plot) if a.plot else Path(a.log).with_suffix(".compare.png")
        print(f"wrote {plot_compare(cmp, out, f'{Path(a.log).name}: log (solid) vs model (dashed)')}")
    over = [rid for rid, rep in cmp.reports.items() if rep.max_position_m > a.threshold]
    if over:
        print(f"compare-sim: DIVERGED: {', '.join(over)} over {a.threshold} m")
        return EXIT_FAILED
    print(f"compare-sim: every robot within {a.threshold} m of the model")
    return 0


def add_compare_sim_parser(rsub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """``fleet replay compare-sim LOG [--limits FILE] [--reanchor S] [--threshold M]``."""
    c = rsub.add_parser("compare-sim", help="replay a log's recorded commands through the response model from its "
                        "start poses and report where model and log diverge (exit 3 over --threshold)")
    c.add_argument("log", help="MCAP log")
    c.add_argument("--limits", default="", metavar="FILE",
                   help="the model: a [limits] TOML (fleet calibrate -o) (default: the log's own [limits])")
    c.add_argument("--reanchor", type=float, default=0.0, metavar="S",
                   help="put the model back on the log's pose and speeds every S seconds (default 0: never)")
    c.add_argument("--threshold", type=float, default=0.05, metavar="M",
                   help="position divergence [m] over which the command exits 3 (default: %(default)s)")
    c.add_argument("--robot", action="append", default=[], metavar="ID", help="only this robot (repeatable)")
    c.add_argument("--per-tick", action="store_true", help="print every tick's divergence too")
    c.add_argument("--plot", default="", metavar="FILE",
                   help="trajectories and divergence figure (default: LOG with .compare.png)")
    c.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    c.set_defaults(func=cmd_compare_sim)
