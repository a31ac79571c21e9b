"""Scenario fuzz: every mutated scenario file gives one clear error or a run that can start and ends
by itself, and whatever is accepted crosses the wire unchanged (no NaN, no infinity)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.lockstep import Fleet
from pioneer_fleet.registry import check_scenario
from schemas.codec import decode_as, encode
from schemas.config import AgentConfig, agent_config, decode_scenario
from schemas.errors import ConfigError
from tests.conftest import SCENARIOS
from world.run import WorldRun

TEXTS = {p.stem: p.read_text() for p in sorted(SCENARIOS.glob("*.toml"))}
NUMBER = re.compile(r"(?<=[= \[,])-?\d+(\.\d+)?([eE][-+]?\d+)?")

weird_numbers = st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "1e-300", "0", "-0.0", "-1", "1e7",
                                 "99999999999999999999", "0.0001", "16", "-5"])


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    text = TEXTS[draw(st.sampled_from(sorted(TEXTS)))]
    spans = [m.span() for m in NUMBER.finditer(text)]
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["number", "number", "delete-line", "bytes", "duplicate-line", "string"]))
        if kind == "number" and spans:
            a, b = spans[draw(st.integers(0, len(spans) - 1))]
            text = text[:a] + draw(weird_numbers) + text[b:]
            spans = [m.span() for m in NUMBER.finditer(text)]
        elif kind in ("delete-line", "duplicate-line"):
            lines = text.splitlines(keepends=True)
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i + 1] = [] if kind == "delete-line" else [lines[i], lines[i]]
            text = "".join(lines)
        elif kind == "string":
            text = text.replace('"', '""', 1) if draw(st.booleans()) else text.replace("name = ", "name = 3 #", 1)
        else:
            data = text.encode()
            i = draw(st.integers(0, len(data)))
            return data[:i] + draw(st.binary(min_size=1, max_size=4)) + data[i:]
    return text.encode()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=mutated())
def test_every_mutated_scenario_is_a_clear_error_or_a_run_that_ends(data: bytes) -> None:
    try:  # what every command does with a scenario file: decode it, then check the controllers it names
        scn = decode_scenario(data, "fuzz.toml")
        check_scenario(scn, data.decode(), "fuzz.toml")
    except ConfigError as exc:
        text = str(exc)
        assert text.startswith("fuzz.toml") and "\n" not in text.strip() and "Traceback" not in text
        return
    ticks = math.ceil(scn.duration_s / scn.dt_s)
    assert ticks <= 10**7  # the run ends by itself, in bounded time
    for r in scn.robots:  # what the world hands each agent crosses the wire unchanged
        cfg = agent_config(scn, r.id)
        assert decode_as(encode(cfg), AgentConfig) == cfg
    run = WorldRun(scn, scn.seed, "fleet/default")
    fleet = Fleet(scn, "fleet/default", run.robot_ids)
    for _ in range(min(ticks, 15)):  # it starts and steps without raising
        _answers, cmds = fleet.step(run.tick_group().messages)
        run.advance(cmds)


@pytest.mark.parametrize(("change", "field"), [
    ("duration_s = 1e308", "duration_s"), ("dt_s = 1e-300", "dt_s"),
    ("[sonar]\nmin_range_m = 6.0", "sonar.min_range_m"),
    ("[leader]\nsonar_ids = [99]", "leader.sonar_ids[0]"), ("[limits]\nv_max_mps = inf", "limits.v_max_mps"),
    ("[goal]\nx_m = nan\ny_m = 0.0", "goal.x_m"),
])
def test_values_the_wire_cannot_carry_name_their_field(change: str, field: str) -> None:
    base = TEXTS["two_robot_line"]
    text = re.sub(r"(?m)^\[goal\]\nx_m = .*\ny_m = .*\n", "", base) if change.startswith("[goal]") else base
    text = re.sub(r"(?m)^(duration_s|dt_s) = .*\n", "", text) if change.split(" ")[0] in ("duration_s", "dt_s") \
        else text
    text = change + "\n" + text if not change.startswith("[") else text + "\n" + change + "\n"
    with pytest.raises(ConfigError, match=re.escape(f"field {field}:")):
        decode_scenario(text, "x.toml")


def test_non_utf8_is_one_line() -> None:
    with pytest.raises(ConfigError, match=r"^x.toml: not UTF-8 text: byte 0xff at offset 8$"):
        decode_scenario(b'name = "\xff"\n', "x.toml")


def test_a_misspelt_controller_parameter_is_a_clear_error_before_the_run() -> None:
    """Found by the fuzz test: a key of a step-test segment renamed (``w_degps`` -> ``wnan``) decodes as a
    scenario (controller_params belong to the controller) and is caught by the controller check every command
    runs, with the file, line and field."""
    text = (SCENARIOS / "calibration.toml").read_text().replace("{ t_s = 2.5, w_degps = -20.45 }",
                                                                 "{ t_s = 2.5, wnan = -20.45 }")
    assert "wnan" in text
    scn = decode_scenario(text.encode(), "fuzz.toml")
    with pytest.raises(ConfigError, match=r"^fuzz\.toml:\d+: field leader\.controller_params\.wnan: unknown field"):
        check_scenario(scn, text, "fuzz.toml")
