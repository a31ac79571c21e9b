"""The only matplotlib user: draws a run's trajectories over its obstacles, paper style."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

from fleetmath import trig

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Rectangle

from replay.mcapio import read_log, read_metadata
from schemas.codec import decode_as
from schemas.messages import Pose, WorldMap

COLORS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def load_tracks(log: Path) -> tuple[WorldMap | None, dict[str, list[Pose]]]:
    """The log's map and every robot's poses in tick order."""
    world: WorldMap | None = None
    tracks: dict[str, list[Pose]] = {}
    for m in read_log(log):
        if m.topic.endswith("/world/map"):
            world = decode_as(m.data, WorldMap)
        elif m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            tracks.setdefault(p.robot_id, []).append(p)
    return world, tracks


def _draw_map(ax: plt.Axes, world: WorldMap) -> None:
    for c in world.circles:
        ax.add_patch(CirclePatch((c.x_m, c.y_m), c.r_m, color="0.35"))
    for b in world.boxes:
        ax.add_patch(Rectangle((b.x_min_m, b.y_min_m), b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m, color="0.35"))
    for s in world.segments:
        ax.plot([s.x1_m, s.x2_m], [s.y1_m, s.y2_m], color="0.2", lw=3, solid_capstyle="round")
    ax.plot(world.goal_x_m, world.goal_y_m, marker="*", ms=16, color="gold", mec="k", zorder=5, label="goal")


def _draw_robot(ax: plt.Axes, p: Pose, radius: float, color: str, alpha: float) -> None:
    ax.add_patch(CirclePatch((p.x_m, p.y_m), radius, fill=False, ec=color, alpha=alpha, lw=1))
    ax.plot([p.x_m, p.x_m + radius * trig.cos(p.theta_rad)], [p.y_m, p.y_m + radius * trig.sin(p.theta_rad)],
            color=color, alpha=alpha, lw=1)


def _extent(world: WorldMap | None, tracks: dict[str, list[Pose]], margin: float) -> tuple[float, float, float, float]:
    """Bounding box [m] of every path, obstacle, waypoint and the goal, plus ``margin``."""
    xs = [p.x_m for ps in tracks.values() for p in ps]
    ys = [p.y_m for ps in tracks.values() for p in ps]
    if world:
        xs += [world.goal_x_m, *(w.x_m for w in world.waypoints)]
        ys += [world.goal_y_m, *(w.y_m for w in world.waypoints)]
        for c in world.circles:
            xs += [c.x_m - c.r_m, c.x_m + c.r_m]
            ys += [c.y_m - c.r_m, c.y_m + c.r_m]
        for b in world.boxes:
            xs += [b.x_min_m, b.x_max_m]
            ys += [b.y_min_m, b.y_max_m]
        for g in world.segments:
            xs += [g.x1_m, g.x2_m]
            ys += [g.y1_m, g.y2_m]
    if not xs:
        return -1.0, 1.0, -1.0, 1.0
    return min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin


def _figsize(x0: float, x1: float, y0: float, y1: float) -> tuple[float, float]:
    """A figure that follows the scene's aspect ratio, about 10 inches on its long side."""
    w, h = max(x1 - x0, 1e-3), max(y1 - y0, 1e-3)
    k = 10.0 / max(w, h)
    return max(4.0, w * k) + 1.0, max(3.0, h * k) + 1.0


def _draw_links(ax: plt.Axes, tracks: dict[str, list[Pose]], leader: str, every_s: float) -> None:
    """Thin lines from the leader to every follower at the body-drawing times: the formation's shape."""
    lead = {p.tick: p for p in tracks.get(leader, [])}
    step = max(1, round(every_s * 10))
    for rid, poses in tracks.items():
        if rid == leader:
            continue
        for p in poses[::step]:
            q = lead.get(p.tick)
            if q is not None:
                ax.plot([q.x_m, p.x_m], [q.y_m, p.y_m], color="0.6", lw=0.6, ls=":", zorder=1)


def _leader_id(meta: dict[str, str], tracks: dict[str, list[Pose]]) -> str:
    """The leader's id from the log's resolved scenario (the first robot if it is not there)."""
    try:
        robots = json.loads(meta["parameters"])["robots"]
        return next(r["id"] for r in robots if r["role"] == "leader")
    except (KeyError, ValueError, StopIteration, TypeError):
        return min(tracks, default="")


def plot_run(log: Path, out: Path, every_s: float = 5.0) -> None:
    """Write a PNG of obstacles, paths, robot bodies every ``every_s`` seconds, start, waypoints, goal."""
    world, tracks = load_tracks(log)
    x0, x1, y0, y1 = _extent(world, tracks, 1.0)
    fig, ax = plt.subplots(figsize=_figsize(x0, x1, y0, y1), dpi=100)
    radius = world.robot_radius_m if world else 0.25
    if world:
        _draw_map(ax, world)
        for i, w in enumerate(world.waypoints, start=1):
            ax.plot(w.x_m, w.y_m, marker="D", ms=7, color="tab:cyan", mec="k", zorder=5,
                    label="waypoint" if i == 1 else None)
            ax.annotate(str(i), (w.x_m, w.y_m), textcoords="offset points", xytext=(6, 6), fontsize=8)
    meta = read_metadata(log).get("run", {})
    _draw_links(ax, tracks, _leader_id(meta, tracks), every_s)
    for i, (rid, poses) in enumerate(sorted(tracks.items())):
        color = COLORS[i % len(COLORS)]
        ax.plot([p.x_m for p in poses], [p.y_m for p in poses], color=color, lw=1.5, label=rid)
        last_t = -1e18
        for p in poses:
            if p.t_ns - last_t >= every_s * 1e9:
                _draw_robot(ax, p, radius, color, 0.5)
                last_t = p.t_ns
        _draw_robot(ax, poses[-1], radius, color, 1.0)
        ax.plot(poses[0].x_m, poses[0].y_m, "o", color=color, ms=4)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    dur = max((ps[-1].t_ns for ps in tracks.values()), default=0) / 1e9
    name = meta.get("scenario_name", log.stem)
    ax.set_title(f"{name}: {len(tracks)} robots, {dur:.1f} s (bodies every {every_s:.0f} s)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
