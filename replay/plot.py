"""The run figure: a run's trajectories over its obstacles, paper style (PNG, SVG or PDF).

Legend entries name each robot's role; body snapshots carry their time; formation switches,
faults, stall recoveries and the goal are marked where they happened. A scene much longer than
wide (or wider than long) is cut into stacked panels so the figure keeps a readable aspect.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

from fleetmath import trig

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Rectangle

from replay.mcapio import read_log, read_metadata
from schemas.codec import decode_as
from schemas.errors import FleetError
from schemas.messages import AgentState, Event, Pose, TruePose, WorldMap

COLORS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
FORMATS = (".png", ".svg", ".pdf")
MAX_ASPECT = 3.0
"""A scene longer than this many times its width is drawn in several panels."""
QUIET = ("start", "end", "formation")


@dataclass
class RunData:
    """What the figure needs from a log: map, poses, roles, events and when each robot began a stall recovery."""

    world: WorldMap | None = None
    tracks: dict[str, list[Pose]] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    recoveries: list[tuple[str, int]] = field(default_factory=list)
    """(robot id, tick) of every entry into the stall-recover behaviour."""
    truth: dict[str, list[TruePose]] = field(default_factory=dict)
    """Each robot's true poses, when its odometry erred (``tracks`` are then what it believed)."""

    @property
    def roles(self) -> dict[str, str]:
        """Robot id -> leader or follower, from the log's resolved scenario (the first robot leads otherwise)."""
        try:
            return {r["id"]: r["role"] for r in json.loads(self.meta["parameters"])["robots"]}
        except (KeyError, ValueError, TypeError):
            first = min(self.tracks, default="")
            return {rid: "leader" if rid == first else "follower" for rid in self.tracks}

    @property
    def leader(self) -> str:
        """The leader's id (of the first squad)."""
        return next((rid for rid, role in self.roles.items() if role == "leader"), min(self.tracks, default=""))

    @property
    def squads(self) -> list[dict]:
        """The ``[[squads]]`` of the log's resolved scenario (id, leader, followers, goal; empty: one formation)."""
        try:
            out = json.loads(self.meta["parameters"]).get("squads", [])
        except (KeyError, ValueError, TypeError, AttributeError):
            return []
        return out if isinstance(out, list) else []

    def leaders(self) -> dict[str, list[str]]:
        """Each (starting) leader -> its followers: one squad of every robot without [[squads]]."""
        if self.squads:
            return {sq["leader"]: list(sq.get("followers", [])) for sq in self.squads}
        return {self.leader: [rid for rid in self.tracks if rid != self.leader]}

    def pose_at(self, rid: str, tick: int) -> Pose | None:
        """Robot ``rid``'s pose at ``tick`` (the last one before it if that tick is missing)."""
        poses = self.tracks.get(rid) or []
        best = None
        for p in poses:
            if p.tick > tick:
                break
            best = p
        return best or (poses[0] if poses else None)

    def outcome(self) -> dict[str, object] | None:
        """The summary of the world's end event, if the log has one."""
        end = next((e for e in reversed(self.events) if e.kind == "end"), None)
        if end is None:
            return None
        try:
            out = json.loads(end.detail or "{}")
        except ValueError:
            return {}
        return out if isinstance(out, dict) else {}


def load_run(log: Path) -> RunData:
    """Read a log's map, poses, events and behaviours (sonar and derived channels are skipped)."""
    from replay.mcapio import read_summary

    summary = read_summary(log)
    topics = [ch.topic for ch in summary.channels.values()
              if ch.topic.endswith(("/world/map", "/pose", "/event", "/state"))
              or (ch.topic.endswith("/truth") and not ch.topic.startswith("/viz/"))]
    data = RunData(meta=read_metadata(log).get("run", {}))
    recovering: dict[str, bool] = {}
    for m in read_log(log, topics, summary):
        if m.topic.endswith("/pose"):
            p = decode_as(m.data, Pose)
            data.tracks.setdefault(p.robot_id, []).append(p)
        elif m.topic.endswith("/state"):
            s = decode_as(m.data, AgentState)
            now = s.behaviour == "stall-recover"
            if now and not recovering.get(s.robot_id):
                data.recoveries.append((s.robot_id, s.tick))
            recovering[s.robot_id] = now
        elif m.topic.endswith("/event"):
            data.events.append(decode_as(m.data, Event))
        elif m.topic.endswith("/truth"):
            t = decode_as(m.data, TruePose)
            data.truth.setdefault(t.robot_id, []).append(t)
        else:
            data.world = decode_as(m.data, WorldMap)
    return data


