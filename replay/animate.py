"""``fleet replay plot LOG --animate OUT.gif``: the run as a GIF.

The frame count is bounded (``frames``, spread evenly over the run), so a long run costs no more
than a short one; each frame shows the map, every robot's body and trail, and the sim time.
The static scene (map, axes, legend) is rendered once and each frame only draws the moving
artists on a copy of it (blitting); Pillow (matplotlib's own dependency) writes the GIF. That
is about ten times faster than matplotlib's PillowWriter, which redraws the whole figure twice
per frame.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle as CirclePatch
from PIL import Image

from fleetmath import trig
from replay.plot import COLORS, RunData, _draw_map, extent, load_run, title
from schemas.errors import FleetError

MAX_FRAMES = 600


def frame_ticks(n_ticks: int, frames: int) -> list[int]:
    """Indices of the poses to draw: at most ``frames``, evenly spread, the first and the last included."""
    if n_ticks <= 0:
        return []
    k = max(1, min(frames, n_ticks))
    if k == 1:
        return [n_ticks - 1]
    return sorted({round(i * (n_ticks - 1) / (k - 1)) for i in range(k)})


class _Scene:
    """The figure, drawn once, and the moving artists of every robot."""

    def __init__(self, data: RunData, name: str, dpi: float) -> None:
        self.data, self.ids = data, sorted(data.tracks)
        x0, x1, y0, y1 = extent(data.world, data.tracks, 1.0)
        k = 10.0 / max(x1 - x0, y1 - y0)
        self.fig, self.ax = plt.subplots(figsize=(max(4.0, (x1 - x0) * k) + 0.6, max(1.5, (y1 - y0) * k) + 1.1),
                                         dpi=dpi, layout="constrained")
        ax = self.ax
        if data.world:
            _draw_map(ax, data.world)
        self.radius = data.world.robot_radius_m if data.world else 0.25
        roles = data.roles
        self.trails, self.bodies, self.heads = {}, {}, {}
        for i, rid in enumerate(self.ids):
            color = COLORS[i % len(COLORS)]
            (self.trails[rid],) = ax.plot([], [], color=color, lw=1.5, label=f"{rid} ({roles.get(rid, '?')})")
            self.bodies[rid] = ax.add_patch(CirclePatch((0.0, 0.0), self.radius, fill=False, ec=color, lw=1.5))
            (self.heads[rid],) = ax.plot([], [], color=color, lw=1.5)
        self.clock = ax.text(0.01, 0.98, "", transform=ax.transAxes, va="top", fontsize=10,
                             bbox={"fc": "white", "ec": "0.7", "alpha": 0.8})
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        self.fig.legend(loc="outside lower center", ncols=min(6, len(self.ids) + 2), fontsize=9)
        ax.set_title(title(data, name, 0).split(" (bodies")[0], fontsize=9)
        self.fig.canvas.draw()
        self.fig.set_layout_engine("none")  # lay out once, then never again
        self.moving = [*self.trails.values(), *self.bodies.values(), *self.heads.values(), self.clock]
        for art in self.moving:
            art.set_animated(True)  # left out of the background, drawn per frame on top of it
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        self.xs = {rid: [q.x_m for q in data.tracks[rid]] for rid in self.ids}
        self.ys = {rid: [q.y_m for q in data.tracks[rid]] for rid in self.ids}

    def frame(self, j: int) -> Image.Image:
        """The picture at pose index ``j``: trails up to it, bodies and headings at it, the sim time."""
        r = self.radius
        for rid in self.ids:
            p = self.data.tracks[rid][j]
            self.trails[rid].set_data(self.xs[rid][: j + 1], self.ys[rid][: j + 1])
            self.bodies[rid].center = (p.x_m, p.y_m)
            self.heads[rid].set_data([p.x_m, p.x_m + r * trig.cos(p.theta_rad)],
                                     [p.y_m, p.y_m + r * trig.sin(p.theta_rad)])
        self.clock.set_text(f"t = {self.data.tracks[self.ids[0]][j].t_ns / 1e9:.1f} s")
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        for art in self.moving:
            self.ax.draw_artist(art)
        rgba = Image.frombuffer("RGBA", canvas.get_width_height(), bytes(canvas.buffer_rgba()))
        return rgba.convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT)


def animate_run(log: Path, out: Path, frames: int = 120, fps: int = 10, dpi: float = 80) -> int:
    """Write a GIF of the run to ``out``; returns the number of frames.

    Args:
        log: a finished MCAP log.
        out: the GIF to write.
        frames: at most this many frames, spread evenly over the run.
        fps: frames per second.
        dpi: resolution [dots per inch] of a figure about 10 inches wide.

    Raises:
        FleetError: ``out`` is not a .gif, ``frames`` out of range, an unreadable log or an unwritable ``out``.
    """
    if out.suffix.lower() != ".gif":
        raise FleetError(f"{out}: --animate writes a GIF: name it NAME.gif")
    if not 1 <= frames <= MAX_FRAMES or fps < 1:
        raise FleetError(f"--frames must be 1..{MAX_FRAMES} and --fps >= 1, got {frames} and {fps}")
    data = load_run(log)
    if not data.tracks:
        raise FleetError(f"{log}: no robot poses to animate")
    scene = _Scene(data, data.meta.get("scenario_name", log.stem), dpi)
    try:
        n = min(len(data.tracks[r]) for r in scene.ids)
        images = [scene.frame(j) for j in frame_ticks(n, frames)]
    finally:
        plt.close(scene.fig)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        images[0].save(out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0,
                       optimize=True)
    except OSError as exc:
        raise FleetError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return len(images)
