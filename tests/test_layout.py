"""The Foxglove layout made for a log: exactly its robots and namespace, the scenario in view."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from replay.derive import PALETTE
from replay.golden import GOLDEN, golden_path
from replay.layout import layout_for_log, layout_for_scenario
from replay.mcapio import read_summary
from schemas.config import load_scenario
from tests.conftest import SCENARIOS, run_fleet


def leaves(node: object) -> list[str]:
    """The panel ids of a mosaic layout tree."""
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict)
    return leaves(node["first"]) + leaves(node["second"])


def topics_used(layout: dict) -> set[str]:
    """Every topic a layout's panels read."""
    cfg = layout["configById"]
    used = {t for t, c in cfg["3D!fleet"]["topics"].items() if c["visible"]}
    used |= {p["value"].split(".")[0] for k in ("Plot!formation", "StateTransitions!behaviour")
             for p in cfg[k]["paths"]}
    return used | {cfg["RosOut!events"]["topicToRender"], cfg["RawMessages!leader"]["topicPath"]}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_layout_reads_only_channels_the_log_has(name: str) -> None:
    log = golden_path(name)
    layout = layout_for_log(log)
    assert set(leaves(layout["layout"])) == set(layout["configById"])
    topics = {ch.topic for ch in read_summary(log).channels.values()}
    missing = topics_used(layout) - topics
    assert missing <= {"/viz/scene/slots"} if name == "leader_alone" else not missing, missing


def test_layout_has_one_entry_per_robot_in_its_colour() -> None:
    layout = layout_for_log(golden_path("two_robot_line"))
    cfg = layout["configById"]
    assert [(p["label"], p["color"]) for p in cfg["Plot!formation"]["paths"]] == [("r1", PALETTE[1])]
    assert [p["label"] for p in cfg["StateTransitions!behaviour"]["paths"]] == ["r0", "r1"]
    assert [t for t in cfg["3D!fleet"]["topics"] if t.startswith("/viz/path/")] == ["/viz/path/r0", "/viz/path/r1"]
    assert cfg["3D!fleet"]["topics"]["/viz/path/r1"]["gradient"][0] == PALETTE[1] + "ff"


def test_camera_is_fitted_to_the_scenario() -> None:
    """fig6's goal at x = 26 m and its start at x = 0 are both in view; the view is centred between."""
    scn = load_scenario(SCENARIOS / "fig6_transformations.toml")
    cam = layout_for_scenario(scn, "fleet/default")["configById"]["3D!fleet"]["cameraState"]
    x_min = min([r.x_m for r in scn.robots] + [scn.goal.x_m])
    x_max = max([r.x_m for r in scn.robots] + [scn.goal.x_m])
    half_width = cam["distance"] * 0.75 / 2
    assert cam["targetOffset"][0] - half_width <= x_min - 1 and cam["targetOffset"][0] + half_width >= x_max + 1
    assert cam["perspective"] is False and cam["phi"] == 0 and cam["thetaOffset"] == 0


def test_layout_follows_the_namespace() -> None:
    scn = load_scenario(SCENARIOS / "two_robot_line.toml")
    layout = layout_for_scenario(scn, "lab/run7")
    assert layout["configById"]["RawMessages!leader"]["topicPath"] == "lab/run7/robot/r0/state"
    assert all(p["value"].startswith("lab/run7/robot/")
               for p in layout["configById"]["StateTransitions!behaviour"]["paths"])


def test_layout_command(tmp_path: Path) -> None:
    out = tmp_path / "layout.json"
    proc = run_fleet("replay", "layout", str(golden_path("diamond")), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text()) == layout_for_log(golden_path("diamond"))
    bad = run_fleet("replay", "layout", str(tmp_path / "missing.mcap"))
    assert bad.returncode == 1
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("fleet: error: ")
