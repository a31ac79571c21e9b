"""Tests of world.sonar against hand-computed P3-DX ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import SonarParams
from schemas.messages import Circle, Segment
from world.geometry import ObstacleSet
from world.sonar import P3DX_SONAR, noise_rng, sonar_ranges

PARAMS = SonarParams()
NONE = np.zeros((0, 2))
WALL_X2 = ObstacleSet.from_map(segments=[Segment(x1_m=2.0, y1_m=-10.0, x2_m=2.0, y2_m=10.0)])


def test_layout() -> None:
    assert len(P3DX_SONAR) == 16
    assert P3DX_SONAR[3] == pytest.approx((0.166, 0.027, math.radians(10)))
    assert P3DX_SONAR[11] == pytest.approx((-0.255, -0.027, math.radians(-170)))
    assert P3DX_SONAR[15] == pytest.approx((-0.157, 0.136, math.radians(90)))


def test_wall_ahead() -> None:
    r = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, PARAMS, None)
    assert len(r) == 16
    assert r[3] == pytest.approx((2 - 0.166) / math.cos(math.radians(10)), abs=1e-12)
    assert r[4] == pytest.approx(r[3], abs=1e-12)
    assert r[1] == pytest.approx((2 - 0.114) / math.cos(math.radians(50)), abs=1e-12)
    assert r[0] == 5.0
    assert r[7] == 5.0
    assert all(x == 5.0 for x in r[8:])


def test_rotated_robot_sees_wall_with_rear_ring() -> None:
    r = sonar_ranges(0.0, 0.0, math.pi, WALL_X2, NONE, 0.25, PARAMS, None)
    # transducer 11 axis -170 deg + 180 = 10 deg; it sits at x = +0.255 in the world
    assert r[11] == pytest.approx((2 - 0.255) / math.cos(math.radians(10)), abs=1e-12)
    assert r[3] == 5.0


def test_circle_left_hits_transducer_0() -> None:
    obs = ObstacleSet.from_map(circles=[Circle(x_m=0.069, y_m=2.0, r_m=0.3)])
    r = sonar_ranges(0.0, 0.0, 0.0, obs, NONE, 0.25, PARAMS, None)
    assert r[0] == pytest.approx(2.0 - 0.3 - 0.136, abs=1e-12)
    assert r[3] == 5.0
    assert r[7] == 5.0


def test_other_robot_is_a_circle() -> None:
    a = math.radians(10)
    others = np.array([[0.166 + 3.0 * math.cos(a), 0.027 + 3.0 * math.sin(a)]])
    r = sonar_ranges(0.0, 0.0, 0.0, ObstacleSet.from_map(), others, 0.25, PARAMS, None)
    assert r[3] == pytest.approx(3.0 - 0.25, abs=1e-12)
    assert r[4] == 5.0  # the -10 deg axis passes 0.52 m from its centre


def test_no_echo_is_max_range() -> None:
    r = sonar_ranges(0.0, 0.0, 0.0, ObstacleSet.from_map(), NONE, 0.25, PARAMS, None)
    assert r == (5.0,) * 16
    far = ObstacleSet.from_map(segments=[Segment(x1_m=6.0, y1_m=-10.0, x2_m=6.0, y2_m=10.0)])
    assert sonar_ranges(0.0, 0.0, 0.0, far, NONE, 0.25, PARAMS, None)[3] == 5.0


def test_short_ranges_clip_to_min() -> None:
    near = ObstacleSet.from_map(segments=[Segment(x1_m=0.2, y1_m=-1.0, x2_m=0.2, y2_m=1.0)])
    r = sonar_ranges(0.0, 0.0, 0.0, near, NONE, 0.25, PARAMS, None)
    assert (0.2 - 0.166) / math.cos(math.radians(10)) < 0.1
    assert r[3] == 0.1
    assert r[4] == 0.1


def test_noise_seeded_keyed_and_only_on_echoes() -> None:
    p = SonarParams(noise_std_m=0.05)
    a = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, noise_rng(7, 1, 42))
    b = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, noise_rng(7, 1, 42))
    c = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, noise_rng(7, 1, 43))
    d = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, noise_rng(7, 2, 42))
    clean = sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, None)
    assert a == b
    assert a != c
    assert a != d
    assert a[3] != clean[3]
    assert abs(a[3] - clean[3]) < 0.3
    assert all(x == 5.0 for x in a[8:])  # no echo stays exact
    # call order does not matter: the generator is keyed, not shared
    _ = noise_rng(7, 1, 41).normal(size=100)
    assert sonar_ranges(0.0, 0.0, 0.0, WALL_X2, NONE, 0.25, p, noise_rng(7, 1, 42)) == a
