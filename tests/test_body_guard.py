"""The follower's body guard: the centre closes on a remembered echo no faster than the gap allows."""

from __future__ import annotations

import numpy as np

from agents.safety import BODY_MARGIN_M, BODY_TAU_S, body_guard


def test_driving_at_a_point_is_slowed_to_the_room_left_and_stopped_at_the_margin() -> None:
    mx, my = np.array([1.0]), np.array([0.0])
    assert body_guard(0.4, 0.0, 0.0, 0.0, mx, my, 0.25) == 0.4  # far: untouched
    d = 0.25 + BODY_MARGIN_M + 0.02
    v = body_guard(0.4, 1.0 - d, 0.0, 0.0, mx, my, 0.25)
    assert abs(v - 0.02 / BODY_TAU_S) < 1e-9
    assert abs(body_guard(0.4, 1.0 - 0.25 - BODY_MARGIN_M, 0.0, 0.0, mx, my, 0.25)) < 1e-9


def test_driving_away_or_past_is_not_limited() -> None:
    """A jamb beside the body (abeam) or behind it does not slow the robot driving on; backing toward
    the point behind does, to the room left (0.02 m beyond the margin)."""
    mx, my = np.array([0.0, -0.3]), np.array([0.29, 0.0])
    assert body_guard(0.4, 0.0, 0.0, 0.0, mx, my, 0.25) == 0.4
    assert abs(body_guard(-0.2, 0.0, 0.0, 0.0, mx, my, 0.25) + 0.02 / BODY_TAU_S) < 1e-9
