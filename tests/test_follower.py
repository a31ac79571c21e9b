"""Tests of agents.follower (corrected eq. 7, shell, CBF, reverse mode) and agents.geometry."""

from __future__ import annotations

import itertools
import math

import msgspec
import numpy as np
import pytest

from agents import follower
from agents.follower import (
    FollowerState,
    follower_step,
    initial_follower_state,
    slot_error,
    tracking_velocity,
)
from agents.geometry import rotate, wrap
from engine.lockstep import run_in_process
from evaluate.suites import world_of
from fleetmath.drive import ideal
from schemas.config import AgentConfig, DriveLimits, FollowerParams, Goal, LeaderParams, SonarParams
from schemas.messages import Pose, SonarScan
from tests.refsim import integrate, scan_of

BIG = ideal(DriveLimits(v_max_mps=100.0, w_max_radps=100.0, accel_mps2=1e6, decel_mps2=1e6, w_accel_radps2=1e6,
                        w_decel_radps2=1e6))
DT = 0.1
NO_ECHO = SonarScan(tick=0, t_ns=0, robot_id="f1", ranges_m=(5.0,) * 16)


def make_cfg(
    limits: DriveLimits = BIG, role: str = "follower", goal: tuple[float, float] = (0.0, 0.0), **follower: object
) -> AgentConfig:
    """Agent config with the given limits, role, goal and FollowerParams overrides."""
    return AgentConfig(
        robot_id="f1", role=role, leader_id="l", robots=("l", "f1"), dt_s=DT,
        goal=Goal(x_m=goal[0], y_m=goal[1]), robot_radius_m=0.25, limits=limits, sonar=SonarParams(),
        leader=LeaderParams(), follower=FollowerParams(**follower),
    )  # fmt: skip


def pose(x: float, y: float, th: float, v: float = 0.0, w: float = 0.0, rid: str = "x") -> Pose:
    """A Pose message for tests."""
    return Pose(tick=0, t_ns=0, robot_id=rid, x_m=x, y_m=y, theta_rad=th, v_mps=v, w_radps=w)





def run_tracking(k: float, w_leader: float, o: tuple[float, float], n: int = 31) -> list[float]:
    """Leader on a line/arc at 0.4 m/s, follower h 0.6 m off its slot: slot errors per tick."""
    cfg = make_cfg(k1_ps=k, k2_ps=k, shell=False, cbf=False)
    xl = yl = tl = 0.0
    th = 0.5
    hx, hy = o[0] + 0.6 * math.cos(2.0), o[1] + 0.6 * math.sin(2.0)
    x, y = hx - 0.2 * math.cos(th), hy - 0.2 * math.sin(th)
    st, errs = initial_follower_state(), []
    for i in range(n):
        lp, own = pose(xl, yl, tl, 0.4, w_leader), pose(x, y, th)
        errs.append(slot_error(own, lp, o[0], o[1], 0.2))
        st, v, w, _ = follower_step(st, i * DT, DT, own, lp, (lp,), NO_ECHO, (o[0], o[1], 0.0, 0.0), cfg)
        x, y, th = integrate(x, y, th, v, w, DT)
        xl, yl, tl = integrate(xl, yl, tl, 0.4, w_leader, DT)
    return errs


@pytest.mark.parametrize(("w_leader", "o"), [(0.0, (-1.0, 0.0)), (0.15, (-0.707, 0.707)), (-0.2, (-0.866, -0.5))])
@pytest.mark.parametrize("k", [0.5, 1.0, 2.0])
def test_slot_error_decays_with_rate_k(k: float, w_leader: float, o: tuple[float, float]) -> None:
    errs = run_tracking(k, w_leader, o)
    assert errs[0] == pytest.approx(0.6, abs=1e-9)
    for t in (1, 2, 3):
        rate = -math.log(errs[10 * t] / errs[0]) / t
        # ZOH at 0.1 s: the discrete rate is about -ln(1 - k dt)/dt (+5 % at k = 1, +12 % at k = 2),
        # and at k = 2, t = 3 s the 2 mm error feels the O(dt^2) ZOH residue of the arc.
        assert 0.92 * k < rate < 1.15 * k, (t, rate)


