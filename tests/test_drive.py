"""Tests of fleetmath.drive: the one saturation and rate limiter that world and agents share."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleetmath.drive import command, delay_ticks, execute, ideal, quantise, rate_limit, saturate
from schemas.config import DriveLimits

DEFAULT = DriveLimits()  # MobileSim-like: instant reversal, ARCOS quantisation, 0.3 s delay
LIM = ideal(DEFAULT)  # ramp through zero, no quantisation (the first wave's model)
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
    lim = LIM
    assert rate_limit(0.0, 0.0, 0.5, 1.0, 0.1, lim) == pytest.approx((0.03, 0.174))
    assert rate_limit(0.5, 0.0, 0.0, -1.0, 0.1, lim) == pytest.approx((0.44, -0.174))
    assert rate_limit(0.1, 0.0, -0.5, 0.0, 0.1, lim) == pytest.approx((0.04, 0.0))  # sign change: decel
    assert rate_limit(-0.2, 0.0, -0.5, 0.0, 0.1, lim) == pytest.approx((-0.23, 0.0))  # growing backwards
    assert rate_limit(0.2, 0.1, 0.21, 0.12, 0.1, lim) == pytest.approx((0.21, 0.12))


speed = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False, allow_subnormal=False)
turn = st.floats(min_value=-4.0, max_value=4.0, allow_nan=False, allow_subnormal=False)
prev_v = st.floats(min_value=-0.75, max_value=0.75, allow_nan=False, allow_subnormal=False)
prev_w = st.floats(min_value=-1.75, max_value=1.75, allow_nan=False, allow_subnormal=False)


grid_v = st.integers(min_value=-750, max_value=750).map(lambda k: k / 1000.0)
grid_w = st.integers(min_value=-100, max_value=100).map(math.radians)


@settings(max_examples=3000, deadline=None)
@given(vp=prev_v, wp=prev_w, v=speed, w=turn, dt=st.sampled_from([0.05, 0.1, 0.2]))
def test_world_executes_exactly_what_an_agent_sent(vp: float, wp: float, v: float, w: float, dt: float) -> None:
    # The followers feed the leader's executed (v, w) forward, and every agent predicts its own
    # motion from what it sent: both need world(agent(cmd)) == agent(cmd), bit for bit.
    sent = command(vp, wp, v, w, dt, LIM)
    assert sent == rate_limit(vp, wp, *saturate(v, w, LIM.v_max_mps, LIM.w_max_radps), dt, LIM)
    assert execute(vp, wp, *sent, dt, LIM) == sent
    assert abs(sent[0]) <= LIM.v_max_mps and abs(sent[1]) <= LIM.w_max_radps


@settings(max_examples=3000, deadline=None)
@given(vp=grid_v, wp=grid_w, v=speed, w=turn, dt=st.sampled_from([0.05, 0.1, 0.2]))
def test_world_executes_exactly_what_an_agent_sent_on_the_arcos_grid(
    vp: float, wp: float, v: float, w: float, dt: float
) -> None:
    # The default model: quantised to whole mm/s and deg/s, instant reversal. The agent's command
    # (from its previous, on-grid command) is on the grid and within reach, so the world's
    # saturation, quantisation and rate limit leave it as it is.
    sent = command(vp, wp, v, w, dt, DEFAULT)
    assert execute(vp, wp, *sent, dt, DEFAULT) == sent
    assert quantise(*sent, DEFAULT) == sent
    assert round(sent[0] * 1000.0) / 1000.0 == sent[0]
    assert math.radians(round(math.degrees(sent[1]))) == sent[1]
    assert abs(sent[0]) <= DEFAULT.v_max_mps and abs(sent[1]) <= DEFAULT.w_max_radps
    raw = rate_limit(vp, wp, *saturate(v, w, DEFAULT.v_max_mps, DEFAULT.w_max_radps), dt, DEFAULT)
    assert abs(sent[0] - raw[0]) <= 0.001 + 1e-12  # at most one grid step from the exact command
    assert abs(sent[1] - raw[1]) <= math.radians(1.0) + 1e-12


def test_instant_reversal_as_mobilesim() -> None:
    # MobileSim 0.9.8: RVEL +60 -> -60 deg/s within one SIP (no ramp through zero)
    w60 = math.radians(60.0)
    assert rate_limit(0.0, w60, 0.0, -w60, 0.1, DEFAULT)[1] == -w60
    assert rate_limit(0.0, w60, 0.0, -w60, 0.1, LIM)[1] == pytest.approx(w60 - 0.174)  # the ramp
    assert rate_limit(0.3, 0.0, -0.3, 0.0, 0.1, DEFAULT)[0] == -0.3
    # same sign, or to zero: the acceleration limits hold
    assert rate_limit(0.0, w60, 0.0, 0.0, 0.1, DEFAULT)[1] == pytest.approx(w60 - 0.174)
    assert rate_limit(0.5, 0.0, 0.0, 0.0, 0.1, DEFAULT)[0] == pytest.approx(0.44)


def test_quantise_to_arcos_units() -> None:
    v, w = quantise(0.12345, math.radians(12.6), DEFAULT)
    assert v == 0.123
    assert w == math.radians(13.0)
    assert quantise(v, w, DEFAULT) == (v, w)
    assert quantise(0.12345, 0.2, LIM) == (0.12345, 0.2)
    # the agent's ramp from rest stays within reach: 9.97 deg/s reachable -> 9 deg/s sent
    assert command(0.0, 0.0, 0.75, 1.0, 0.1, DEFAULT) == (0.03, math.radians(9.0))


def test_delay_in_whole_ticks() -> None:
    assert delay_ticks(DEFAULT, 0.1) == 3
    assert delay_ticks(LIM, 0.1) == 0
    assert delay_ticks(DriveLimits(delay_s=0.2), 0.1) == 2
    assert delay_ticks(DriveLimits(delay_s=0.5), 0.1) == 5
    assert delay_ticks(DriveLimits(delay_s=0.3), 0.05) == 6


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
