"""The only matplotlib user: draws a run's trajectories over its obstacles, paper style."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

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
    ax.plot([p.x_m, p.x_m + radius * math.cos(p.theta_rad)], [p.y_m, p.y_m + radius * math.sin(p.theta_rad)],
            color=color, alpha=alpha, lw=1)


def plot_run(log: Path, out: Path, every_s: float = 5.0) -> None:
    """Write a PNG of obstacles, paths, robot bodies every ``every_s`` seconds, start and goal."""
    world, tracks = load_tracks(log)
    fig, ax = plt.subplots(figsize=(9, 7), dpi=110)
    radius = world.robot_radius_m if world else 0.25
    if world:
        _draw_map(ax, world)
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
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    dur = max((ps[-1].t_ns for ps in tracks.values()), default=0) / 1e9
    name = read_metadata(log).get("run", {}).get("scenario_name", log.stem)
    ax.set_title(f"{name}: {len(tracks)} robots, {dur:.1f} s (bodies every {every_s:.0f} s)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
