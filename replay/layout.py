"""A Foxglove layout made for one run: its robots, its namespace, its scenario's extent.

``layout_for_log(LOG)`` reads what it needs from the log (the first Tick's robot list, the map,
the leader, the start poses, the namespace); ``layout_for_scenario(scn, ns)`` builds the same
from a scenario before a run (the live view). Both give ``build_layout(LayoutInput)``:

- a top-down 3D view in the ``world`` frame, centred on and zoomed to the scenario's extent
  (obstacles, goal, waypoints, start poses, with a margin), x to the right, a grid under it,
  each robot's trajectory in its colour;
- a plot of each follower's formation error, in the follower's colour (the colours of the 3D
  bodies: ``replay.derive.robot_hex``);
- a state-transitions panel of each robot's behaviour over time;
- a log panel of ``/viz/log`` (start, formation switches, faults, goal);
- a raw view of the leader's AgentState under the run's namespace.

Layout JSON follows Foxglove Studio's layout format (``configById`` + a mosaic ``layout``); the
camera fit uses its orthographic camera, whose visible height is ``distance`` [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from replay.derive import LOG_TOPIC, TRUTH_TOPIC, WORLD_FRAME, error_topic, path_topic, robot_hex
from replay.mcapio import log_ns, read_log, read_metadata, read_summary
from schemas import keys
from schemas.codec import decode_as
from schemas.config import Scenario
from schemas.errors import FleetError, SchemaMismatch
from schemas.messages import ControllerReport, Formation, Pose, SquadFormations, Tick, WorldMap

MARGIN_M = 2.0
PANEL_ASPECT = 0.75
"""Width / height assumed for the 3D panel when fitting the camera: it has 60 % of the width, and
the app's sidebar may be open (0.8 on a 1600 x 1000 window)."""


@dataclass(frozen=True)
class LayoutInput:
    """What a layout is made from: the robots (in tick order), leader, namespace and extent [m]."""

    ns: str
    robots: tuple[str, ...]
    leader: str
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    reports: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """Robots whose controller reports values, with the values' names (a log's first report of each)."""
    truth: bool = False
    """Whether the log has true poses beside the believed ones (odometry that errs): the 3D panel shows their ghosts."""


