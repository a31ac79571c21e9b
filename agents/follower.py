"""Follower controller: corrected eq. 7 on the offset point h, shell, CBF filter, reverse mode.

docs/CONTROL.md sections 2 (law), 5.1/5.3 (shell and safety filter), 2.9 (reverse mode) and 8
(per-cycle algorithm). Pure: ``follower_step(state, ...) -> (new state, v, w, info)``; the
input state is never modified (its arrays are read-only).

Delay compensation (agents/predict.py: the robot acts on a command 0.3 s late): the law, the shell
and the filter act on the states predicted for the tick at which this command will be executed,
``delay_ticks`` ahead: the follower's own pose integrated with its commands in flight, the leader
and the other robots moved on at their broadcast velocities. Sonar points are placed with the
measured pose.

Law (vector form of corrected eq. 7, input-output linearisation of h = P + L u(phi)):
  P_V = P_L + R(phi_L) o,  Pdot_V = v_L u(phi_L) + w_L R(phi_L) J o + R(phi_L) odot,
  u_h = Pdot_V + R(phi_F) diag(k1, k2) R(phi_F)^T (P_V - h),  [v, w] = M(phi_F)^-1 u_h.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from agents import breadcrumbs
from agents.geometry import wrap
from agents.predict import Inflight, extrapolate, horizon, pending, predict_own, push
from agents.safety import body_guard, brake_guard, cbf_filter, nearest_point, remember_near, shell_shift
from agents.sighting import Fixes, shifted, sight_others
from agents.sonar import ALL_SONAR_IDS, EMPTY_MEMORY, beam_points, update_memory
from fleetmath import trig
from fleetmath.drive import command
from fleetmath.formations import slot_error_m
from schemas.config import AgentConfig, FollowerParams
from schemas.messages import Behaviour, Pose, SonarScan

FOLLOWER_SONAR_IDS: tuple[int, ...] = ALL_SONAR_IDS
"""Transducers a follower uses for its shell and filter (all 16: the safety net sees all round)."""


class FollowerState(msgspec.Struct, frozen=True, kw_only=True, eq=False):
    """Follower memory between cycles (compare fields, not states: arrays inside).

    Attributes:
        v_prev_mps, w_prev_radps: last command sent (after saturation and rate limits).
        reverse: reverse mode on (h behind the axle, L -> -L).
        reverse_timer_s: how long the switching condition has held [s].
        shell_sign: latched eq. 13 sign (0 = not latched).
        shell_shift_rad: current shift phi'_d - phi_d [rad].
        memory: sonar memory, read-only (3, n) array of world-frame points x, y [m] and times [s].
        inflight: the commands sent and not yet executed (the actuation delay), oldest first.
        leader_vw: the leader's broadcast (v, w) of the previous cycle (None before the first),
            for the estimate of its acceleration.
        crumbs: the leader's broadcast positions, one every breadcrumbs.CRUMB_M (follower.breadcrumbs).
        crumb_i: the follower's progress along them (index of its nearest crumb).
        trail: following the crumbs instead of heading for the slot; trail_timer_s: its hysteresis [s].
        filtered: the safety filter acted on the previous cycle.
        fixes: the offsets of the other robots' broadcast positions by the sonar (follower.sonar_fix,
            agents/sighting.py).
        near: the echoes seen within NEAR_SEEN_M of the centre in the last NEAR_MEMORY_S (follower.cbf), as
            ``memory``: what the brake guard keeps the body off (agents/safety.py).
    """

    v_prev_mps: float = 0.0
    w_prev_radps: float = 0.0
    reverse: bool = False
    reverse_timer_s: float = 0.0
    shell_sign: int = 0
    shell_shift_rad: float = 0.0
    memory: np.ndarray = EMPTY_MEMORY
    inflight: Inflight = ()
    leader_vw: tuple[float, float] | None = None
    crumbs: breadcrumbs.Crumbs = ()
    crumb_i: int = 0
    trail: bool = False
    trail_timer_s: float = 0.0
    filtered: bool = False
    fixes: Fixes = ()
    near: np.ndarray = EMPTY_MEMORY


class FollowerInfo(msgspec.Struct, frozen=True, kw_only=True):
    """What the follower did: behaviour in {follow, shell, filter, reverse, trail}, slot error
    |P_V - h| with the nominal slot [m], nearest sonar point from the centre [m] (-1 if none)."""

    behaviour: Behaviour
    formation_error_m: float
    nearest_obstacle_m: float
    shell_active: bool
    filter_active: bool


def initial_follower_state() -> FollowerState:
    """State of a follower at rest with an empty sonar memory."""
    return FollowerState()


def slot_error(own: Pose, leader: Pose, o_fwd: float, o_left: float, offset_m: float) -> float:
    """World distance [m] between the slot P_V = P_L + R(phi_L) o and the h-point own + L u(phi)
    (``fleetmath.formations.slot_error_m`` on two poses)."""
    return slot_error_m((own.x_m, own.y_m, own.theta_rad), (leader.x_m, leader.y_m, leader.theta_rad),
                        o_fwd, o_left, offset_m)


def tracking_velocity(
    own: Pose, leader: Pose, o: tuple[float, float], od: tuple[float, float], offset_m: float, k1: float, k2: float
) -> tuple[float, float]:
    """Desired h-point velocity u_h [m/s] (world frame) of the corrected eq. 7, vector form.

    Args:
        own, leader: poses; leader.v_mps / w_radps are the executed leader velocities.
        o, od: slot offset (forward, left) [m] and its rate [m/s], leader frame.
        offset_m: L [m]; k1, k2: gains [1/s] on the follower-frame errors e_x, e_y.
    """
    cl, sl = trig.cos(leader.theta_rad), trig.sin(leader.theta_rad)
    owx, owy = cl * o[0] - sl * o[1], sl * o[0] + cl * o[1]
    vvx = leader.v_mps * cl - leader.w_radps * owy + cl * od[0] - sl * od[1]
    vvy = leader.v_mps * sl + leader.w_radps * owx + sl * od[0] + cl * od[1]
    cf, sf = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    big_ex = leader.x_m + owx - own.x_m - offset_m * cf
    big_ey = leader.y_m + owy - own.y_m - offset_m * sf
    ex, ey = k1 * (cf * big_ex + sf * big_ey), k2 * (-sf * big_ex + cf * big_ey)
    return vvx + cf * ex - sf * ey, vvy + sf * ex + cf * ey


def _leader_accel(
    prev: tuple[float, float] | None, leader: Pose, dt_s: float, cfg: AgentConfig
) -> tuple[float, float]:
    """The leader's acceleration from its last two broadcast velocities, within the drive limits
    (its commands in flight are unknown; their trend is not). (0, 0) without a delay or history."""
    if prev is None or dt_s <= 0.0 or horizon(cfg) == 0 or not cfg.follower.predict_accel:
        return 0.0, 0.0
    lim = cfg.limits
    a_max = max(lim.accel_mps2, lim.decel_mps2)
    av = max(-a_max, min(a_max, (leader.v_mps - prev[0]) / dt_s))
    aw = max(-lim.w_accel_radps2, min(lim.w_accel_radps2, (leader.w_radps - prev[1]) / dt_s))
    return av, aw


def _reverse_mode(state: FollowerState, v_leader_mps: float, dt_s: float, fp: FollowerParams) -> tuple[bool, float]:
    """Reverse-mode hysteresis (2.9): on after v_L < -reverse_v for more than reverse_hold_s,
    off after v_L >= 0 for more than reverse_hold_s. Returns (reverse, timer [s])."""
    if not fp.reverse_mode:
        return False, 0.0
    cond = v_leader_mps >= 0.0 if state.reverse else v_leader_mps < -fp.reverse_v_mps
    timer = state.reverse_timer_s + dt_s if cond else 0.0
    if cond and timer > fp.reverse_hold_s + 1e-9:
        return not state.reverse, 0.0
    return state.reverse, timer


def _shifted_slot(
    slot: tuple[float, float, float, float], shift: float, shift_rate: float
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Slot rotated about the leader by the shell shift: o' = R(s) o, o'dot = R(s)(odot + sdot J o)."""
    of, ol, odf, odl = slot
    if shift == 0.0 and shift_rate == 0.0:
        return (of, ol), (odf, odl)
    c, s = trig.cos(shift), trig.sin(shift)
    ax, ay = odf - shift_rate * ol, odl + shift_rate * of
    return (c * of - s * ol, s * of + c * ol), (c * ax - s * ay, s * ax + c * ay)


