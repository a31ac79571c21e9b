"""docs/SCENARIO.md is generated from the config Structs and up to date; every field has a meaning;
docs/formations.png is drawn from the formation table; short names get a did-you-mean."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from msgspec import inspect as mi

from schemas import reference
from schemas.config import decode_scenario
from tests.conftest import ROOT, run_fleet


def _module(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          check=False)


def test_committed_reference_is_what_the_generator_writes(tmp_path: Path) -> None:
    ok = _module("schemas.reference", "--check")
    assert ok.returncode == 0, ok.stdout + " (run: python -m schemas.reference, then commit docs/SCENARIO.md)"
    out = tmp_path / "SCENARIO.md"
    assert _module("schemas.reference", "-o", str(out)).returncode == 0
    assert out.read_text(encoding="utf-8") == (ROOT / "docs" / "SCENARIO.md").read_text(encoding="utf-8")
    out.write_text(out.read_text(encoding="utf-8").replace("`1.0`", "`1.5`"), encoding="utf-8")
    stale = _module("schemas.reference", "--check", "-o", str(out))
    assert stale.returncode == 3 and "out of date" in stale.stdout


def test_every_field_is_in_the_reference_with_a_meaning() -> None:
    text = (ROOT / "docs" / "SCENARIO.md").read_text(encoding="utf-8")
    assert reference.undocumented() == []
    for title, typ, _ in reference.SECTIONS:
        section = text.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]
        for f in mi.type_info(typ).fields:
            row = next((r for r in section.splitlines() if r.startswith(f"| `{f.encode_name}` |")), None)
            assert row is not None, f"{title}: {f.encode_name}"
            assert row.split(" | ")[-1].strip(" |"), f"{title}: {f.encode_name} has no meaning"
    assert "| `k1_ps` | float (> 0) | 1/s | `1.0` | gain k1" in text
    assert "| `w_max_radps` | float (> 0) | rad/s | `1.745` (100 deg/s) |" in text
    assert "| `accel_mps2` | float (> 0) | m/s² | `0.3` |" in text
    assert "| `diamond` | 4 | (-0.707, +0.707), (-0.707, -0.707), (-1.414, +0.000) |" in text
    assert "![Slots of every formation](formations.png)" in text


def test_units_come_from_the_suffix() -> None:
    assert [reference.unit(n) for n in ("x_m", "dt_s", "v_mps", "w_radps", "accel_mps2", "k1_ps", "eta_m4ps",
                                        "theta_deg", "seed")] == ["m", "s", "m/s", "rad/s", "m/s²", "1/s", "m⁴/s",
                                                                  "deg", ""]


def test_the_reference_example_is_a_valid_scenario() -> None:
    toml = reference.HEADER.split("```toml\n", 1)[1].split("```", 1)[0]
    scn = decode_scenario(toml, "example")
    assert scn.follower.k1_ps == 1.2 and scn.leader_id == "r0"


def test_formations_figure_is_drawn_from_the_table(tmp_path: Path) -> None:
    out = tmp_path / "f.png"
    proc = _module("replay.formations_figure", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    from replay.formations_figure import panels

    assert proc.stdout.strip() == f"wrote {out}: {len(panels())} panels"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (ROOT / "docs" / "formations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {(name, n) for name, n, _ in panels()} >= {("diamond", 4), ("wedge", 5), ("triangle", 3)}


def test_a_name_without_its_unit_suffix_gets_a_did_you_mean(tmp_path: Path) -> None:
    toml = reference.HEADER.split("```toml\n", 1)[1].split("```", 1)[0].replace("k1_ps = 1.2", "k1 = 1.2")
    bad = tmp_path / "bad.toml"
    bad.write_text(toml)
    proc = run_fleet("world", str(bad), timeout=60)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert lines == [f"fleet: error: {bad}:21: field follower.k1: unknown field 'k1' (did you mean 'k1_ps'?)"]
