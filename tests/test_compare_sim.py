"""``fleet replay compare-sim``: a log's commands through the response model, against the log's poses.

On a ``sim`` log with the same limits the model is the world, bit for bit: 0 divergence on every tick
(the golden logs, recorded by ``fleet up``, and in-process lockstep logs of other limits); a wrong
limits file diverges and exits 3; re-anchoring bounds the divergence to the horizon's.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from fleet.cli import main
from replay.compare_sim import compare, load_limits, read_robot_logs, replay_robot
from schemas.config import DriveLimits
from tests.conftest import ROOT, SCENARIOS
from tests.test_calibrate import SETTINGS, record, variant

GOLDEN = ROOT / "tests" / "golden"


def _limits_file(path: Path, lim: DriveLimits) -> Path:
    path.write_text("[limits]\n" + "".join(
        f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v)}\n" for k, v in msgspec.to_builtins(lim).items()))
    return path


@pytest.mark.parametrize("name", ["two_robot_line", "diamond", "leader_alone", "leader_failover"])
def test_compare_sim_is_exact_on_the_golden_logs(name: str) -> None:
    cmp = compare(GOLDEN / f"{name}.mcap")
    assert cmp.rows and all(len(rows) >= 99 for rows in cmp.rows.values())
    for rid, rows in cmp.rows.items():
        for r in rows:
            assert r.model == r.log, (rid, r.tick)  # the same bits, not just close
        assert cmp.reports[rid].max_position_m == 0.0


@pytest.fixture(scope="module")
def fast_slow(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-robot formation run recorded with other limits than the defaults (20 s of open driving)."""
    tmp = tmp_path_factory.mktemp("compare")
    scn = variant(tmp, "line", SETTINGS["fast-slow"], SCENARIOS / "two_robot_line.toml")
    scn.write_text(scn.read_text().replace("duration_s = ", "duration_s = 20\n# was: duration_s = ", 1))
    return record(scn, tmp / "line.mcap")


def test_a_path_of_one_tick_is_one_tick_more_delay(fast_slow: Path) -> None:
    """replay_robot with a path of one tick (the arcos backend's, ``path_ticks``) is the model of one tick more
    delay: the same bits. compare() takes the path from the log's backend (this sim log: none)."""
    _, logs = read_robot_logs(fast_slow)
    lim = msgspec.structs.replace(DriveLimits(), **SETTINGS["fast-slow"])
    robot = msgspec.structs.replace(lim, delay_s=lim.delay_s - 0.1)
    for rl in logs.values():
        assert replay_robot(rl, robot, 0.1, path=1) == replay_robot(rl, lim, 0.1)
    assert compare(fast_slow, lim).path == 0


def test_compare_sim_is_exact_on_a_sim_log_of_other_limits_and_catches_the_defaults(
        fast_slow: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    right = _limits_file(tmp_path / "right.toml", msgspec.structs.replace(DriveLimits(), **SETTINGS["fast-slow"]))
    wrong = _limits_file(tmp_path / "wrong.toml", DriveLimits())
    cmp = compare(fast_slow, load_limits(right))
    assert set(cmp.rows) == {"r0", "r1"}
    assert all(r.model == r.log for rows in cmp.rows.values() for r in rows)
    assert main(["replay", "compare-sim", str(fast_slow), "--limits", str(right), "--threshold", "1e-9",
                 "--plot", str(tmp_path / "right.png")]) == 0
    assert (tmp_path / "right.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "every robot within" in out
    assert main(["replay", "compare-sim", str(fast_slow), "--limits", str(wrong), "--no-plot"]) == 3
    out = capsys.readouterr().out
    assert "DIVERGED" in out and "r0" in out
    bad = compare(fast_slow, load_limits(wrong))
    assert all(rep.max_position_m > 0.05 for rep in bad.reports.values()), bad.reports
    assert main(["replay", "compare-sim", str(fast_slow), "--limits", str(tmp_path / "none.toml")]) == 1


def test_reanchoring_bounds_the_divergence_to_the_horizon(fast_slow: Path) -> None:
    wrong = DriveLimits()
    free = compare(fast_slow, wrong)
    anchored = compare(fast_slow, wrong, reanchor_s=1.0)
    for rid in free.reports:
        assert anchored.reports[rid].max_position_m < free.reports[rid].max_position_m
        assert anchored.reports[rid].max_position_m < 0.1
    # with the right model re-anchoring changes nothing: still the log's bits
    right = msgspec.structs.replace(DriveLimits(), **SETTINGS["fast-slow"])
    assert all(r.model == r.log for rows in compare(fast_slow, right, reanchor_s=1.0).rows.values() for r in rows)


def test_a_log_cut_mid_run_starts_from_the_commands_in_flight(fast_slow: Path) -> None:
    spec, logs = read_robot_logs(fast_slow)
    rl = logs["r1"]
    cut = rl._replace(poses={k: p for k, p in rl.poses.items() if k >= 50})
    rows = replay_robot(cut, spec.scenario.limits, spec.scenario.dt_s)
    assert rows[0].tick == 51 and len(rows) == len(cut.poses) - 1
    assert all(r.model == r.log for r in rows)
    moving = [r for r in rows if abs(r.log[3]) > 0.1]
    assert moving and math.isfinite(rows[-1].position_m)