def _extent(points: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    return min(xs) - MARGIN_M, min(ys) - MARGIN_M, max(xs) + MARGIN_M, max(ys) + MARGIN_M


def map_points(world: WorldMap) -> list[tuple[float, float]]:
    """Every point of the map that the view must show: obstacle extents, goal, waypoints."""
    pts = [(world.goal_x_m, world.goal_y_m), *((w.x_m, w.y_m) for w in world.waypoints)]
    for c in world.circles:
        pts += [(c.x_m - c.r_m, c.y_m - c.r_m), (c.x_m + c.r_m, c.y_m + c.r_m)]
    for b in world.boxes:
        pts += [(b.x_min_m, b.y_min_m), (b.x_max_m, b.y_max_m)]
    for s in world.segments:
        pts += [(s.x1_m, s.y1_m), (s.x2_m, s.y2_m)]
    return pts


def layout_for_scenario(scn: Scenario, ns: str) -> dict[str, Any]:
    """The layout of a run of ``scn`` under ``ns``, before it is run."""
    o = scn.obstacles
    world = WorldMap(tick=0, t_ns=0, circles=o.circles, boxes=o.boxes, segments=o.segments, goal_x_m=scn.goal.x_m,
                     goal_y_m=scn.goal.y_m)
    pts = map_points(world) + [(w.x_m, w.y_m) for w in scn.waypoints] + [(r.x_m, r.y_m) for r in scn.robots]
    leader = next((r.id for r in scn.robots if r.role == "leader"), scn.robots[0].id)
    return build_layout(LayoutInput(ns, tuple(r.id for r in scn.robots), leader, *_extent(pts)))


def _first_of_each(path: str | Path, ns: str) -> tuple[Tick | None, WorldMap | None, str, list[Pose]]:
    """The first Tick and WorldMap, the leader's id and the first pose of each robot in a log."""
    tick, world, leader, poses = None, None, "", {}
    wanted = [keys.tick_key(ns), keys.map_key(ns), keys.formation_key(ns), keys.squads_key(ns)]
    for m in read_log(path, wanted):
        if m.topic == wanted[0] and tick is None:
            tick = decode_as(m.data, Tick)
        elif m.topic == wanted[1] and world is None:
            world = decode_as(m.data, WorldMap)
        elif m.topic == wanted[2] and not leader:
            leader = decode_as(m.data, Formation).leader_id
        elif m.topic == wanted[3] and not leader:  # a world of squads: the first squad's leader
            sq = decode_as(m.data, SquadFormations).squads
            leader = sq[0].formation.leader_id if sq else ""
        if tick is not None and world is not None and leader:
            break
    for rid in tick.robots if tick else ():
        first = next(iter(read_log(path, [keys.pose_key(ns, rid)])), None)
        if first is not None:
            poses[rid] = decode_as(first.data, Pose)
    return tick, world, leader, list(poses.values())


def layout_for_log(path: str | Path) -> dict[str, Any]:
    """The layout of a recorded run.

    Raises:
        FleetError: unreadable log, or one without a tick or map to build a layout from.
    """
    summary = read_summary(path)
    ns = log_ns(summary, read_metadata(path).get("run", {}))
    try:
        tick, world, leader, poses = _first_of_each(path, ns)
    except SchemaMismatch as exc:
        raise FleetError(f"{path}: {exc}") from None
    if tick is None or world is None:
        raise FleetError(f"{path}: no {'world/tick' if tick is None else 'world/map'} message: cannot make a layout")
    pts = map_points(world) + [(p.x_m, p.y_m) for p in poses]
    reports = []
    for rid in tick.robots:
        first = next(iter(read_log(path, [keys.report_key(ns, rid)])), None)
        if first is not None:
            reports.append((rid, tuple(v.name for v in decode_as(first.data, ControllerReport).values)))
    truth = any(ch.topic == TRUTH_TOPIC for ch in summary.channels.values()) if summary else False
    return build_layout(LayoutInput(ns, tick.robots, leader or tick.robots[0], *_extent(pts), reports=tuple(reports),
                                    truth=truth))


def _camera(inp: LayoutInput) -> dict[str, Any]:
    """Top-down orthographic camera on the extent's centre, x right, zoomed so all of it shows."""
    width, height = inp.x_max - inp.x_min, inp.y_max - inp.y_min
    distance = max(height, width / PANEL_ASPECT)
    return {"perspective": False, "distance": round(distance, 2), "phi": 0, "thetaOffset": 0, "target": [0, 0, 0],
            "targetOffset": [round((inp.x_min + inp.x_max) / 2, 2), round((inp.y_min + inp.y_max) / 2, 2), 0],
            "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.5, "far": 5000}


def _grid(inp: LayoutInput) -> dict[str, Any]:
    size = math.ceil(max(inp.x_max - inp.x_min, inp.y_max - inp.y_min)) + 2
    centre = [round((inp.x_min + inp.x_max) / 2), round((inp.y_min + inp.y_max) / 2), 0]
    return {"visible": True, "frameLocked": True, "label": "Grid", "instanceId": "grid", "layerId": "foxglove.Grid",
            "frameId": WORLD_FRAME, "size": size, "divisions": size, "lineWidth": 1, "color": "#24334d40",
            "position": centre, "rotation": [0, 0, 0], "order": 1}


def three_d(inp: LayoutInput) -> dict[str, Any]:
    """The 3D panel's config: scene channels, trajectories in each robot's colour, fitted camera."""
    topics: dict[str, Any] = {t: {"visible": True} for t in
                              ("/viz/scene/map", "/viz/scene/sonar", "/viz/scene/slots")}
    if inp.truth:
        topics[TRUTH_TOPIC] = {"visible": True}
    for r in inp.robots:
        hex_rgb = robot_hex(inp.robots, r)
        topics[path_topic(r)] = {"visible": True, "type": "line", "lineWidth": 0.05,
                                 "gradient": [f"{hex_rgb}ff", f"{hex_rgb}40"]}
    return {"cameraState": _camera(inp), "followMode": "follow-none", "followTf": WORLD_FRAME,
            "scene": {"enableStats": False, "labelScaleFactor": 1,
                      "transforms": {"showLabel": False, "axisScale": 0.5, "lineWidth": 1}},
            "transforms": {f"frame:{r}": {"visible": False} for r in inp.robots}, "topics": topics,
            "layers": {"grid": _grid(inp)}, "publish": {"type": "point"}, "imageMode": {}}


def _plot(inp: LayoutInput) -> dict[str, Any]:
    paths = [{"value": f"{error_topic(r)}.error_m", "enabled": True, "timestampMethod": "receiveTime", "label": r,
              "color": robot_hex(inp.robots, r)} for r in inp.robots if r != inp.leader]
    return {"title": "formation error [m]", "paths": paths, "minYValue": 0, "showXAxisLabels": True,
            "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": False,
            "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240}


def _report_plot(inp: LayoutInput) -> dict[str, Any]:
    """The values controllers report (``robot/<id>/report``), one line per robot and name."""
    paths = [{"value": f'{keys.report_key(inp.ns, r)}.values[:]{{name=="{name}"}}.value', "enabled": True,
              "timestampMethod": "receiveTime", "label": f"{r} {name}", "color": robot_hex(inp.robots, r)}
             for r, names in inp.reports for name in names]
    return {"title": "controller values", "paths": paths, "showXAxisLabels": True, "showYAxisLabels": True,
            "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": True,
            "xAxisVal": "timestamp", "sidebarDimension": 240}


def _states(inp: LayoutInput) -> dict[str, Any]:
    paths = [{"value": f"{keys.state_key(inp.ns, r)}.behaviour", "timestampMethod": "receiveTime", "label": r,
              "color": robot_hex(inp.robots, r), "enabled": True} for r in inp.robots]
    return {"title": "behaviour", "paths": paths, "isSynced": True}


def build_layout(inp: LayoutInput) -> dict[str, Any]:
    """A whole Foxglove layout for ``inp``: 3D view left, plot, behaviours, events and leader state right."""
    config = {
        "3D!fleet": three_d(inp),
        "Plot!formation": _plot(inp),
        "StateTransitions!behaviour": _states(inp),
        "RosOut!events": {"searchTerms": [], "minLogLevel": 1, "topicToRender": LOG_TOPIC},
        "RawMessages!leader": {"topicPath": keys.state_key(inp.ns, inp.leader), "diffTopicPath": "",
                               "diffMethod": "custom", "diffEnabled": False, "showFullMessageForDiff": False,
                               "expansion": "all"},
    }
    plots: str | dict[str, Any] = "Plot!formation"
    if inp.reports:  # a controller of one's own reports values: plotted under the formation error
        config["Plot!controller"] = _report_plot(inp)
        plots = {"first": "Plot!formation", "second": "Plot!controller", "direction": "column", "splitPercentage": 50}
    right = {"first": plots, "second": {
        "first": "StateTransitions!behaviour",
        "second": {"first": "RosOut!events", "second": "RawMessages!leader", "direction": "row",
                   "splitPercentage": 60},
        "direction": "column", "splitPercentage": 45}, "direction": "column", "splitPercentage": 35}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1}, "layout": {"first": "3D!fleet", "second": right, "direction": "row",
                                                       "splitPercentage": 60}}
