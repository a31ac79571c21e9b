"""Pure state of one robot seen through its ARCOS link: world-frame pose, velocities, stall, sonar.

The link layer (arcos/links.py) reports, per world tick, the SIPs received since the last
report, each with its link session number and the unwrapped odometric pose after it. Folding a
report into a ``Track`` is pure:

* Odometry -> world: the first SIP of every session is anchored at the robot's last world pose
  (at the scenario's start pose for the first session), so odometry that starts anywhere (a real
  P3-DX keeps counting from power-up; MobileSim resets it on every disconnect) gives a continuous
  world pose. ``world = anchor_world (+) (anchor_odom^-1 (+) odom)``. A session whose samples
  carry the true pose (MobileSim's SIMSTAT, read by the link at connect) is anchored there.
* Ground truth: the true pose a simulator sends with each SIP (MobileSim's SIMSTAT stream) is
  kept as ``truth``, beside the odometric world pose, never mixed into it.
* Sonar readings are kept per transducer index (a SIP may carry any subset, or none): mm -> m,
  clipped to the scenario's [min, max] range; 5000 mm (no echo) and beyond read max range;
  never-seen transducers read max range.
* While the link is down the robot is held stopped: the last pose with v = w = 0.
* Every SIP is checked against what a Pioneer can do before it is taken (:func:`plausible`): a
  step from the last SIP taken longer than ``MAX_STEP_M`` or a turn of more than ``MAX_TURN_RAD``
  (a SIP comes every 100 ms), or a reported speed beyond ``MAX_VEL_MM_S`` / ``MAX_ROT_DPS``, is
  junk or a jump: counted in ``implausible``, never taken as a pose (nor its sonar). When
  ``REANCHOR_SIPS`` rejected SIPs in a row agree with one another (odometry that really was reset
  mid-session), the track re-anchors there, at its last world pose, as on a new session.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec

from arcos.session import NO_ECHO_MM
from arcos.sip import Sip
from fleetmath import trig
from fleetmath.angles import wrap
from schemas.config import SonarParams
from world.geometry import ObstacleSet, clearance_near

N_SONAR = 16
Pose3 = tuple[float, float, float]

MAX_STEP_M = 1.0
"""Largest odometric step between two SIPs taken: 10 m/s over a 100 ms SIP cycle (a P3-DX does 1.2 m/s; the
margin covers several SIPs in a row lost to bad checksums)."""
MAX_TURN_RAD = math.radians(90.0)
"""Largest heading change between two SIPs taken (the P3-DX turns at most about 300 deg/s)."""
MAX_VEL_MM_S = 3000
"""Largest |translational velocity| a SIP may report (the firmware caps VEL far below)."""
MAX_ROT_DPS = 720
"""Largest |rotational velocity| a SIP may report."""
REANCHOR_SIPS = 10
"""Rejected SIPs in a row, each plausible after the one before, that make a new anchor (about 1 s)."""


class Sample(msgspec.Struct, frozen=True):
    """One SIP as the link saw it: its session number and the odometric pose (m, m, rad) after it.

    ``true_pose``: the robot's true world pose (m, m, rad) read at the start of this session, when
    the peer can tell it (MobileSim's SIMSTAT); the session is then anchored there, not at the
    last believed pose. ``truth``: the true pose the peer sent with this SIP (MobileSim's
    SIMSTAT stream), the ground truth beside the odometry; None when it sends none.
    """

    session: int
    odom: Pose3
    sip: Sip
    true_pose: Pose3 | None = None
    truth: Pose3 | None = None


class LinkReport(msgspec.Struct, frozen=True, kw_only=True):
    """What one link delivered since the previous report.

    ``up``: a session is open now. ``events``: (kind, detail) pairs such as ("link-lost", why).
    """

    up: bool
    samples: tuple[Sample, ...] = ()
    events: tuple[tuple[str, str], ...] = ()


class Track(msgspec.Struct, frozen=True, kw_only=True):
    """One robot's state in the world frame, as of the last folded report."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float = 0.0
    w_radps: float = 0.0
    stalled: bool = False
    up: bool = False
    session: int = 0
    anchor_world: Pose3 = (0.0, 0.0, 0.0)
    anchor_odom: Pose3 = (0.0, 0.0, 0.0)
    sonar_m: tuple[float, ...] = ()
    sips: int = 0
    last_odom: Pose3 | None = None
    """The odometric pose of the last SIP taken in this session (None: none yet)."""
    implausible: int = 0
    """SIPs rejected by :func:`plausible`, over the whole run."""
    streak: int = 0
    streak_odom: Pose3 | None = None
    """Rejected SIPs in a row that agree with one another, and the last of them."""
    truth: Pose3 | None = None
    """The last true pose the peer sent (MobileSim's SIMSTAT stream); None: never one."""


def initial_track(x_m: float, y_m: float, theta_rad: float, max_range_m: float) -> Track:
    """A robot at its start pose, link not yet up, every sonar at max range."""
    return Track(x_m=x_m, y_m=y_m, theta_rad=wrap(theta_rad), sonar_m=(max_range_m,) * N_SONAR)


def compose(anchor_world: Pose3, anchor_odom: Pose3, odom: Pose3) -> Pose3:
    """World pose of ``odom``, given that ``anchor_odom`` was at ``anchor_world``."""
    wx, wy, wth = anchor_world
    ax, ay, ath = anchor_odom
    ox, oy, oth = odom
    rot = wth - ath
    c, s = trig.cos(rot), trig.sin(rot)
    dx, dy = ox - ax, oy - ay
    return wx + c * dx - s * dy, wy + s * dx + c * dy, wrap(wth + oth - ath)


def sonar_range_m(range_mm: int, params: SonarParams) -> float:
    """One reading in metres: no echo (>= 5000 mm) is max range; clipped to [min, max]."""
    if range_mm >= NO_ECHO_MM:
        return params.max_range_m
    return min(params.max_range_m, max(params.min_range_m, range_mm / 1000.0))


def sonar_update(
    ranges_m: Sequence[float], readings: Sequence[tuple[int, int]], params: SonarParams
) -> tuple[float, ...]:
    """``ranges_m`` with the (index, mm) ``readings`` applied; indices outside 0-15 are ignored."""
    out = list(ranges_m)
    for idx, mm in readings:
        if 0 <= idx < len(out):
            out[idx] = sonar_range_m(mm, params)
    return tuple(out)


def sip_velocity(sip: Sip) -> tuple[float, float]:
    """(v m/s, w rad/s) of a SIP: (L + R) / 2, and the rotational velocity field when present."""
    dps = sip.rot_vel_dps if sip.rot_vel_dps is not None else sip.wheel_rot_vel_dps
    return sip.vel_mm_s / 1000.0, math.radians(dps)


def plausible(prev: Pose3 | None, sample: Sample) -> bool:
    """Whether ``sample`` is something a Pioneer can report after the odometric pose ``prev`` (None: the first
    SIP of a session, checked for its velocities only)."""
    sip = sample.sip
    dps = sip.rot_vel_dps if sip.rot_vel_dps is not None else sip.wheel_rot_vel_dps
    if abs(sip.vel_mm_s) > MAX_VEL_MM_S or abs(dps) > MAX_ROT_DPS:
        return False
    if prev is None:
        return True
    dx, dy = sample.odom[0] - prev[0], sample.odom[1] - prev[1]
    return dx * dx + dy * dy <= MAX_STEP_M * MAX_STEP_M and abs(wrap(sample.odom[2] - prev[2])) <= MAX_TURN_RAD


def _reject(t: Track, sample: Sample) -> Track:
    """Count an implausible SIP; after REANCHOR_SIPS of them that agree, re-anchor at the last world pose."""
    agrees = t.streak_odom is not None and plausible(t.streak_odom, sample)
    streak = t.streak + 1 if agrees else 1
    t = msgspec.structs.replace(t, implausible=t.implausible + 1, streak=streak, streak_odom=sample.odom)
    if streak < REANCHOR_SIPS:
        return t
    return msgspec.structs.replace(t, anchor_world=(t.x_m, t.y_m, t.theta_rad), anchor_odom=sample.odom,
                                   last_odom=sample.odom, streak=0, streak_odom=None)


def _apply(t: Track, sample: Sample, params: SonarParams) -> Track:
    if sample.session != t.session:  # a new session: odometry restarts here, at the last world pose
        anchor = sample.true_pose if sample.true_pose is not None else (t.x_m, t.y_m, t.theta_rad)
        t = msgspec.structs.replace(t, session=sample.session, anchor_world=anchor, anchor_odom=sample.odom,
                                    last_odom=None, streak=0, streak_odom=None)
    if sample.truth is not None:  # the simulator's truth stands whatever its odometry says
        t = msgspec.structs.replace(t, truth=sample.truth)
    if not plausible(t.last_odom, sample):
        return _reject(t, sample)
    x, y, th = compose(t.anchor_world, t.anchor_odom, sample.odom)
    v, w = sip_velocity(sample.sip)
    return msgspec.structs.replace(
        t, x_m=x, y_m=y, theta_rad=th, v_mps=v, w_radps=w, sips=t.sips + 1, last_odom=sample.odom, streak=0,
        streak_odom=None, sonar_m=sonar_update(t.sonar_m, sample.sip.sonar, params),
    )


def fold(t: Track, report: LinkReport, params: SonarParams) -> Track:
    """The track after one report. Stalled if any SIP of the report had a stall bit set.

    With no SIP in the report the previous velocities and stall flag stand (a tick can fall
    between two SIPs); with the link down the robot is held: v = w = 0, not stalled.
    """
    stalled = t.stalled if not report.samples else False
    for sample in report.samples:
        t = _apply(t, sample, params)
        stalled = stalled or sample.sip.left_stall or sample.sip.right_stall
    if not report.up:
        return msgspec.structs.replace(t, up=False, v_mps=0.0, w_radps=0.0, stalled=False)
    return msgspec.structs.replace(t, up=True, stalled=stalled)


def hull_clearance(poses: Sequence[tuple[float, float]], radius_m: float, obstacles: ObstacleSet) -> float:
    """Smallest body clearance [m]: to obstacles (centre clearance - R) and between robots (d - 2R)."""
    best = min((clearance_near(x, y, math.inf, obstacles) - radius_m for x, y in poses), default=math.inf)
    for i, (xi, yi) in enumerate(poses):
        for xj, yj in poses[i + 1 :]:
            best = min(best, math.hypot(xi - xj, yi - yj) - 2.0 * radius_m)
    return best