def load_tracks(log: Path) -> tuple[WorldMap | None, dict[str, list[Pose]]]:
    """The log's map and every robot's poses in tick order."""
    data = load_run(log)
    return data.world, data.tracks


def _draw_squad_goals(ax: plt.Axes, squads: list[dict]) -> None:
    for k, sq in enumerate(squads):
        g = sq.get("goal", {})
        color = COLORS[k % len(COLORS)]
        ax.plot(g.get("x_m", 0.0), g.get("y_m", 0.0), marker="*", ms=16, color="gold", mec=color, mew=1.5, zorder=5)
        ax.annotate(f"goal {sq.get('id', '')}", (g.get("x_m", 0.0), g.get("y_m", 0.0)), textcoords="offset points",
                    xytext=(8, -12), fontsize=8, color=color)
        for i, w in enumerate(sq.get("waypoints", []), start=1):
            ax.plot(w["x_m"], w["y_m"], marker="D", ms=7, color="tab:cyan", mec=color, zorder=5)
            ax.annotate(f"{sq.get('id', '')}{i}", (w["x_m"], w["y_m"]), textcoords="offset points", xytext=(6, 6),
                        fontsize=8)


def _draw_map(ax: plt.Axes, world: WorldMap, squads: list[dict] | None = None) -> None:
    for c in world.circles:
        ax.add_patch(CirclePatch((c.x_m, c.y_m), c.r_m, color="0.35"))
    for b in world.boxes:
        ax.add_patch(Rectangle((b.x_min_m, b.y_min_m), b.x_max_m - b.x_min_m, b.y_max_m - b.y_min_m, color="0.35"))
    for s in world.segments:
        ax.plot([s.x1_m, s.x2_m], [s.y1_m, s.y2_m], color="0.2", lw=3, solid_capstyle="round")
    ax.plot(world.goal_x_m, world.goal_y_m, marker="*", ms=16, color="gold", mec="k", zorder=5, label="goal")
    if squads:  # each squad's goal and waypoints, named by the squad
        _draw_squad_goals(ax, squads)
        return
    for i, w in enumerate(world.waypoints, start=1):
        ax.plot(w.x_m, w.y_m, marker="D", ms=7, color="tab:cyan", mec="k", zorder=5,
                label="waypoint" if i == 1 else None)
        ax.annotate(str(i), (w.x_m, w.y_m), textcoords="offset points", xytext=(6, 6), fontsize=8)


def draw_robot(ax: plt.Axes, p: Pose, radius: float, color: str, alpha: float) -> None:
    """A robot body: its circle and a heading tick from the centre."""
    ax.add_patch(CirclePatch((p.x_m, p.y_m), radius, fill=False, ec=color, alpha=alpha, lw=1))
    ax.plot([p.x_m, p.x_m + radius * trig.cos(p.theta_rad)], [p.y_m, p.y_m + radius * trig.sin(p.theta_rad)],
            color=color, alpha=alpha, lw=1)


def extent(world: WorldMap | None, tracks: dict[str, list[Pose]], margin: float) -> tuple[float, float, float, float]:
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


def panel_windows(box: tuple[float, float, float, float]) -> list[tuple[float, float, float, float]]:
    """The scene cut into panels of aspect at most about MAX_ASPECT along its long side (one panel if it fits).

    Neighbouring panels overlap by 5 % so a path crossing a cut shows on both sides.
    """
    x0, x1, y0, y1 = box
    w, h = max(x1 - x0, 1e-3), max(y1 - y0, 1e-3)
    long, short = max(w, h), min(w, h)
    k = math.ceil(long / short / MAX_ASPECT) if long / short > MAX_ASPECT else 1
    k = min(k, 4)
    piece, overlap = long / k, 0.05 * long / k
    cuts = [(max(0.0, i * piece - overlap), min(long, (i + 1) * piece + overlap)) for i in range(k)]
    if w >= h:
        return [(x0 + a, x0 + b, y0, y1) for a, b in cuts]
    return [(x0, x1, y0 + a, y0 + b) for a, b in cuts]


