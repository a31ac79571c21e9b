"""Tests of fleetmath.drive: the one saturation and rate limiter that world and agents share."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetmath.drive import rate_limit, saturate
from schemas.config import DriveLimits

LIM = DriveLimits()
VW = (LIM.v_max_mps, LIM.w_max_radps)


def test_saturate_keeps_ratio() -> None:
    v, w = saturate(1.5, 1.0, *VW)
    assert v == pytest.approx(0.75)
    assert v / w == pytest.approx(1.5)
    v, w = saturate(0.5, -4.0, *VW)
    assert w == pytest.approx(-LIM.w_max_radps)
    assert v / w == pytest.approx(0.5 / -4.0)
    assert saturate(0.3, 0.2, *VW) == (0.3, 0.2)
    assert saturate(-2.0, 0.0, *VW) == (-0.75, 0.0)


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


def test_saturation_keeps_direction() -> None:
    assert saturate(1.5, 0.5, 0.75, 1.745) == pytest.approx((0.75, 0.25))
    assert saturate(0.3, -3.49, 0.75, 1.745) == pytest.approx((0.15, -1.745))
    assert saturate(0.2, 0.1, 0.75, 1.745) == (0.2, 0.1)


def test_rate_limit_rules() -> None:
    lim = DriveLimits()
    assert rate_limit(0.0, 0.0, 0.5, 1.0, 0.1, lim) == pytest.approx((0.03, 0.174))
    assert rate_limit(0.5, 0.0, 0.0, -1.0, 0.1, lim) == pytest.approx((0.44, -0.174))
    assert rate_limit(0.1, 0.0, -0.5, 0.0, 0.1, lim) == pytest.approx((0.04, 0.0))  # sign change: decel
    assert rate_limit(-0.2, 0.0, -0.5, 0.0, 0.1, lim) == pytest.approx((-0.23, 0.0))  # growing backwards
    assert rate_limit(0.2, 0.1, 0.21, 0.12, 0.1, lim) == pytest.approx((0.21, 0.12))


speed = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False, allow_subnormal=False)
turn = st.floats(min_value=-4.0, max_value=4.0, allow_nan=False, allow_subnormal=False)
prev_v = st.floats(min_value=-0.75, max_value=0.75, allow_nan=False, allow_subnormal=False)
prev_w = st.floats(min_value=-1.75, max_value=1.75, allow_nan=False, allow_subnormal=False)


def _agent_sends(vp: float, wp: float, v: float, w: float, dt: float, lim: DriveLimits) -> tuple[float, float]:
    """What the leader and follower cores do to a raw command before they send it."""
    return rate_limit(vp, wp, *saturate(v, w, lim.v_max_mps, lim.w_max_radps), dt, lim)


def _world_executes(vp: float, wp: float, cmd: tuple[float, float], dt: float, lim: DriveLimits) -> tuple[float, float]:
    """What world.sim does to a received command (world.sim._limited)."""
    return rate_limit(vp, wp, *saturate(cmd[0], cmd[1], lim.v_max_mps, lim.w_max_radps), dt, lim)


@settings(max_examples=3000, deadline=None)
@given(vp=prev_v, wp=prev_w, v=speed, w=turn, dt=st.sampled_from([0.05, 0.1, 0.2]))
def test_world_executes_exactly_what_an_agent_sent(vp: float, wp: float, v: float, w: float, dt: float) -> None:
    # The followers feed the leader's executed (v, w) forward, and the leader predicts its own
    # motion from what it sent: both need world(agent(cmd)) == agent(cmd), bit for bit.
    sent = _agent_sends(vp, wp, v, w, dt, LIM)
    assert _world_executes(vp, wp, sent, dt, LIM) == sent
    assert abs(sent[0]) <= LIM.v_max_mps and abs(sent[1]) <= LIM.w_max_radps


@settings(max_examples=2000, deadline=None)
@given(v=speed, w=turn)
def test_saturate_is_idempotent_and_within_limits(v: float, w: float) -> None:
    s = saturate(v, w, *VW)
    assert saturate(*s, *VW) == s
    assert abs(s[0]) <= VW[0] and abs(s[1]) <= VW[1]
    if s != (v, w):  # scaled: the curvature is kept
        assert math.isclose(s[0] * w, s[1] * v, rel_tol=1e-12, abs_tol=1e-15)


@settings(max_examples=2000, deadline=None)
@given(vp=prev_v, v=speed)
def test_sign_change_passes_through_zero_at_decel_then_accel(vp: float, v: float) -> None:
    out, _ = rate_limit(vp, 0.0, v, 0.0, 0.1, LIM)
    if vp * v < 0.0:  # a reversal never beats decelerating to 0 and accelerating the rest
        t_zero = abs(vp) / LIM.decel_mps2
        bound = abs(vp) - LIM.decel_mps2 * 0.1 if t_zero >= 0.1 else LIM.accel_mps2 * (0.1 - t_zero)
        assert abs(out) <= abs(bound) + 1e-12
    assert abs(out - vp) <= max(LIM.accel_mps2, LIM.decel_mps2) * 0.1 + 1e-12