def test_error_converges_to_zero_on_arc() -> None:
    errs = run_tracking(1.0, 0.15, (-0.707, 0.707), n=150)
    assert errs[-1] < 1e-4


def test_moving_slot_feedforward() -> None:
    """A slot sliding in the leader frame (odot fed forward) is tracked with ~0 error; without the
    feed-forward the lag is |odot| / k."""
    cfg = make_cfg(shell=False, cbf=False)
    od = (0.0, 0.2)
    for ff, lo, hi in ((1.0, 0.0, 1e-3), (0.0, 0.19, 0.21)):
        x, y, th, xl, tl, wl = -1.2, 0.0, 0.0, 0.0, 0.0, 0.1
        st, yl = initial_follower_state(), 0.0
        for i in range(100):
            o = (-1.0, od[1] * i * DT)
            lp, own = pose(xl, yl, tl, 0.3, wl), pose(x, y, th)
            err = slot_error(own, lp, *o, 0.2)
            st, v, w, _ = follower_step(st, i * DT, DT, own, lp, (lp,), NO_ECHO, (*o, 0.0, ff * od[1]), cfg)
            x, y, th = integrate(x, y, th, v, w, DT)
            xl, yl, tl = integrate(xl, yl, tl, 0.3, wl, DT)
        assert lo <= err <= hi


def test_lateral_error_sign_turns_toward_slot() -> None:
    """e_y > 0 (slot on the follower's left) must give w > 0; e_y < 0 gives w < 0 (the +k2 sign)."""
    cfg = make_cfg(shell=False, cbf=False)
    lp = pose(0.0, 0.0, 0.0)  # leader at rest
    for side in (1.0, -1.0):
        own = pose(-1.2, -0.5 * side, 0.0)  # h at (-1.0, -0.5 side): slot (-1, 0) lies to its side
        slot = (-1.0, 0.0, 0.0, 0.0)
        _, v, w, _ = follower_step(initial_follower_state(), 0.0, DT, own, lp, (lp,), NO_ECHO, slot, cfg)
        assert w * side > 0.0
        assert w == pytest.approx(side * 1.0 * 0.5 / 0.2)
        assert v == pytest.approx(0.0, abs=1e-12)


