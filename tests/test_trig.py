"""Tests of fleetmath.trig: accuracy against the platform libm, special values, identities."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest

from fleetmath import trig


def _ulps(got: float, want: float) -> float:
    if got == want:
        return 0.0
    return abs(got - want) / math.ulp(want)


def _sample(n: int, lo: float, hi: float, seed: int) -> list[float]:
    r = random.Random(seed)
    return [r.uniform(lo, hi) for _ in range(n)]


@pytest.mark.parametrize(("ours", "ref", "lo", "hi", "max_ulps"), [
    (trig.sin, math.sin, -40.0, 40.0, 1.0),
    (trig.cos, math.cos, -40.0, 40.0, 1.0),
    (trig.sin, math.sin, -1e-3, 1e-3, 1.0),
    (trig.atan, math.atan, -1e6, 1e6, 1.0),
    (trig.atan, math.atan, -2.0, 2.0, 1.0),
    (trig.acos, math.acos, -1.0, 1.0, 2.0),
    (trig.log, math.log, 1e-9, 1e9, 1.0),
])
def test_within_an_ulp_or_two_of_libm(
    ours: Callable[[float], float], ref: Callable[[float], float], lo: float, hi: float, max_ulps: float
) -> None:
    worst = max(_ulps(ours(x), ref(x)) for x in _sample(50_000, lo, hi, 7))
    assert worst <= max_ulps


def test_atan2_in_every_quadrant_and_scale() -> None:
    r = random.Random(3)
    worst = 0.0
    for _ in range(50_000):
        y = r.uniform(-1.0, 1.0) * 10.0 ** r.randint(-6, 4)
        x = r.uniform(-1.0, 1.0) * 10.0 ** r.randint(-6, 4)
        worst = max(worst, _ulps(trig.atan2(y, x), math.atan2(y, x)))
    assert worst <= 1.0


@pytest.mark.parametrize(("y", "x"), [
    (0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, -0.0),
    (math.inf, math.inf), (math.inf, -math.inf), (-math.inf, 2.0), (1.0, math.inf), (-1.0, -math.inf),
])
def test_atan2_special_values_match_c99(y: float, x: float) -> None:
    got, want = trig.atan2(y, x), math.atan2(y, x)
    assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want)


def test_sincos_is_sin_and_cos_and_keeps_the_quadrant() -> None:
    for x in _sample(2000, -100.0, 100.0, 5):
        s, c = trig.sincos(x)
        assert (s, c) == (trig.sin(x), trig.cos(x))
        assert abs(s * s + c * c - 1.0) < 4e-16
    for k in range(-8, 9):  # multiples of pi/2 land on the right axis
        s, c = trig.sincos(k * math.pi / 2.0)
        assert (round(s), round(c)) == (round(math.sin(k * math.pi / 2)), round(math.cos(k * math.pi / 2)))


def test_non_finite_and_out_of_domain_inputs() -> None:
    assert math.isnan(trig.sin(math.inf)) and math.isnan(trig.cos(math.nan))
    assert math.isnan(trig.acos(1.5)) and math.isnan(trig.log(-1.0))
    assert trig.log(0.0) == -math.inf and trig.log(math.inf) == math.inf
    assert trig.acos(1.0) == 0.0 and trig.acos(-1.0) == math.pi
    assert trig.atan2(1.0, 1.0) == math.pi / 4
