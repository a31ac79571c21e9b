"""Tests of world.kinematics: exact unicycle motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from world.kinematics import unicycle_step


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