def _shell(
    state: FollowerState,
    leader: Pose,
    l_m: float,
    bearing: float,
    slot: tuple[float, float, float, float],
    dt_s: float,
    fp: FollowerParams,
) -> tuple[int, float, float]:
    """Apply eq. 13 if enabled. Returns (latched sign, shift [rad], shift rate [rad/s])."""
    if not fp.shell:
        return 0, 0.0, 0.0
    rho_d = math.hypot(slot[0], slot[1])
    phi_d = trig.atan2(-slot[1], -slot[0])
    gamma = wrap(bearing - leader.theta_rad)
    sign, shift = shell_shift(state.shell_sign, state.shell_shift_rad, l_m, gamma, rho_d, phi_d, dt_s, fp)
    rate = (shift - state.shell_shift_rad) / dt_s if dt_s > 0.0 else 0.0
    return sign, shift, rate


def _rank(cfg: AgentConfig) -> int:
    """This follower's place in a column: 1 + its index among the followers in scenario order."""
    followers = [r for r in cfg.squad_robots or cfg.robots if r != cfg.leader_id]
    return followers.index(cfg.robot_id) + 1 if cfg.robot_id in followers else len(followers)


class _Trail(msgspec.Struct, frozen=True):
    crumbs: breadcrumbs.Crumbs
    crumb_i: int
    trail: bool
    timer_s: float


