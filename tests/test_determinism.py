"""Determinism: two lockstep runs with the same seed give identical bytes on every channel."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import channels, fleet_up


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    a = fleet_up("diamond", tmp_path / "a", "--no-plot")
    b = fleet_up("diamond", tmp_path / "b", "--no-plot")
    assert a["success"] and b["success"]
    ca, cb = channels(tmp_path / "a" / "run.mcap"), channels(tmp_path / "b" / "run.mcap")
    assert sorted(ca) == sorted(cb)
    kinds = {t.rsplit("/", 1)[-1] for t in ca}
    assert {"pose", "sonar", "cmd", "state", "tick", "map", "formation", "event"} <= kinds
    for topic in ca:
        assert ca[topic] == cb[topic], f"{topic} differs"
    # the file as a whole, too: canonical order, sim-time log times, pinned library string
    assert (tmp_path / "a" / "run.mcap").read_bytes() == (tmp_path / "b" / "run.mcap").read_bytes()
