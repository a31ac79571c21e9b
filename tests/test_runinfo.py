"""The run description: one typed Struct, written as the string map every log stores, read back with named errors."""

from __future__ import annotations

import pytest

from replay.golden import GOLDEN, golden_path
from replay.mcapio import read_metadata
from replay.runinfo import run_meta
from schemas.config import load_scenario
from schemas.errors import ConfigError, FleetError
from schemas.runinfo import RunInfo, clock_for, parse_run_info
from tests.conftest import SCENARIOS


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_every_golden_logs_run_metadata_parses_and_writes_back_the_same_strings(name: str) -> None:
    meta = read_metadata(golden_path(name))["run"]
    info = parse_run_info(meta)
    assert info.scenario_name == name
    assert info.clock == "lockstep"
    assert info.versions["msgspec"]
    assert info.metadata() == meta
    assert list(info.metadata()) == sorted(meta)


def test_run_meta_round_trips_with_arcos_fields() -> None:
    scn = load_scenario(SCENARIOS / "two_robot_line.toml")
    info = run_meta(scn, "two_robot_line.toml", "name = 'x'", 7, "realtime", "fleet/t")
    assert parse_run_info(info.metadata()) == info
    arcos = RunInfo(scenario_name="a", seed=3, clock="realtime", backend="arcos", robots=("r0=tcp://127.0.0.1:8101",))
    back = parse_run_info(arcos.metadata())
    assert back.robots == ("r0=tcp://127.0.0.1:8101",)
    assert back.backend == "arcos"
    assert "backend" not in info.metadata()


@pytest.mark.parametrize(("field", "value", "says"), [
    ("seed", "seven", "field 'seed'"),
    ("duration_s", "long", "field 'duration_s'"),
    ("versions", "{not json", "field 'versions'"),
    ("clock", "sometimes", "clock"),
])
def test_a_bad_field_is_named(field: str, value: str, says: str) -> None:
    meta = read_metadata(golden_path("diamond"))["run"] | {field: value}
    with pytest.raises(ConfigError, match=says):
        parse_run_info(meta, "x.mcap")


def test_an_old_log_without_optional_fields_gets_defaults() -> None:
    info = parse_run_info({"scenario_toml": "name = 'x'", "seed": "4"})
    assert (info.seed, info.clock, info.ns, info.versions) == (4, "lockstep", "", {})


@pytest.mark.parametrize(("backend", "asked", "scenario", "clock"), [
    ("sim", "", "lockstep", "lockstep"), ("sim", "", "realtime", "realtime"),
    ("sim", "realtime", "lockstep", "realtime"), ("sim", "lockstep", "realtime", "lockstep"),
    ("arcos", "", "lockstep", "realtime"), ("bridges", "realtime", "lockstep", "realtime"),
])
def test_the_clock_is_the_asked_one_else_the_scenarios_and_realtime_for_robots(
    backend: str, asked: str, scenario: str, clock: str
) -> None:
    assert clock_for(backend, asked, scenario) == clock


@pytest.mark.parametrize("backend", ["arcos", "bridges"])
def test_robots_do_not_run_in_lockstep(backend: str) -> None:
    with pytest.raises(FleetError, match=f"the {backend} backend runs on the realtime clock"):
        clock_for(backend, "lockstep", "lockstep")
