"""fleetmath.shapes: the scenario's start check and the world's clearance agree to the last bit."""

from __future__ import annotations

import numpy as np

from fleetmath.shapes import box_clearance, circle_clearance, segment_clearance
from schemas.config import Obstacles, _start_clearance
from schemas.messages import Box, Circle, Segment
from world.geometry import ObstacleSet, clearance

OBSTACLES = Obstacles(
    circles=(Circle(x_m=2.0, y_m=1.0, r_m=0.4),),
    boxes=(Box(x_min_m=3.0, y_min_m=-1.0, x_max_m=4.0, y_max_m=-0.2),),
    segments=(Segment(x1_m=-1.0, y1_m=2.0, x2_m=5.0, y2_m=2.5),),
)


def test_each_shape_is_signed_distance() -> None:
    assert circle_clearance(3.0, 0.0, 0.0, 0.0, 1.0) == 2.0
    assert circle_clearance(0.5, 0.0, 0.0, 0.0, 1.0) == -0.5
    assert box_clearance(2.0, 0.5, 0.0, 0.0, 1.0, 1.0) == 1.0
    assert box_clearance(0.5, 0.4, 0.0, 0.0, 1.0, 1.0) == -0.4  # inside: minus the depth to the nearest side
    assert box_clearance(4.0, 5.0, 0.0, 0.0, 1.0, 1.0) == 5.0  # nearest the corner (1, 1): 3-4-5
    assert segment_clearance(0.5, 2.0, 0.0, 0.0, 1.0, 0.0) == 2.0
    assert segment_clearance(-3.0, 4.0, 0.0, 0.0, 1.0, 0.0) == 5.0  # beyond an end: distance to it
    assert segment_clearance(3.0, 4.0, 0.0, 0.0, 0.0, 0.0) == 5.0  # no length: a point


def test_the_start_check_sees_what_the_world_sees_to_the_last_bit() -> None:
    obs = ObstacleSet.from_map(OBSTACLES.circles, OBSTACLES.boxes, OBSTACLES.segments)
    rng = np.random.default_rng(3)
    for x, y in rng.uniform(-2.0, 6.0, size=(2000, 2)).tolist():
        assert _start_clearance(x, y, OBSTACLES) == clearance((x, y), obs)
