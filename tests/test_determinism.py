"""Determinism: two lockstep runs with the same seed give identical bytes on every channel."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import channels, fleet_up


def test_same_seed_same_bytes(fleet_up_once, tmp_path: Path) -> None:
    a, out_a = fleet_up_once("diamond")  # the session's run (tests/test_integration.py), and a new one
    b = fleet_up("diamond", tmp_path / "b", "--no-plot")
    assert a["success"] and b["success"]
    ca, cb = channels(out_a / "run.mcap"), channels(tmp_path / "b" / "run.mcap")
    assert sorted(ca) == sorted(cb)
    kinds = {t.rsplit("/", 1)[-1] for t in ca}
    assert {"pose", "sonar", "cmd", "state", "tick", "map", "formation", "event"} <= kinds
    for topic in ca:
        assert ca[topic] == cb[topic], f"{topic} differs"
    # the file as a whole, too: canonical order, sim-time log times, pinned library string
    assert (out_a / "run.mcap").read_bytes() == (tmp_path / "b" / "run.mcap").read_bytes()
