"""Tests of world.kinematics: saturation, acceleration limits and exact unicycle motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import DriveLimits
from world.kinematics import rate_limit, saturate, unicycle_step

LIM = DriveLimits()


def test_saturate_keeps_ratio() -> None:
    v, w = saturate(1.5, 1.0, LIM)
    assert v == pytest.approx(0.75)
    assert v / w == pytest.approx(1.5)
    v, w = saturate(0.5, -4.0, LIM)
    assert w == pytest.approx(-LIM.w_max_radps)
    assert v / w == pytest.approx(0.5 / -4.0)
    assert saturate(0.3, 0.2, LIM) == (0.3, 0.2)
    assert saturate(-2.0, 0.0, LIM) == (-0.75, 0.0)


def test_accel_limit_reached_exactly() -> None:
    v, w = rate_limit(0.0, 0.0, 0.75, 1.0, 0.1, LIM)
    assert v == pytest.approx(0.03, abs=1e-15)
    assert w == pytest.approx(0.174, abs=1e-15)
    v, _ = rate_limit(0.2, 0.0, 0.21, 0.0, 0.1, LIM)
    assert v == 0.21  # command within reach is met
    v, _ = rate_limit(0.0, 0.0, -0.5, 0.0, 0.1, LIM)
    assert v == pytest.approx(-0.03, abs=1e-15)


def test_decel_limit_and_sign_change() -> None:
    v, _ = rate_limit(0.5, 0.0, 0.0, 0.0, 0.1, LIM)
    assert v == pytest.approx(0.44, abs=1e-15)
    v, _ = rate_limit(-0.5, 0.0, -0.1, 0.0, 0.1, LIM)
    assert v == pytest.approx(-0.44, abs=1e-15)
    v, _ = rate_limit(0.3, 0.0, -0.3, 0.0, 0.1, LIM)
    assert v == pytest.approx(0.24, abs=1e-15)  # decel applies through a reversal
    # 0.02 m/s: 1/30 s decelerating to 0, then 2/30 s accelerating at 0.3 -> -0.02
    v, _ = rate_limit(0.02, 0.0, -0.3, 0.0, 0.1, LIM)
    assert v == pytest.approx(-0.02, abs=1e-12)


def test_rotational_limit_both_ways() -> None:
    _, w = rate_limit(0.0, 1.0, 0.0, -1.0, 0.1, LIM)
    assert w == pytest.approx(1.0 - 0.174, abs=1e-15)
    _, w = rate_limit(0.0, -0.1, 0.0, -1.0, 0.1, LIM)
    assert w == pytest.approx(-0.274, abs=1e-15)


@pytest.mark.parametrize(("v", "w"), [(0.5, 1.0), (0.4, -0.3), (-0.3, 1.7), (0.6, 0.0)])
def test_exact_arc_matches_fine_euler(v: float, w: float) -> None:
    x0, y0, th0, dt = 1.0, -2.0, 0.7, 1.0
    n = 2_000_000
    h = dt / n
    th = th0 + w * h * np.arange(n)
    xe = x0 + v * h * np.cos(th).sum()
    ye = y0 + v * h * np.sin(th).sum()
    x, y, t = unicycle_step(x0, y0, th0, v, w, dt)
    assert x == pytest.approx(xe, abs=1e-6)
    assert y == pytest.approx(ye, abs=1e-6)
    assert t == pytest.approx(th0 + w * dt, abs=1e-12)


def test_full_circle_returns_to_start() -> None:
    x, y, t = unicycle_step(0.5, 0.5, 0.3, 0.4, 1.0, 2 * math.pi)
    assert (x, y) == pytest.approx((0.5, 0.5), abs=1e-12)
    assert t == pytest.approx(0.3, abs=1e-12)
    pose = (0.5, 0.5, 0.3)
    for _ in range(100):
        pose = unicycle_step(*pose, 0.4, 1.0, 2 * math.pi / 100)
    assert pose == pytest.approx((0.5, 0.5, 0.3), abs=1e-9)
    # half circle: diameter 2 v / w to the left of the heading
    x, y, _ = unicycle_step(0.0, 0.0, 0.0, 0.4, 1.0, math.pi)
    assert (x, y) == pytest.approx((0.0, 0.8), abs=1e-12)


def test_straight_line_and_wrap() -> None:
    assert unicycle_step(0.0, 0.0, math.pi / 2, 1.0, 0.0, 2.0) == pytest.approx((0.0, 2.0, math.pi / 2))
    _, _, t = unicycle_step(0.0, 0.0, 3.0, 0.0, 1.0, 1.0)
    assert t == pytest.approx(4.0 - 2 * math.pi)
