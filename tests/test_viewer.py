"""Recordings open in a real Foxglove viewer with zero problems and draw the scene.

The viewer is the open-source Foxglove Studio web app (``@foxglove/studio-base`` 1.48, its own
prebuilt bundle, with its own MCAP reader and JSON-schema parser) in Debian's headless Chromium,
driven by viewer/check.mjs (``make viewer`` installs both). Every recording is made by the real
``fleet up`` and opened with the layout ``fleet up`` wrote beside it. Missing chromium fails.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import pytest

from replay.canonical import LOCKSTEP_EPOCH_NS
from tests.conftest import fleet_up
from tests.viewer import chromium, open_in_viewer, scene_pixels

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
                      "time": at(0.33, summary["sim_s"]), "wait_s": 12})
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
    if obstacles:
        assert px["obstacles"] > 300, px
        assert px["sonar"] > 300, px