def test_feedforward_matches_component_form() -> None:
    """Vector form equals docs/CONTROL.md 2.3 component form (with rho_d, phi_d from the slot)."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        xl, yl, tl, vl, wl, xf, yf, tf = rng.uniform(-2, 2, 8)
        o = tuple(rng.uniform(-2, 1, 2))
        k1, k2, ell = 0.7, 1.3, 0.2
        ux, uy = tracking_velocity(pose(xf, yf, tf), pose(xl, yl, tl, vl, wl), o, (0.0, 0.0), ell, k1, k2)
        v = ux * math.cos(tf) + uy * math.sin(tf)
        w = (uy * math.cos(tf) - ux * math.sin(tf)) / ell
        rho_d, phi_d = math.hypot(*o), math.atan2(-o[1], -o[0])
        psi = wrap(tl - tf)
        hx, hy = xf + ell * math.cos(tf), yf + ell * math.sin(tf)
        rho, beta = math.hypot(xl - hx, yl - hy), wrap(math.atan2(yl - hy, xl - hx) - tf)
        ex = rho * math.cos(beta) - rho_d * math.cos(phi_d + psi)
        ey = rho * math.sin(beta) - rho_d * math.sin(phi_d + psi)
        v_ref = vl * math.cos(psi) + rho_d * wl * math.sin(phi_d + psi) + k1 * ex
        w_ref = (vl * math.sin(psi) - rho_d * wl * math.cos(phi_d + psi) + k2 * ey) / ell
        assert v == pytest.approx(v_ref, abs=1e-9)
        assert w == pytest.approx(w_ref, abs=1e-9)


def test_follower_saturation_keeps_direction() -> None:
    # Through the controller: a far slot saturates, the (v, w) direction is kept.
    own, lp = pose(-4.0, 3.0, 0.3), pose(0.0, 0.0, 0.0, 0.4, 0.1)
    args = (0.0, DT, own, lp, (lp,), NO_ECHO, (-1.0, 0.0, 0.0, 0.0))
    _, v0, w0, _ = follower_step(initial_follower_state(), *args, make_cfg(shell=False, cbf=False))
    lim = ideal(DriveLimits(accel_mps2=1e6, decel_mps2=1e6, w_accel_radps2=1e6, w_decel_radps2=1e6))
    _, v1, w1, _ = follower_step(initial_follower_state(), *args, make_cfg(lim, shell=False, cbf=False))
    assert max(abs(v1) / lim.v_max_mps, abs(w1) / lim.w_max_radps) == pytest.approx(1.0)
    assert math.atan2(w1, v1) == pytest.approx(math.atan2(w0, v0))


def test_wrap_and_rotate() -> None:
    assert wrap(math.pi) == math.pi
    assert wrap(-math.pi) == math.pi
    assert wrap(3 * math.pi) == math.pi
    assert wrap(-0.5 - 4 * math.pi) == pytest.approx(-0.5)
    assert rotate(1.0, 0.0, math.pi / 2) == pytest.approx((0.0, 1.0))


def test_follower_respects_rate_limits() -> None:
    lim = ideal(DriveLimits())
    cfg = make_cfg(lim, shell=False, cbf=False)
    x, y, th, xl = -4.0, 2.0, 2.5, 0.0
    st = initial_follower_state()
    vp = wp = 0.0
    for i in range(100):
        lp = pose(xl, 0.0, 0.0, 0.3, 0.0)
        st, v, w, _ = follower_step(st, i * DT, DT, pose(x, y, th), lp, (lp,), NO_ECHO, (-1.0, 0.0, 0.0, 0.0), cfg)
        grow = abs(v) > abs(vp) and v * vp >= 0
        assert abs(v - vp) <= (lim.accel_mps2 if grow else lim.decel_mps2) * DT + 1e-12
        assert abs(w - wp) <= lim.w_accel_radps2 * DT + 1e-12
        assert abs(v) <= lim.v_max_mps + 1e-12
        assert abs(w) <= lim.w_max_radps + 1e-12
        vp, wp = v, w
        x, y, th = integrate(x, y, th, v, w, DT)
        xl += 0.3 * DT


def _fields(st: FollowerState) -> list[object]:
    return [np.array(getattr(st, f)).tolist() for f in st.__struct_fields__]


def test_purity_and_determinism() -> None:
    cfg = make_cfg(ideal(DriveLimits()))
    circles = [(1.0, 0.4, 0.3)]
    st = initial_follower_state()
    lp, own = pose(1.5, 1.0, 0.2, 0.3, 0.1, "l"), pose(0.0, 0.0, 0.1, 0.2, 0.0)
    args = (1.0, DT, own, lp, (lp,), scan_of(0.0, 0.0, 0.1, circles), (-0.8, 1.0, 0.0, 0.0), cfg)
    st1, *_ = follower_step(st, *args)
    before = _fields(st1)
    st2a, *out2a = follower_step(st1, *args)
    st2b, *out2b = follower_step(st1, *args)
    assert _fields(st1) == before  # input state unchanged
    assert out2a == out2b
    assert _fields(st2a) == _fields(st2b)
    assert not st2a.memory.flags.writeable
    assert st2a.memory.shape[1] > st1.memory.shape[1] > 0


def _run_reverse(reverse_mode: bool) -> float:
    """Leader backs up at 0.3 m/s for 15 s; returns the max |psi| after the switch-over [rad]."""
    cfg = make_cfg(ideal(DriveLimits()), reverse_mode=reverse_mode, shell=False, cbf=False)
    o = (-0.707, 0.707)
    xl, yl, tl = 0.0, 0.0, 0.0
    x, y, th = o[0] - 0.2, o[1], 0.1  # a small heading perturbation
    st, vl, worst = initial_follower_state(), 0.0, 0.0
    for i in range(200):
        vl = max(vl - 0.06, -0.3)
        lp = pose(xl, yl, tl, vl, 0.0)
        st, v, w, info = follower_step(st, i * DT, DT, pose(x, y, th), lp, (lp,), NO_ECHO, (*o, 0.0, 0.0), cfg)
        if i > 50:
            worst = max(worst, abs(wrap(tl - th)))
            assert info.behaviour == ("reverse" if reverse_mode else "follow")
        x, y, th = integrate(x, y, th, v, w, DT)
        xl, yl, tl = integrate(xl, yl, tl, vl, 0.0, DT)
    return worst


def test_reverse_mode_keeps_heading() -> None:
    assert _run_reverse(True) < math.radians(15.0)
    assert _run_reverse(False) > math.radians(90.0)


def _run_post(shell: bool, cbf: bool, delta: float) -> tuple[float, float, set[str]]:
    """exp5-like: leader straight at 0.3 m/s, slot (-0.8, +1.0), a 0.3 m post on the slot path.

    Returns (min hull clearance to the post [m], final slot error [m], behaviours seen).
    """
    cfg = make_cfg(ideal(DriveLimits()), shell=shell, cbf=cbf)
    post = (4.0, 1.0 + delta, 0.3)
    o = (-0.8, 1.0)
    xl = 0.0
    x, y, th = o[0] - 0.2, o[1], 0.0
    st, clear, seen = initial_follower_state(), math.inf, set()
    err = math.inf
    for i in range(450):
        lp = pose(xl, 0.0, 0.0, 0.3, 0.0, "l")
        scan = scan_of(x, y, th, [post, (xl, 0.0, 0.25)])
        st, v, w, info = follower_step(st, i * DT, DT, pose(x, y, th), lp, (lp,), scan, (*o, 0.0, 0.0), cfg)
        seen.add(info.behaviour)
        err = info.formation_error_m
        x, y, th = integrate(x, y, th, v, w, DT)
        xl += 0.3 * DT
        clear = min(clear, math.hypot(x - post[0], y - post[1]) - post[2] - 0.25)
    return clear, err, seen


@pytest.mark.parametrize("delta", [-0.2, 0.0, 0.2])
def test_shell_and_cbf_avoid_post_on_slot_path(delta: float) -> None:
    clear, err, seen = _run_post(True, True, delta)
    assert clear > 0.1
    assert err < 0.03  # back in its slot after the pass
    assert "filter" in seen


def test_without_protection_the_follower_hits_the_post() -> None:
    clear, _, seen = _run_post(False, False, 0.0)
    assert clear < 0.0
    assert seen == {"follow"}


def test_cbf_keeps_distance_to_robot_standing_in_slot() -> None:
    """A robot parked at the slot: the h-point must stay about D_rob away from its centre."""
    cfg = make_cfg(ideal(DriveLimits()), shell=False)
    lp, blocker = pose(0.0, 0.0, 0.0, 0.0, 0.0, "l"), pose(-1.0, 0.0, 0.0, 0.0, 0.0, "b")
    x, y, th = -3.2, 0.0, 0.0
    st, closest = initial_follower_state(), math.inf
    for i in range(300):
        own = pose(x, y, th)
        st, v, w, info = follower_step(st, i * DT, DT, own, lp, (lp, blocker), NO_ECHO, (-1.0, 0.0, 0.0, 0.0), cfg)
        x, y, th = integrate(x, y, th, v, w, DT)
        closest = min(closest, math.hypot(x + 0.2 * math.cos(th) + 1.0, y + 0.2 * math.sin(th)))
    assert closest > 0.75 - 0.03
    assert info.filter_active
    assert info.behaviour == "filter"
    assert info.formation_error_m > 0.7


def test_shell_shift_is_rate_limited_and_released() -> None:
    """A robot intruding into the shell shifts the slot at <= 60 deg/s, and the shift decays after."""
    cfg = make_cfg(ideal(DriveLimits()), cbf=False)
    lp = pose(0.0, 0.0, 0.0, 0.0, 0.0, "l")
    own = pose(-0.8 - 0.2, 1.0, 0.0)
    intruder = pose(-0.6, 1.3, 0.0, 0.0, 0.0, "b")  # hull 0.25 m from the follower centre
    st, prev = initial_follower_state(), 0.0
    for i in range(30):
        st, *_, info = follower_step(st, i * DT, DT, own, lp, (lp, intruder), NO_ECHO, (-0.8, 1.0, 0.0, 0.0), cfg)
        assert abs(st.shell_shift_rad - prev) <= math.radians(60.0) * DT + 1e-12
        prev = st.shell_shift_rad
        assert info.shell_active
        assert info.behaviour == "shell"
        assert st.shell_sign != 0
    # Intruder front-left of the follower (gamma > phi_d): the slot moves to the right (phi_d grows).
    assert st.shell_shift_rad > 0.0
    c = 0.6 - (math.hypot(0.4, 0.3) - 0.25)
    rho_d = math.hypot(0.8, 1.0)
    assert st.shell_shift_rad == pytest.approx(math.acos(1 - c * c / (2 * rho_d * rho_d)))
    for i in range(30, 60):
        st, *_, info = follower_step(st, i * DT, DT, own, lp, (lp,), NO_ECHO, (-0.8, 1.0, 0.0, 0.0), cfg)
    assert st.shell_shift_rad == 0.0
    assert st.shell_sign == 0
    assert not info.shell_active


def test_slot_error_helper() -> None:
    lp = pose(1.0, 2.0, math.pi / 2)
    # Slot (-1, 0.5) in the leader frame -> world (1 - 0.5, 2 - 1) = (0.5, 1.0).
    assert slot_error(pose(0.5 - 0.2, 1.0, 0.0), lp, -1.0, 0.5, 0.2) == pytest.approx(0.0, abs=1e-12)
    assert slot_error(pose(0.5, 1.0, 0.0), lp, -1.0, 0.5, 0.2) == pytest.approx(0.2)


def test_diamond_through_post_field_with_leader() -> None:
    """exp6-like full system: APF leader + 3 followers (shell + CBF), sonar sees posts and robots."""
    from agents.leader import initial_leader_state, leader_step
    from fleetmath.formations import slot_offsets

    posts = [(3.0, 0.3, 0.4), (5.5, -0.5, 0.5), (7.5, 0.6, 0.4)]
    lcfg = make_cfg(ideal(DriveLimits()), role="leader", goal=(10.0, 0.0))
    lcfg = msgspec.structs.replace(lcfg, leader=msgspec.structs.replace(lcfg.leader, planner=False))  # the paper's APF
    fcfg = make_cfg(ideal(DriveLimits()))
    slots = slot_offsets("diamond", 4, 1.0)
    p = [(0.0, 0.0, 0.0)] + [(o[0] - 0.2, o[1], 0.0) for o in slots]
    vw = [(0.0, 0.0)] * 4
    ls, fs = initial_leader_state(), [initial_follower_state() for _ in slots]
    clear = centre = math.inf
    t_done, errs = None, [0.0] * 3
    for i in range(700):
        poses = [pose(*p[k], *vw[k], rid=f"r{k}") for k in range(4)]

        def scan(k: int, poses: list[Pose] = poses, p: list[tuple[float, float, float]] = p) -> SonarScan:
            return scan_of(*p[k], posts + [(q.x_m, q.y_m, 0.25) for j, q in enumerate(poses) if j != k])

        ls, v, w, li = leader_step(ls, i * DT, DT, poses[0], scan(0), slots, lcfg, tuple(poses[1:]))
        vw = [(v, w)]
        for k, o in enumerate(slots):
            others = tuple(q for j, q in enumerate(poses) if j != k + 1)
            fs[k], fv, fw, info = follower_step(fs[k], i * DT, DT, poses[k + 1], poses[0], others, scan(k + 1),
                                                (*o, 0.0, 0.0), fcfg)  # fmt: skip
            vw.append((fv, fw))
            errs[k] = info.formation_error_m
        p = [integrate(*p[k], *vw[k], DT) for k in range(4)]
        clear = min([clear] + [math.hypot(q[0] - cx, q[1] - cy) - r - 0.25 for q in p[1:] for cx, cy, r in posts])
        centre = min([centre] + [math.hypot(p[a][0] - p[b][0], p[a][1] - p[b][1]) for a in range(4) for b in range(a)])
        if li.behaviour == "done" and t_done is None:
            t_done = i * DT
    assert t_done is not None
    assert t_done < 60.0
    assert clear > 0.1  # no follower touches a post
    assert centre > 0.7  # no two robots come close (2R = 0.5)
    assert max(errs) < 0.02  # everyone back in its slot at the end


def test_filter_works_on_an_achievable_nominal_velocity() -> None:
    """Far behind its slot the follower's k e is several m/s. It is limited to |u_h| <= v_max
    before the CBF: through a corridor mouth (many wall points both sides) the follower then
    drives straight in at the filter's speed instead of spinning on a huge projected velocity."""
    from tests.refsim import scan_of as scan_walls

    walls = [(6.0, 0.85, 10.0, 0.85), (6.0, -0.85, 10.0, -0.85), (6.0, 0.85, 6.0, 4.0), (6.0, -0.85, 6.0, -4.0)]
    cfg = make_cfg(ideal(DriveLimits()))
    lp = pose(12.0, 0.0, 0.0, 0.0, 0.0, "l")
    x, y, th = 3.0, 0.1, 0.0
    st, worst, seen = initial_follower_state(), 0.0, set()
    for i in range(250):
        scan = scan_walls(x, y, th, [], walls)
        st, v, w, info = follower_step(st, i * DT, DT, pose(x, y, th), lp, (lp,), scan, (-1.0, 0.0, 0.0, 0.0), cfg)
        seen.add(info.behaviour)
        x, y, th = integrate(x, y, th, v, w, DT)
        worst = max(worst, abs(th))
    assert "filter" in seen
    assert worst < math.radians(15.0)
    assert info.formation_error_m < 0.02  # through the corridor and in its slot within 25 s