def _trail(
    state: FollowerState, dt_s: float, h: tuple[float, float], slot_xy: tuple[float, float], leader: Pose,
    mx: np.ndarray, my: np.ndarray, u: tuple[float, float], cfg: AgentConfig,
) -> tuple[_Trail, tuple[float, float]]:
    """Breadcrumb following (agents/breadcrumbs.py): the trail state and the h velocity to use."""
    fp = cfg.follower
    crumbs, prog = breadcrumbs.drop(state.crumbs, state.crumb_i, leader.x_m, leader.y_m)
    err = math.hypot(slot_xy[0] - h[0], slot_xy[1] - h[1])
    # Blocked: held back by the filter, far from the slot, with sonar obstacles around h (not only robots).
    near_obstacles = not breadcrumbs.far_from(h[0], h[1], mx, my, fp.cbf_d_obs_m + breadcrumbs.CLEAR_M)
    blocked = state.filtered and err > breadcrumbs.ENTER_ERR_M and near_obstacles
    clear = breadcrumbs.way_clear(h[0], h[1], slot_xy[0], slot_xy[1], mx, my)
    # Leave the trail in the slot, or where the full filter margin will not hold it back at once.
    done = clear and (err < breadcrumbs.EXIT_ERR_M or breadcrumbs.far_from(h[0], h[1], mx, my, fp.cbf_d_obs_m))
    trail, timer = breadcrumbs.switch(state.trail, state.trail_timer_s, blocked, done, dt_s)
    if not trail or len(crumbs) < 2 or clear:  # on the trail with a clear way: straight to the slot
        return _Trail(crumbs, prog, trail, timer), u
    prog = breadcrumbs.nearest(crumbs, prog, h[0], h[1])
    # Its place in the column; once the leader has stopped, on to the trail's end (the filter keeps
    # it off the robots ahead) until the way to its slot is clear.
    stopped = abs(leader.v_mps) < breadcrumbs.STOPPED_MPS
    cap = len(crumbs) - 1 if stopped else breadcrumbs.column_index(crumbs, _rank(cfg))
    tx, ty = crumbs[min(prog, cap)]
    speed = fp.k1_ps * math.hypot(tx - h[0], ty - h[1])
    if prog < cap:
        tx, ty, behind = breadcrumbs.pursuit(crumbs, prog, cap)
        speed = min(0.8 * cfg.limits.v_max_mps, abs(leader.v_mps) + fp.k1_ps * behind)
    d = math.hypot(tx - h[0], ty - h[1])
    if d < 1e-6:
        return _Trail(crumbs, prog, trail, timer), (0.0, 0.0)
    return _Trail(crumbs, prog, trail, timer), (speed * (tx - h[0]) / d, speed * (ty - h[1]) / d)