def _draw_links(ax: plt.Axes, data: RunData, every_s: float) -> None:
    """Thin lines from each leader to its followers at the body-drawing times: the formation's shape."""
    for leader, followers in data.leaders().items():
        lead = {p.tick: p for p in data.tracks.get(leader, [])}
        last: dict[str, float] = {}
        for rid in followers:
            for p in data.tracks.get(rid, []):
                if p.t_ns - last.get(rid, -1e18) >= every_s * 1e9 and (q := lead.get(p.tick)) is not None:
                    ax.plot([q.x_m, p.x_m], [q.y_m, p.y_m], color="0.6", lw=0.6, ls=":", zorder=1)
                    last[rid] = p.t_ns


def _draw_tracks(ax: plt.Axes, data: RunData, every_s: float, radius: float) -> None:
    roles = data.roles
    squad_of = {r: (k, sq.get("id", "")) for k, sq in enumerate(data.squads)
                for r in (sq.get("leader"), *sq.get("followers", []))}
    leaders = set(data.leaders())
    for i, (rid, poses) in enumerate(sorted(data.tracks.items())):
        lead = rid in leaders
        if squad_of:  # a world of squads: a squad's robots share its colour, its leader's line is the thick one
            k, sid = squad_of.get(rid, (i, "?"))
            color, label = COLORS[k % len(COLORS)], f"{rid} ({roles.get(rid, '?')}, squad {sid})"
        else:
            color, label = COLORS[i % len(COLORS)], f"{rid} ({roles.get(rid, '?')})"
        ax.plot([p.x_m for p in poses], [p.y_m for p in poses], color=color, lw=2.0 if lead else 1.4,
                ls="-" if lead or not squad_of else "--", label=label)
        last_t = -1e18
        for p in poses:
            if p.t_ns - last_t >= every_s * 1e9:
                draw_robot(ax, p, radius, color, 0.5)
                last_t = p.t_ns
                if lead:
                    ax.annotate(f"t={p.t_ns / 1e9:.0f} s", (p.x_m, p.y_m), textcoords="offset points",
                                xytext=(0, 11), ha="center", fontsize=8, color="0.1", zorder=6,
                                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75})
        draw_robot(ax, poses[-1], radius, color, 1.0)
        ax.plot(poses[0].x_m, poses[0].y_m, "o", color=color, ms=4)
        if true := data.truth.get(rid):  # where it truly went: dotted, its true end a ghost
            ax.plot([p.x_m for p in true], [p.y_m for p in true], color=color, lw=1.0, ls=":")
            ax.add_patch(CirclePatch((true[-1].x_m, true[-1].y_m), radius, fc="none", ec=color, lw=1.2, ls=":",
                                     zorder=5))


def _draw_marks(ax: plt.Axes, data: RunData) -> None:
    """Formation switches, faults and stall recoveries where they happened, the end at the leader's last pose."""
    squad_leader = {sq.get("id", ""): sq.get("leader", "") for sq in data.squads}
    for ev in data.events:
        rid = ev.robot_id or squad_leader.get(ev.detail.split(": ", 1)[0], "") or data.leader  # "A: line": A's leader
        p = data.pose_at(rid, ev.tick)
        if p is None:
            continue
        if ev.kind == "formation":
            ax.plot(p.x_m, p.y_m, "s", ms=9, mfc="none", mec="tab:purple", mew=2, zorder=7)
            ax.annotate(f"{ev.detail}, t={ev.t_ns / 1e9:.0f} s", (p.x_m, p.y_m), textcoords="offset points",
                        xytext=(0, -16), ha="center", fontsize=8, color="tab:purple", zorder=7)
        elif ev.kind not in QUIET:
            ax.plot(p.x_m, p.y_m, "X", ms=9, color="crimson", mec="k", mew=0.5, zorder=7)
            ax.annotate(ev.kind, (p.x_m, p.y_m), textcoords="offset points", xytext=(6, -10), fontsize=7,
                        color="crimson", zorder=7)
    for rid, tick in data.recoveries:
        p = data.pose_at(rid, tick)
        if p is not None:
            ax.plot(p.x_m, p.y_m, "v", ms=8, color="tab:orange", mec="k", mew=0.5, zorder=7)


