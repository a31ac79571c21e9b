"""Recordings open in a real Foxglove viewer with zero problems and draw the scene.

The viewer is the open-source Foxglove Studio web app (``@foxglove/studio-base`` 1.48, its own
prebuilt bundle, with its own MCAP reader and JSON-schema parser) in Debian's headless Chromium,
driven by viewer/check.mjs (``make viewer`` installs both). Every recording is made by the real
``fleet up`` and opened with the layout ``fleet up`` wrote beside it. Missing chromium fails.
"""

from __future__ import annotations

import datetime as dt
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from replay.canonical import LOCKSTEP_EPOCH_NS
from replay.layout import layout_for_scenario
from schemas.config import load_scenario
from tests.conftest import ROOT, fleet_up, wait_listening
from tests.conftest import SCENARIOS as SCN_DIR
from tests.test_live_view import finish
from tests.viewer import chromium, open_in_viewer, scene_pixels
from transport.bus import free_port

SCENARIOS = {"diamond": (4, True), "fig6_transformations": (4, False), "u_trap": (2, True)}
"""Scenario -> (number of robots, has obstacles: fig6 is open space, so no sonar echoes either)."""


def at(fraction: float, sim_s: float) -> str:
    """RFC 3339 time of ``fraction`` of a lockstep run lasting ``sim_s`` [s]."""
    t = dt.datetime.fromtimestamp(LOCKSTEP_EPOCH_NS / 1e9 + fraction * sim_s, tz=dt.UTC)
    return t.isoformat().replace("+00:00", "Z")


@pytest.fixture(scope="module")
def opened(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """Each scenario recorded by ``fleet up``, then opened in the viewer a third of the way in."""
    chromium()  # fail first, before recording, if the browser is missing
    root = tmp_path_factory.mktemp("viewer")
    items = []
    for name in SCENARIOS:
        out = root / name
        summary = fleet_up(name, out, "--no-plot")
        assert (out / "layout.json").exists()
        items.append({"name": name, "log": str(out / "run.mcap"), "layout": str(out / "layout.json"),
                      "time": at(0.33, summary["sim_s"]), "wait_s": 60})
    return {r["name"]: r for r in open_in_viewer(items, root / "shots")}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_recording_opens_with_zero_problems(opened: dict[str, dict], name: str) -> None:
    assert opened[name]["problems"] == []


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_3d_panel_shows_obstacles_robots_and_sonar(opened: dict[str, dict], name: str) -> None:
    n_robots, obstacles = SCENARIOS[name]
    px = scene_pixels(Path(opened[name]["panel_png"]), n_robots)
    print(f"{name}: {json.dumps(px)}")
    assert all(px[f"robot{i}"] > 40 for i in range(n_robots)), px
    if obstacles:  # open space (fig6) measures ~50 and ~200 here: labels' and trails' edges
        assert px["obstacles"] > 150, px
        assert px["sonar"] > 1000, px


def test_live_run_shows_in_the_viewer(tmp_path: Path) -> None:
    """``fleet up --foxglove`` watched from the viewer over its WebSocket: no problems, robots drawn."""
    chromium()
    port = free_port()
    out = tmp_path / "run"
    out.mkdir()
    # the diamond sent there and back twice before its goal (waypoints in the same field, so the layout's view is
    # the same), so the run is still going whatever the viewer's start-up costs: the shipped one reaches its goal
    # after 41 s of realtime, and a fresh-clone CI run under load took longer than that to start the browser and
    # wait, so the live server had closed ('Connection failed'). Stopped by SIGINT once the screenshots are taken.
    text = (SCN_DIR / "diamond.toml").read_text()
    assert "\n[goal]\nx_m = 14.0\ny_m = 0.0\n" in text
    there_and_back = "".join(f"\n[[waypoints]]\nx_m = {x}\ny_m = 0.0\n" for x in (14.0, 0.0, 14.0, 0.0))
    scenario = tmp_path / "diamond_loops.toml"
    scenario.write_text(text.replace("\n[goal]\n", there_and_back + "\n[goal]\n", 1))
    with open(tmp_path / "up.log", "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "fleet", "up", str(scenario), "--out", str(out),
                                 "--clock", "realtime", "--duration", "3600", "--no-plot", "--foxglove",
                                 f"127.0.0.1:{port}"], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        layout = tmp_path / "layout.json"
        layout.write_text(json.dumps(layout_for_scenario(load_scenario(scenario), "fleet/default")))
        # the viewer connects once: open it only when the live server listens (fleet up starts the world, then
        # the recorder that serves it; on a loaded CI machine that took longer than the viewer's own start-up)
        wait_listening(f"tcp/127.0.0.1:{port}", 120)
        (result,) = open_in_viewer([{"name": "live", "ws": f"ws://127.0.0.1:{port}", "layout": str(layout),
                                     "wait_s": 60}], tmp_path / "shots")
    finally:
        # stopped once the screenshots are taken
        proc.send_signal(signal.SIGINT)
        finish(proc)
    assert result["problems"] == []
    px = scene_pixels(Path(result["panel_png"]), 4)
    print(f"live: {json.dumps(px)}")
    assert all(px[f"robot{i}"] > 40 for i in range(4)), px
    assert px["obstacles"] > 150, px