SETTLE_RAMP_M = 0.5
"""A follower this near its slot, the leader stopped, nothing on its sonar memory within ``cbf_range_m``, does
not reverse v in one tick (:func:`_settling_v`)."""


def _settling_v(v: float, raw: tuple[float, float], state: FollowerState, own: Pose, leader: Pose, err_m: float,
                memory: tuple[np.ndarray, np.ndarray] | None, cfg: AgentConfig) -> float:
    """``v``, or, where it reverses the previous command while the follower settles into its slot in the
    open, the command that ramps through the reversal (decelerate to zero, then accelerate) on a robot that
    could meet it at once (``limits.instant_reversal``). Settling in the open: the leader stopped, the
    follower within :data:`SETTLE_RAMP_M` of its slot, no remembered echo in ``memory`` within the safety
    filter's range of ``own`` (``memory`` None: on the leader's trail).

    Settling with the delay compensated (its own commands in flight, the others' speeds extrapolated over
    the delay), two followers free to reverse in one tick could lock into a two-tick cycle, +0.7 m/s then
    -0.7 m/s, each one's prediction of the other flipping every tick, and never settle. Elsewhere (the
    leader moving, obstacles near) a reversal is met at once, as before: it is how a follower gets clear
    quickly. A ramped command is one such a robot executes exactly as well."""
    lim = cfg.limits
    if not lim.instant_reversal or v * state.v_prev_mps >= 0.0 or memory is None or err_m >= SETTLE_RAMP_M \
            or abs(leader.v_mps) >= breadcrumbs.STOPPED_MPS \
            or not breadcrumbs.far_from(own.x_m, own.y_m, memory[0], memory[1], cfg.follower.cbf_range_m):
        return v
    ramped = msgspec.structs.replace(lim, instant_reversal=False)
    return command(state.v_prev_mps, state.w_prev_radps, raw[0], raw[1], cfg.dt_s, ramped)[0]


