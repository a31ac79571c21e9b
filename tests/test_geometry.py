"""Tests of world.geometry: angle wrapping, ray casting and clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import Box, Circle, Segment
from world.geometry import ObstacleSet, clearance, clearances, ray_cast, wrap_angle


def _one_ray(obs: ObstacleSet, origin: tuple[float, float], angle: float, max_range: float = 10.0) -> float:
    o = np.array([origin], dtype=float)
    d = np.array([[math.cos(angle), math.sin(angle)]])
    return float(ray_cast(o, d, max_range, obs)[0])


@pytest.mark.parametrize(
    ("a", "expected"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (2 * math.pi + 0.5, 0.5),
        (-2 * math.pi - 0.5, -0.5),
        (7.0, 7.0 - 2 * math.pi),
    ],
)
def test_wrap_angle(a: float, expected: float) -> None:
    assert wrap_angle(a) == pytest.approx(expected, abs=1e-12)
    assert -math.pi < wrap_angle(a) <= math.pi


def test_ray_hits_circle_front_surface() -> None:
    obs = ObstacleSet.from_map(circles=[Circle(x_m=3.0, y_m=0.0, r_m=0.5)])
    assert _one_ray(obs, (0.0, 0.0), 0.0) == pytest.approx(2.5)
    # grazing off-axis hit: chord geometry
    obs2 = ObstacleSet.from_map(circles=[Circle(x_m=3.0, y_m=0.3, r_m=0.5)])
    assert _one_ray(obs2, (0.0, 0.0), 0.0) == pytest.approx(3.0 - math.sqrt(0.25 - 0.09))
    assert _one_ray(obs, (0.0, 0.0), math.pi) == math.inf  # behind
    assert _one_ray(obs, (3.0, 0.0), 1.0) == 0.0  # inside


def test_ray_segment_and_box() -> None:
    obs = ObstacleSet.from_map(
        boxes=[Box(x_min_m=1.0, y_min_m=-1.0, x_max_m=2.0, y_max_m=1.0)],
        segments=[Segment(x1_m=-3.0, y1_m=-5.0, x2_m=-3.0, y2_m=5.0)],
    )
    assert _one_ray(obs, (0.0, 0.0), 0.0) == pytest.approx(1.0)
    assert _one_ray(obs, (0.0, 0.0), math.pi) == pytest.approx(3.0)
    assert _one_ray(obs, (0.0, 0.0), math.radians(30)) == pytest.approx(1.0 / math.cos(math.radians(30)))
    assert _one_ray(obs, (1.5, 0.0), 0.0) == 0.0  # inside the box
    assert _one_ray(obs, (0.0, 0.0), math.pi / 2) == math.inf
    assert _one_ray(obs, (0.0, 0.0), 0.0, max_range=0.9) == math.inf  # beyond max range


def test_ray_cast_vectorised_matches_single_rays() -> None:
    obs = ObstacleSet.from_map(
        circles=[Circle(x_m=2.0, y_m=1.0, r_m=0.4), Circle(x_m=-1.0, y_m=-2.0, r_m=0.3)],
        boxes=[Box(x_min_m=-3.0, y_min_m=1.0, x_max_m=-2.0, y_max_m=2.0)],
        segments=[Segment(x1_m=0.0, y1_m=3.0, x2_m=3.0, y2_m=3.0)],
    )
    angles = np.linspace(-math.pi, math.pi, 73)
    o = np.zeros((len(angles), 2))
    d = np.stack((np.cos(angles), np.sin(angles)), axis=1)
    batch = ray_cast(o, d, 10.0, obs)
    singles = [_one_ray(obs, (0.0, 0.0), a) for a in angles]
    assert batch.tolist() == singles
    assert np.isfinite(batch).sum() > 5


def test_extra_circles_and_mask() -> None:
    obs = ObstacleSet.from_map()
    o = np.zeros((2, 2))
    d = np.array([[1.0, 0.0], [1.0, 0.0]])
    extra = np.array([[2.0, 0.0, 0.25]])
    mask = np.array([[True], [False]])
    out = ray_cast(o, d, 5.0, obs, extra, mask)
    assert out[0] == pytest.approx(1.75)
    assert out[1] == math.inf


def test_clearance_signs() -> None:
    obs = ObstacleSet.from_map(
        circles=[Circle(x_m=0.0, y_m=0.0, r_m=1.0)],
        boxes=[Box(x_min_m=4.0, y_min_m=0.0, x_max_m=6.0, y_max_m=2.0)],
        segments=[Segment(x1_m=-5.0, y1_m=-5.0, x2_m=-5.0, y2_m=5.0)],
    )
    assert clearance((0.0, 2.5), obs) == pytest.approx(1.5)
    assert clearance((0.0, 0.5), obs) == pytest.approx(-0.5)
    assert clearance((5.0, 1.5), obs) == pytest.approx(-0.5)  # inside box, nearest face y=2
    assert clearance((7.0, 3.0), obs) == pytest.approx(math.sqrt(2.0))  # corner
    assert clearance((3.5, 1.0), obs) == pytest.approx(0.5)
    assert clearance((-4.0, 7.0), obs) == pytest.approx(math.hypot(1.0, 2.0))  # segment end
    assert clearance((-5.0, 1.0), obs) == 0.0
    assert clearance((0.0, 0.0), ObstacleSet.from_map()) == math.inf
    pts = np.array([[0.0, 2.5], [7.0, 3.0]])
    assert clearances(pts, obs).tolist() == [clearance((0.0, 2.5), obs), clearance((7.0, 3.0), obs)]


def test_obstacle_arrays_are_read_only() -> None:
    obs = ObstacleSet.from_map(boxes=[Box(x_min_m=0.0, y_min_m=0.0, x_max_m=1.0, y_max_m=1.0)])
    assert obs.ray_segments.shape == (4, 4)
    with pytest.raises(ValueError, match="read-only"):
        obs.boxes[0, 0] = 5.0


def test_scalar_clearance_matches_vectorised() -> None:
    obs = ObstacleSet.from_map(
        circles=[Circle(x_m=1.0, y_m=1.0, r_m=0.5), Circle(x_m=-2.0, y_m=0.5, r_m=0.2)],
        boxes=[Box(x_min_m=2.0, y_min_m=-1.0, x_max_m=3.0, y_max_m=0.5)],
        segments=[
            Segment(x1_m=-3.0, y1_m=-2.0, x2_m=3.0, y2_m=-2.5),
            Segment(x1_m=0.0, y1_m=3.0, x2_m=0.0, y2_m=3.0),
        ],  # degenerate: a point
    )
    pts = np.random.default_rng(2).uniform(-4.0, 4.0, (300, 2))
    vec = clearances(pts, obs)
    for p, c in zip(pts, vec, strict=True):
        assert clearance((float(p[0]), float(p[1])), obs) == pytest.approx(c, abs=1e-12)
    assert (vec < 0).any()
    assert (vec > 1).any()