@pytest.mark.parametrize(("seed", "world"), [(23, 47), (31, 5)])
@pytest.mark.parametrize("ramp", [True, False])
def test_followers_settling_at_the_goal_do_not_lock_into_a_two_tick_cycle(
        seed: int, world: int, ramp: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two goalwall worlds (a triangle of three stopping at a goal in front of the wall) where, with the
    followers free to reverse in one tick while they settle, r1 and r2 lock into a cycle of +0.6-0.7 and
    -0.6-0.7 m/s every other tick, 0.1-0.2 m off their slots, until the time runs out. Ramping through a
    reversal while settling in the open (agents/follower.py ``_settling_v``) breaks it: the formation settles."""
    if not ramp:
        monkeypatch.setattr(follower, "SETTLE_RAMP_M", 0.0)
    speeds: list[tuple[float, ...]] = []
    result = run_in_process(world_of("goalwall", seed, world).scenario,
                            on_tick=lambda run, _states: speeds.append(tuple(r.v_mps for r in run.state.robots)))
    s = result.summary
    assert s["collisions"] == 0
    last = speeds[-20:]
    flips = max(sum(a[i] * b[i] < -0.1 for a, b in itertools.pairwise(last)) for i in range(1, 3))
    if ramp:
        assert s["success"] is True, s
    else:
        assert s["success"] is False and s["end_reason"] == "duration", s
        assert flips == 19, last  # every tick of the last 2 s reverses a follower's speed (|v| about 0.6 m/s)