def follower_step(
    state: FollowerState,
    t_s: float,
    dt_s: float,
    own: Pose,
    leader: Pose,
    others: tuple[Pose, ...],
    sonar: SonarScan,
    slot: tuple[float, float, float, float],
    cfg: AgentConfig,
    slot_ahead: tuple[float, float, float, float] | None = None,
) -> tuple[FollowerState, float, float, FollowerInfo]:
    """One follower control cycle (docs/CONTROL.md 8).

    Args:
        state: previous state (not modified).
        t_s: simulation time [s]; dt_s: time since the previous cycle [s].
        own: own pose; leader: leader pose with its executed (v_mps, w_radps).
        others: all other robots (leader included), for the shell and the CBF.
        sonar: own sonar scan.
        slot: (o_fwd [m], o_left [m], odot_fwd [m/s], odot_left [m/s]) of the h-point slot now
            (for the reported formation error).
        cfg: agent configuration (``limits.delay_s``: the delay to compensate).
        slot_ahead: the slot at the tick this command will act (``slot`` if not given).

    Returns:
        (new state, v [m/s], w [rad/s], info); (v, w) are saturated and rate-limited.
    """
    fp = cfg.follower
    fixes = state.fixes
    if fp.sonar_fix:
        fixes, others = sight_others(state.fixes, own, others, sonar, cfg)
        leader = shifted(leader, fixes)
    measured, now_leader = own, leader
    px, py = beam_points(
        own, sonar, FOLLOWER_SONAR_IDS, cfg.sonar.min_range_m, cfg.sonar.max_range_m, others, cfg.robot_radius_m
    )
    mem = update_memory(state.memory, px, py, t_s, fp.memory_s)
    mx, my = mem[0], mem[1]
    n = horizon(cfg)
    inflight = pending(state.inflight, n)
    own = predict_own(own, inflight, cfg.dt_s)
    leader = extrapolate(leader, n, cfg.dt_s, _leader_accel(state.leader_vw, leader, dt_s, cfg))
    others = tuple(extrapolate(p, n, cfg.dt_s) for p in others)
    ahead = slot if slot_ahead is None else slot_ahead
    reverse, rtimer = _reverse_mode(state, leader.v_mps, dt_s, fp)
    ell = -fp.offset_m if reverse else fp.offset_m
    l_m, bearing, sonar_near = nearest_point(own, px, py, others, cfg.robot_radius_m)
    sign, shift, rate = _shell(state, leader, l_m, bearing, ahead, dt_s, fp)
    o, od = _shifted_slot(ahead, shift, rate)
    ux, uy = tracking_velocity(own, leader, o, od, ell, fp.k1_ps, fp.k2_ps)
    cf, sf = trig.cos(own.theta_rad), trig.sin(own.theta_rad)
    tr = _Trail(state.crumbs, state.crumb_i, False, 0.0)
    if fp.breadcrumbs:
        cl, sl = trig.cos(leader.theta_rad), trig.sin(leader.theta_rad)
        slot_xy = (leader.x_m + cl * o[0] - sl * o[1], leader.y_m + sl * o[0] + cl * o[1])
        tr, (ux, uy) = _trail(state, dt_s, (own.x_m + ell * cf, own.y_m + ell * sf), slot_xy, now_leader, mx, my,
                              (ux, uy), cfg)
    filt = False
    if fp.cbf:
        # Filter an achievable nominal velocity: |u_h| <= v_max, same direction. Far from the
        # slot k e is several m/s; four sequential sweeps over a corridor mouth's many sonar
        # points then leave a large sign-flipping lateral velocity and the follower spins.
        k = min(1.0, cfg.limits.v_max_mps / max(math.hypot(ux, uy), 1e-12))
        hx, hy = own.x_m + ell * cf, own.y_m + ell * sf
        ffp = msgspec.structs.replace(fp, cbf_d_obs_m=fp.trail_d_obs_m) if tr.trail else fp
        ux, uy, filt = cbf_filter(hx, hy, k * ux, k * uy, mx, my, others, ffp)
    raw = (ux * cf + uy * sf, (uy * cf - ux * sf) / ell)
    v, w = command(state.v_prev_mps, state.w_prev_radps, raw[0], raw[1], cfg.dt_s, cfg.limits)
    err = slot_error(measured, now_leader, slot[0], slot[1], ell)
    v = _settling_v(v, raw, state, own, now_leader, err, None if tr.trail else (mx, my), cfg)
    if fp.cbf:  # the body, not only h: at the pose this command acts from
        v = body_guard(v, own.x_m, own.y_m, own.theta_rad, mx, my, cfg.robot_radius_m)
    near = state.near
    if fp.cbf:  # and braking room off what it saw in the last seconds, where the sonar cannot see now
        near = remember_near(state.near, px, py, measured.x_m, measured.y_m, t_s)
        v = brake_guard(v, own.x_m, own.y_m, own.theta_rad, near[0], near[1], cfg.robot_radius_m,
                        cfg.limits.decel_mps2)
    shell_on = sign != 0 or shift != 0.0
    behaviour = "trail" if tr.trail else "filter" if filt else "shell" if shell_on else "reverse" if reverse \
        else "follow"
    new = FollowerState(
        v_prev_mps=v, w_prev_radps=w, reverse=reverse, reverse_timer_s=rtimer,
        shell_sign=sign, shell_shift_rad=shift, memory=mem, inflight=push(inflight, n, v, w),
        leader_vw=(now_leader.v_mps, now_leader.w_radps),
        crumbs=tr.crumbs, crumb_i=tr.crumb_i, trail=tr.trail, trail_timer_s=tr.timer_s, filtered=filt,
        fixes=fixes, near=near,
    )  # fmt: skip
    info = FollowerInfo(
        behaviour=behaviour, formation_error_m=err, nearest_obstacle_m=sonar_near,
        shell_active=shell_on, filter_active=filt,
    )  # fmt: skip
    return new, v, w, info
