"""Tests of world.sim: limits in the loop, Stage-like stall, contacts, sensing, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmath.drive import ideal, rate_limit, saturate
from schemas.config import DriveLimits, Goal, Obstacles, RobotSpec, Scenario, SonarParams
from schemas.messages import Box, Circle, Segment
from world.geometry import ObstacleSet, clearance
from world.kinematics import unicycle_step
from world.sim import WorldState, initial_state, obstacles_of, sense, world_step

WALL = Segment(x1_m=2.0, y1_m=-5.0, x2_m=2.0, y2_m=5.0)


def _scn(robots: list[tuple[str, float, float, float]], **kw: object) -> Scenario:
    specs = tuple(
        RobotSpec(id=i, role="leader" if n == 0 else "follower", x_m=x, y_m=y, theta_deg=th)
        for n, (i, x, y, th) in enumerate(robots)
    )
    kw.setdefault("limits", ideal(DriveLimits()))  # no delay: these tests are about motion and contact
    return Scenario(name="t", robots=specs, goal=Goal(x_m=0.0, y_m=0.0), **kw)  # type: ignore[arg-type]


def _run(
    scn: Scenario, cmds: dict[str, tuple[float, float]], ticks: int, state: WorldState | None = None
) -> list[WorldState]:
    obs = obstacles_of(scn)
    s = state or initial_state(scn)
    out = []
    for _ in range(ticks):
        s = world_step(s, cmds, scn, obs)
        out.append(s)
    return out


def test_initial_state() -> None:
    scn = _scn([("a", 1.0, 2.0, 90.0), ("b", 1.0, 0.0, 270.0)])
    s = initial_state(scn)
    assert s.tick == 0
    assert s.contacts == 0
    assert s.in_contact == (False, False)
    assert s.robots[0].theta_rad == pytest.approx(math.pi / 2)
    assert s.robots[1].theta_rad == pytest.approx(-math.pi / 2)
    assert s.min_clearance_m == pytest.approx(2.0 - 0.5)


def test_free_motion_uses_limits_and_exact_arc() -> None:
    scn = _scn([("a", 0.0, 0.0, 0.0)])
    s1 = _run(scn, {"a": (0.75, 0.0)}, 1)[0]
    r = s1.robots[0]
    assert s1.tick == 1
    assert r.v_mps == pytest.approx(0.03)
    assert not r.stalled
    assert r.x_m == pytest.approx(0.003)
    assert r.y_m == 0.0
    # missing command -> (0, 0): decelerates at 0.6 m/s^2
    s2 = world_step(s1, {}, scn, obstacles_of(scn))
    assert s2.robots[0].v_mps == 0.0


def test_robot_into_wall_stalls_and_counts_one_episode() -> None:
    scn = _scn([("a", 0.0, 0.0, 0.0)], obstacles=Obstacles(segments=(WALL,)))
    states = _run(scn, {"a": (0.5, 0.0)}, 80)
    stalled = [s for s in states if s.robots[0].stalled]
    assert stalled, "the robot never stalled"
    first = states.index(stalled[0])
    assert all(s.robots[0].stalled for s in states[first:])
    xs = [s.robots[0].x_m for s in states[first:]]
    assert xs == sorted(xs)
    assert len(set(xs[2:])) == 1
    x = xs[-1]
    assert 2.0 - 0.25 - 0.0003 <= x <= 2.0 - 0.25
    assert states[-1].contacts == 1
    assert all(s.robots[0].v_mps == 0.0 for s in stalled)
    assert 0.0 <= states[-1].min_clearance_m < 0.006
    # back off, then push again: a second episode
    back = _run(scn, {"a": (-0.3, 0.0)}, 10, states[-1])
    assert not back[-1].robots[0].stalled
    assert back[-1].robots[0].x_m < x
    again = _run(scn, {"a": (0.3, 0.0)}, 40, back[-1])
    assert again[-1].robots[0].stalled
    assert again[-1].contacts == 2


def test_pure_rotation_is_never_blocked() -> None:
    x0 = 2.0 - 0.25 - 1e-5
    scn = _scn([("a", x0, 0.0, 0.0)], obstacles=Obstacles(segments=(WALL,)))
    s = _run(scn, {"a": (0.0, 1.0)}, 5)[-1]
    r = s.robots[0]
    assert not r.stalled
    assert s.contacts == 0
    assert r.theta_rad == pytest.approx(0.1 * (0.174 + 0.348 + 0.522 + 0.696 + 0.87))
    # blocked translation still rotates
    s = _run(scn, {"a": (0.3, 1.0)}, 3)[-1]
    assert s.robots[0].stalled
    assert s.robots[0].x_m == x0
    assert s.robots[0].theta_rad == pytest.approx(0.1 * (0.174 + 0.348 + 0.522))


def test_robot_robot_contact() -> None:
    scn = _scn([("a", 0.0, 0.0, 0.0), ("b", 1.5, 0.0, 180.0)])
    states = _run(scn, {"a": (0.5, 0.0), "b": (0.5, 0.0)}, 60)
    last = states[-1]
    a, b = last.robots
    gap = math.hypot(a.x_m - b.x_m, a.y_m - b.y_m)
    assert 0.5 <= gap < 0.52
    assert a.stalled
    assert b.stalled
    assert last.contacts == 2
    assert min(s.min_clearance_m for s in states) >= 0.0
    # a robot driving into a standing one: only the mover stalls
    scn2 = _scn([("a", 0.0, 0.0, 0.0), ("b", 1.0, 0.0, 0.0)])
    s = _run(scn2, {"a": (0.5, 0.0)}, 50)[-1]
    assert s.robots[0].stalled
    assert not s.robots[1].stalled
    assert s.contacts == 1
    assert s.robots[1].x_m == 1.0


def test_robot_robot_contact_with_circle_obstacle() -> None:
    scn = _scn([("a", 0.0, 0.0, 90.0)], obstacles=Obstacles(circles=(Circle(x_m=0.0, y_m=1.5, r_m=0.3),)))
    s = _run(scn, {"a": (0.4, 0.0)}, 60)[-1]
    assert s.robots[0].stalled
    assert 1.5 - 0.3 - 0.25 - 0.005 <= s.robots[0].y_m <= 1.5 - 0.55


def test_sense_sees_wall_and_other_robot() -> None:
    scn = _scn([("a", 0.0, 0.0, 0.0), ("b", 0.0, 3.0, 0.0)], obstacles=Obstacles(segments=(WALL,)))
    s = initial_state(scn)
    ra, rb = sense(s, scn, obstacles_of(scn), 0)
    assert ra[3] == pytest.approx((2 - 0.166) / math.cos(math.radians(10)))
    hit = 3.0 - math.sqrt(0.25**2 - 0.069**2) - 0.136  # axis x = 0.069 off b's centre line
    assert ra[0] == pytest.approx(hit, abs=1e-12)  # robot b, to the left
    assert rb[7] == pytest.approx(hit, abs=1e-12)  # robot a, to the right
    assert ra[11] == 5.0


def test_determinism_bit_identical() -> None:
    scn = _scn(
        [("a", 0.0, 0.0, 10.0), ("b", 1.0, 0.3, 170.0), ("c", -1.0, -1.0, 45.0)],
        obstacles=Obstacles(circles=(Circle(x_m=1.0, y_m=1.5, r_m=0.3),), segments=(WALL,)),
        sonar=SonarParams(noise_std_m=0.01),
        seed=3,
    )
    cmds = {"a": (0.5, 0.3), "b": (0.4, -0.2), "c": (0.6, 0.1)}

    def run() -> tuple[list[WorldState], list[object]]:
        obs = obstacles_of(scn)
        s, states, scans = initial_state(scn), [], []
        for _ in range(100):
            s = world_step(s, cmds, scn, obs)
            states.append(s)
            scans.append(sense(s, scn, obs, scn.seed))
        return states, scans

    s1, z1 = run()
    s2, z2 = run()
    assert s1 == s2
    assert z1 == z2
    assert z1[10] != z1[11]
    assert any(s.contacts for s in s1)


def _reference_step(
    state: WorldState, cmds: dict[str, tuple[float, float]], scn: Scenario, obs: ObstacleSet
) -> list[tuple[float, float, bool]]:
    """Brute force: every sub-step of every moving robot against every obstacle and robot."""
    radius, steps, dt = scn.robot_radius_m, scn.substeps, scn.dt_s
    vmax = (scn.limits.v_max_mps, scn.limits.w_max_radps)
    vw = [
        rate_limit(r.v_mps, r.w_radps, *saturate(*cmds.get(r.id, (0.0, 0.0)), *vmax), dt, scn.limits)
        for r in state.robots
    ]
    pos = [(r.x_m, r.y_m) for r in state.robots]
    blocked = [False] * len(pos)
    for k in range(1, steps + 1):
        t = dt if k == steps else k * dt / steps
        for i, r in enumerate(state.robots):
            if blocked[i] or vw[i][0] == 0.0:
                continue
            x, y, _ = unicycle_step(r.x_m, r.y_m, r.theta_rad, vw[i][0], vw[i][1], t)
            hit = clearance((x, y), obs) < radius or any(
                (x - px) ** 2 + (y - py) ** 2 < (2 * radius) ** 2 for j, (px, py) in enumerate(pos) if j != i
            )
            if hit:
                blocked[i] = True
            else:
                pos[i] = (x, y)
    return [(p[0], p[1], b) for p, b in zip(pos, blocked, strict=True)]


def test_broad_phase_matches_brute_force() -> None:
    rng = np.random.default_rng(11)
    scn = _scn(
        [("a", 0.0, 0.0, 0.0), ("b", 0.7, 0.1, 180.0), ("c", 0.3, 0.8, -90.0), ("d", 1.5, 1.5, 45.0)],
        obstacles=Obstacles(
            circles=(Circle(x_m=1.0, y_m=-0.8, r_m=0.3),),
            boxes=(Box(x_min_m=2.2, y_min_m=0.0, x_max_m=2.8, y_max_m=0.6),),
            segments=(WALL, Segment(x1_m=-1.5, y1_m=-1.5, x2_m=3.0, y2_m=-1.5)),
        ),
    )
    obs = obstacles_of(scn)
    s = initial_state(scn)
    stalls = 0
    cmds: dict[str, tuple[float, float]] = {}
    for tick in range(600):
        if tick % 25 == 0:  # hold each random command for 2.5 s
            cmds = {r.id: (float(rng.uniform(-0.8, 0.8)), float(rng.uniform(-1.0, 1.0))) for r in s.robots}
        ref = _reference_step(s, cmds, scn, obs)
        s = world_step(s, cmds, scn, obs)
        assert [(r.x_m, r.y_m, r.stalled) for r in s.robots] == ref
        stalls += sum(r.stalled for r in s.robots)
        xs = [(r.x_m, r.y_m) for r in s.robots]
        assert all(clearance(p, obs) >= scn.robot_radius_m for p in xs)
    assert stalls > 10
    assert s.min_clearance_m >= 0.0


def test_actuation_delay_is_a_fifo_of_whole_ticks() -> None:
    """With the default model (0.3 s = 3 ticks at dt 0.1) a command is executed 3 ticks after it
    was sent: the robot stands still for 3 ticks, then moves as it would have without the delay."""
    delayed = _scn([("a", 0.0, 0.0, 0.0)], limits=DriveLimits())
    plain = _scn([("a", 0.0, 0.0, 0.0)], limits=DriveLimits(delay_s=0.0))
    assert initial_state(delayed).robots[0].queue == ((0.0, 0.0),) * 3
    cmds = [(0.03, math.radians(9.0)), (0.06, math.radians(18.0)), (0.09, math.radians(27.0)), (0.12, 0.0)]
    obs = obstacles_of(delayed)
    sd, sp = initial_state(delayed), initial_state(plain)
    trace_d, trace_p = [], []
    for k in range(8):
        cmd = {"a": cmds[k] if k < len(cmds) else (0.0, 0.0)}
        sd, sp = world_step(sd, cmd, delayed, obs), world_step(sp, cmd, plain, obs)
        trace_d.append(sd.robots[0])
        trace_p.append(sp.robots[0])
    assert all(r.x_m == 0.0 and r.v_mps == 0.0 and r.w_radps == 0.0 for r in trace_d[:3])
    for d, p in zip(trace_d[3:], trace_p[:5], strict=True):
        assert (d.x_m, d.y_m, d.theta_rad, d.v_mps, d.w_radps) == (p.x_m, p.y_m, p.theta_rad, p.v_mps, p.w_radps)
    assert trace_d[3].v_mps == 0.03 and trace_d[3].w_radps == math.radians(9.0)


def test_world_quantises_to_arcos_units() -> None:
    scn = _scn([("a", 0.0, 0.0, 0.0)], limits=DriveLimits(delay_s=0.0))
    r = _run(scn, {"a": (0.01234, math.radians(5.4))}, 1)[0].robots[0]
    assert r.v_mps == 0.012
    assert r.w_radps == math.radians(5.0)


def _bits(a: object) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


_SPECIAL = [0.0, -0.0, 1e-9, -1e-9, 4e-4, -4e-4, 5e-4, -5e-4, 1.5e-3, 0.03, -0.03, 0.1, 0.4, -0.4, 0.75, -0.75,
            0.7501, 1.0, -1.0, 2.0, -3.0, 1e3, -1e3, math.radians(0.5), -math.radians(0.5), math.radians(1.5),
            1.7453292519943295, math.inf, -math.inf, math.nan]


def test_array_trig_and_wrap_are_the_scalar_bits() -> None:
    from fleetmath import angles, trig, vector

    rng = np.random.default_rng(1)
    edges = [0.0, -0.0, 1e-300, -1e-300, float(np.nextafter(math.pi / 4, 1)), float(np.nextafter(-math.pi / 4, -1))]
    edges += [k * math.pi / 4 for k in range(-40, 41)] + [k * math.pi for k in range(-50, 51)]
    xs = np.concatenate([rng.uniform(-10, 10, 20000), rng.uniform(-1e4, 1e4, 5000), rng.normal(0, 1, 5000),
                         np.array(edges)])
    s, c = vector.sincos(xs)
    assert (_bits(s) == _bits([trig.sin(x) for x in xs.tolist()])).all()
    assert (_bits(c) == _bits([trig.cos(x) for x in xs.tolist()])).all()
    assert (_bits(vector.wrap(xs)) == _bits([angles.wrap(x) for x in xs.tolist()])).all()
    with np.errstate(invalid="ignore"):
        assert np.isnan(np.concatenate(vector.sincos(np.array([np.inf, -np.inf, np.nan])))).all()
    for x in rng.normal(0, 3, 2000).tolist():  # what math.degrees / radians multiply by
        assert math.degrees(x) == x * vector._RAD_TO_DEG and math.radians(x) == x * vector._DEG_TO_RAD


@pytest.mark.parametrize("limits", [DriveLimits(), ideal(DriveLimits()), DriveLimits(instant_reversal=False),
                                    DriveLimits(quantise=False)])
def test_array_execute_is_the_scalar_bits(limits: DriveLimits) -> None:
    from fleetmath import drive, vector

    rng = np.random.default_rng(2)
    n = 20000
    pick = lambda k: rng.choice(np.array(_SPECIAL[:-3]), k)  # noqa: E731 (the previous speeds are finite)
    vp = np.concatenate([pick(n), rng.uniform(-1, 1, n), rng.integers(-800, 800, n) / 1000.0])
    wp = np.concatenate([pick(n), rng.uniform(-2, 2, n), np.radians(rng.integers(-120, 120, n).astype(float))])
    vc = np.concatenate([rng.choice(np.array(_SPECIAL), n), rng.uniform(-2, 2, n), np.round(rng.uniform(-1, 1, n), 1)])
    wc = np.concatenate([rng.choice(np.array(_SPECIAL), n), rng.uniform(-3, 3, n), np.round(rng.uniform(-3, 3, n), 1)])
    for args in [(vp, wp, vc, wc), tuple(rng.permutation(a) for a in (vp, wp, vc, wc))]:
        v, w = vector.execute(*args, 0.1, limits)
        ref = [drive.execute(*t, 0.1, limits) for t in zip(*(a.tolist() for a in args), strict=True)]
        assert (_bits(v) == _bits([r[0] for r in ref])).all()
        assert (_bits(w) == _bits([r[1] for r in ref])).all()


@pytest.mark.parametrize(("seed", "limits"), [(0, DriveLimits()), (1, DriveLimits()), (2, ideal(DriveLimits())),
                                             (3, DriveLimits(delay_s=0.5, instant_reversal=False))])
def test_many_robot_step_equals_the_scalar_step(seed: int, limits: DriveLimits,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """world_step's array path (more than PAIR_SCAN_MAX robots) gives the scalar path's states, bit for bit:
    crowded robots in contact, posts and walls, the default (delayed, quantised) response model."""
    import world.sim as sim

    rng = np.random.default_rng([17, seed])
    n, side = 60, 9.0
    robots = tuple(RobotSpec(id=f"r{i}", role="leader" if i == 0 else "follower", x_m=float(0.6 * (i % 12) + 0.7),
                             y_m=float(1.2 * (i // 12) + 0.7), theta_deg=float(rng.uniform(-180, 180)))
                   for i in range(n))
    posts = tuple(Circle(x_m=float(x), y_m=float(y), r_m=0.05) for x, y in rng.uniform(0, side, (40, 2))
                  if min(math.hypot(x - r.x_m, y - r.y_m) for r in robots) > 0.35)
    walls = (Segment(x1_m=0.0, y1_m=0.0, x2_m=side, y2_m=0.0), Segment(x1_m=0.0, y1_m=0.0, x2_m=0.0, y2_m=side))
    scn = Scenario(name="many", robots=robots, goal=Goal(x_m=0.0, y_m=0.0), limits=limits,
                   obstacles=Obstacles(circles=posts, segments=walls))
    runs = []
    for limit in (10**9, 0):
        monkeypatch.setattr(sim, "PAIR_SCAN_MAX", limit)
        obs, state, crng, trace = obstacles_of(scn), initial_state(scn), np.random.default_rng(seed), []
        for _ in range(30):
            v, w = crng.uniform(-0.3, 0.75, n).tolist(), crng.uniform(-2.0, 2.0, n).tolist()
            state = world_step(state, {r.id: (a, b) for r, a, b in zip(scn.robots, v, w, strict=True)}, scn, obs)
            trace.append(repr(state))
        runs.append(trace)
    assert runs[0] == runs[1]
    assert "stalled=True" in "".join(runs[0])  # contacts did happen
