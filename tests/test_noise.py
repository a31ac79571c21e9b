"""Seeded sonar noise: the same seed gives the same bytes, another seed other ranges.

Run through the lockstep engine in process (the world and agent cores ``fleet up`` runs; that the
processes and the recorder add nothing is tests/test_determinism.py's and tests/test_integration.py's).
"""

from __future__ import annotations

import itertools

from engine.lockstep import Fleet, lockstep
from schemas.codec import encode
from schemas.config import decode_scenario
from schemas.messages import SonarScan
from tests.conftest import SCENARIOS
from world.run import WorldRun

NS = "fleet/default"
TEXT = (SCENARIOS / "leader_alone.toml").read_text()


def _sonar(seed: int, noise_m: float = 0.02, ticks: int = 80) -> list[bytes]:
    """The encoded sonar scans of the first ``ticks`` ticks of leader_alone with ``noise_m`` noise."""
    scn = decode_scenario(TEXT + f"\n[sonar]\nnoise_std_m = {noise_m}\n")
    run = WorldRun(scn, seed, NS)
    steps = itertools.islice(lockstep(run, Fleet(scn, NS)), ticks)
    return [encode(m) for s in steps for _, m in s.messages if isinstance(m, SonarScan)]


def test_noise_is_seeded() -> None:
    a, b, c = _sonar(7), _sonar(7), _sonar(8)
    assert len(a) == 80
    assert a == b
    assert all(x != y for x, y in zip(a[:50], c[:50], strict=True))  # another seed, other noise from the first tick on
    quiet = _sonar(7, noise_m=0.0)
    assert all(x != y for x, y in zip(a[:50], quiet[:50], strict=True))  # the noise is there at all
