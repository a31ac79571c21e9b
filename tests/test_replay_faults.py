"""Replay of faulty logs: a failover run re-simulates and checks as a golden; a log cut by a world
crash and outputs of robots the scenario lacks are noted, not divergences."""

from __future__ import annotations

from pathlib import Path

from replay.golden import golden_path
from replay.mcapio import LogWriter, read_log, read_metadata
from replay.resim import outside_inputs
from replay.spec import load_spec
from tests.conftest import run_fleet


def test_the_failover_golden_holds_a_succession_that_resim_and_check_reproduce() -> None:
    path = golden_path("leader_failover")
    spec = load_spec(path)
    outside = outside_inputs(str(path), spec.ns, spec.scenario.dt_s)
    kinds = [ev.kind for evs in outside.shell.values() for ev, _ in evs]
    assert kinds == ["agent-lost"] and outside.faults == 0  # every fault event of it is reproducible
    assert outside.answered is not None and max(outside.answered["r0"]) == 184  # r0 died at tick 185
    proc = run_fleet("replay", "check", str(path))
    assert proc.returncode == 0 and "identical: 301 ticks" in proc.stdout, proc.stdout + proc.stderr


def _cut_with_stranger(src: Path, out: Path, cut_ns: int) -> None:
    """``src`` cut at ``cut_ns`` (as a world crash leaves it: no end event), with three commands of
    a robot r9 that its scenario does not have."""
    from replay.canonical import log_epoch_ns

    epoch = log_epoch_ns(read_metadata(src))
    with open(out, "wb") as f:
        w = LogWriter(f, "fleet/default")
        for name, md in read_metadata(src).items():
            w.metadata(name, md)
        n = 0
        for m in read_log(src):
            if m.log_time_ns - epoch > cut_ns or not m.topic.startswith("fleet/"):
                continue
            w.write(m.topic, m.log_time_ns, m.data, m.schema_name, m.schema, m.sequence)
            if m.topic.endswith("/r1/cmd") and n < 3:
                n += 1
                w.write("fleet/default/robot/r9/cmd", m.log_time_ns, m.data.replace(b'"r1"', b'"r9"'),
                        m.schema_name, m.schema, 0)
        w.finish()


def test_check_of_a_crashed_log_with_a_strange_robot_is_not_a_false_divergence(tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    _cut_with_stranger(golden_path("diamond"), cut, 6_050_000_000)
    proc = run_fleet("replay", "check", str(cut))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "identical: 61 ticks" in proc.stdout
    assert "ends without the world's end event" in proc.stdout and "3 outputs of robots" in proc.stdout
