"""Seeded sonar noise: the same seed gives the same bytes, another seed other ranges."""

from __future__ import annotations

from pathlib import Path

from replay.mcapio import read_log
from tests.conftest import SCENARIOS, fleet_up


def _sonar(log: Path) -> list[bytes]:
    return [m.data for m in read_log(log) if m.topic.endswith("/sonar")]


def test_noise_is_seeded(tmp_path: Path) -> None:
    text = (SCENARIOS / "leader_alone.toml").read_text() + "\n[sonar]\nnoise_std_m = 0.02\n"
    noisy = tmp_path / "noisy.toml"
    noisy.write_text(text)
    runs = {}
    for name, seed in (("a", "7"), ("b", "7"), ("c", "8")):
        out = tmp_path / name
        fleet_up(str(noisy), out, "--seed", seed, "--no-plot", "--duration", "8")
        runs[name] = _sonar(out / "run.mcap")
    assert runs["a"] == runs["b"]
    assert runs["a"][:50] != runs["c"][:50]  # another seed, other noise from the first tick on
    assert (tmp_path / "a" / "run.mcap").read_bytes() == (tmp_path / "b" / "run.mcap").read_bytes()

