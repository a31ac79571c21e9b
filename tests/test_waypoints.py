"""fleetmath.waypoints: the passing rule the leader steers by and the world scores by."""

from __future__ import annotations

from fleetmath.waypoints import passed
from schemas.messages import Point

WPS = (Point(x_m=1.0, y_m=0.0), Point(x_m=1.2, y_m=0.0), Point(x_m=5.0, y_m=0.0))


def test_every_waypoint_within_the_tolerance_is_passed_in_one_call_in_order() -> None:
    assert passed(WPS, 0, 1.1, 0.0, 0.15) == 2  # the first two at once; the third is far
    assert passed(WPS, 0, 1.2, 0.0, 0.15) == 0  # the first is 0.2 away: the second is not looked at


def test_the_tolerance_is_inclusive_and_passing_starts_at_the_index() -> None:
    assert passed(WPS, 0, 1.0, 0.5, 0.5) == 1
    assert passed(WPS, 0, 1.0, 0.5000001, 0.5) == 0
    assert passed(WPS, 2, 1.0, 0.0, 0.15) == 2  # a passed waypoint is never revisited


def test_all_passed_is_the_length() -> None:
    assert passed(WPS, 2, 5.0, 0.0, 0.1) == 3
    assert passed(WPS, 3, 0.0, 0.0, 0.1) == 3
    assert passed((), 0, 0.0, 0.0, 0.1) == 0