def _legend_handles(data: RunData, ax: plt.Axes) -> tuple[list, list[str]]:
    handles, labels = ax.get_legend_handles_labels()
    extra = [("formation switch", Line2D([], [], ls="", marker="s", mfc="none", mec="tab:purple", mew=2)),
             ("fault event", Line2D([], [], ls="", marker="X", color="crimson", mec="k")),
             ("stall recovery", Line2D([], [], ls="", marker="v", color="tab:orange", mec="k"))]
    if data.truth:
        extra.insert(0, ("true path (odometry errs;\nsolid: believed)", Line2D([], [], ls=":", color="0.3")))
    present = {"true path (odometry errs;\nsolid: believed)": bool(data.truth),
               "formation switch": any(e.kind == "formation" for e in data.events),
               "fault event": any(e.kind not in QUIET for e in data.events), "stall recovery": bool(data.recoveries)}
    for label, h in extra:
        if present[label]:
            handles.append(h)
            labels.append(label)
    return handles, labels


def title(data: RunData, name: str, every_s: float) -> str:
    """Scenario, robots, duration and outcome in one line."""
    dur = max((ps[-1].t_ns for ps in data.tracks.values()), default=0) / 1e9
    out = data.outcome()
    if out is None:
        verdict = "no end event"
    else:
        verdict = "goal reached" if out.get("success") else f"goal not reached ({out.get('end_reason', '?')})"
        verdict += f", collisions {out.get('collisions', '?')}"
    return f"{name}: {len(data.tracks)} robots, {dur:.1f} s, {verdict} (bodies every {every_s:g} s)"


def _figure(windows: list[tuple[float, float, float, float]]) -> tuple[plt.Figure, list[plt.Axes]]:
    """One axes per window, stacked along the short side; about 10 inches on the long side of each panel."""
    x0, x1, y0, y1 = windows[0]
    w, h = max(x1 - x0, 1e-3), max(y1 - y0, 1e-3)
    k = 10.0 / max(w, h)
    pw, ph = max(4.0, w * k), max(3.0, h * k)
    rows = len(windows) if w >= h else 1
    cols = 1 if w >= h else len(windows)
    fig, axes = plt.subplots(rows, cols, figsize=(pw * cols + 2.6, ph * rows + 0.9), squeeze=False,
                             layout="constrained")
    return fig, list(axes.flat)


def plot_run(log: Path, out: Path, every_s: float = 5.0, dpi: float | None = None) -> None:
    """Write the run figure of ``log`` to ``out``: its format from the extension (.png, .svg, .pdf).

    Args:
        log: a finished MCAP log.
        out: image file to write.
        every_s: a body snapshot (time-stamped for the leader) every this many seconds [s].
        dpi: raster resolution (PNG) [dots per inch]; default 100.

    Raises:
        FleetError: an unknown image format, an unreadable log or an unwritable ``out``.
    """
    if out.suffix.lower() not in FORMATS:
        raise FleetError(f"{out}: unknown image format {out.suffix or '(none)'!r}; use one of {', '.join(FORMATS)}")
    plt.rc("svg", fonttype="none")  # SVG text stays text: searchable, editable in a paper's figure
    data = load_run(log)
    windows = panel_windows(extent(data.world, data.tracks, 1.0))
    fig, axes = _figure(windows)
    radius = data.world.robot_radius_m if data.world else 0.25
    for ax, (x0, x1, y0, y1) in zip(axes, windows, strict=True):
        if data.world:
            _draw_map(ax, data.world, data.squads)
        _draw_links(ax, data, every_s)
        _draw_tracks(ax, data, every_s, radius)
        _draw_marks(ax, data)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("y [m]")
        ax.set_xlabel("x [m]")
    handles, labels = _legend_handles(data, axes[0])
    fig.legend(handles, labels, loc="outside right upper", fontsize=9)
    fig.suptitle(title(data, data.meta.get("scenario_name", log.stem), every_s), fontsize=11)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi or 100)
    except OSError as exc:
        raise FleetError(f"{out}: cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
