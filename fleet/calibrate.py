"""``fleet calibrate LOG... -o limits.toml``: fit the response model to a robot's recorded commands and poses.

The model is fleetmath/drive.py's (``[limits]``, ``schemas.config.DriveLimits``): a command delay in
whole ticks, saturation, quantisation, acceleration limits and instant reversal. The fit:

1. per robot and log, the measured speeds over each tick come from consecutive poses (the exact arc
   inverted: v = chord / dt * (w dt / 2) / sin(w dt / 2), w = wrapped heading change / dt), so
   whole-degree headings and millimetre positions (ARCOS SIPs) are fine;
2. the model's speeds come from the recorded commands through ``fleetmath.drive.execute`` behind a
   delay FIFO, as the world runs them, with a sub-tick part ``f`` of the delay as a blend of the
   n-tick and (n + 1)-tick responses (a robot whose delay is not a whole number of ticks);
3. the residuals are model minus measured, summed over windows of ``WINDOW`` ticks (displacement
   and heading change over 0.3 s: the quantisation of single-tick differences averages out);
   the whole delay n is searched, the speed limits read off the plateaus where the due command asked
   for more than the robot gave, and accel, decel, rotational accel and decel and f fitted by robust
   least squares (scipy), their uncertainty from the Jacobian at the solution; instant reversal and
   quantisation are kept or flipped by which fits better (quantisation over ``LONG_WINDOW`` ticks).
   A parameter the log does not excite (a limit never reached) keeps the log's own value.

The delay fitted and written is the robot's: a log of the realtime ``arcos`` backend shows a command one
tick later than the robot acts on it (``replay.compare_sim.PATH_TICKS``: the world sends a tick's commands
at its end), so that tick is the path's, taken from the log's run metadata, and not part of ``[limits]``.
Then ``fleet pioneer-sim`` serving the written table answers over the same path as the robot did, and the
agents are told what they are told of the robot itself.

The pose-prediction residuals are what an agent's delay predictor gets from the model: from each
measured pose, the model's speeds integrated 0.1, 0.5 and 1 s ahead, against the measured pose then.
Analysis, not recorded behaviour: numpy and scipy freely (the ``fleet`` package is outside the
numeric contract). Units: m, rad, s.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np

from fleetmath.drive import STOP, VelocityCommand, execute
from replay.compare_sim import RobotLog, load_limits, path_ticks, read_robot_logs
from schemas.config import DriveLimits, Scenario
from schemas.errors import FleetError
from world.kinematics import unicycle_step

__all__ = ["Dataset", "Fit", "calibrate", "datasets", "fit", "limits_toml", "prediction_errors"]

WINDOW = 3
"""Ticks per residual window."""
SIGMA_V = 0.01
"""Scale of the translational residuals [m/s]."""
SIGMA_W = math.radians(1.0)
"""Scale of the rotational residuals [rad/s]."""
MAX_DELAY_TICKS = 12
HORIZONS_S = (0.1, 0.5, 1.0)


class Dataset(NamedTuple):
    """One robot's stretch of a log: poses, commands and measured speeds per tick (arrays of N ticks)."""

    name: str
    dt_s: float
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    """Unwrapped heading [rad]."""
    cmd: list[VelocityCommand]
    """The command recorded for each tick (a stop where none was)."""
    inflight: tuple[VelocityCommand, ...]
    """Commands recorded in the ticks before the first one (the newest last)."""
    v0: float
    w0: float
    vm: np.ndarray
    """Measured speed over tick k (N - 1 values) [m/s]."""
    wm: np.ndarray
    """Measured turn rate over tick k [rad/s]."""
    ok: np.ndarray
    """Tick k is usable (the robot was not stalled at its end)."""
    path: int = 0
    """Ticks the log's backend adds between a command and the pose that shows it (``path_ticks``)."""


def _measured(x: np.ndarray, y: np.ndarray, th: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Speeds over each tick from consecutive poses, inverting the exact arc."""
    dth = np.diff(th)
    dx, dy = np.diff(x), np.diff(y)
    mid = th[:-1] + 0.5 * dth
    along = dx * np.cos(mid) + dy * np.sin(mid)
    half = 0.5 * dth
    safe = np.where(np.abs(half) > 1e-9, half, 1.0)
    arc = np.where(np.abs(half) > 1e-9, half / np.sin(safe), 1.0)
    return along * arc / dt, dth / dt


def _dataset(name: str, rlog: RobotLog, dt: float, window: int = 32, path: int = 0) -> Dataset | None:
    """The longest stretch of consecutive poses of ``rlog`` as a :class:`Dataset` (None: too short);
    ``path``: the ticks its backend adds to the robot's delay."""
    ticks = rlog.ticks
    if len(ticks) < 2:
        return None
    runs, start = [], 0
    for i in range(1, len(ticks) + 1):
        if i == len(ticks) or ticks[i] != ticks[i - 1] + 1:
            runs.append(ticks[start:i])
            start = i
    best = max(runs, key=len)
    if len(best) < window:
        return None
    poses = [rlog.poses[t] for t in best]
    x = np.array([p.x_m for p in poses])
    y = np.array([p.y_m for p in poses])
    th = np.unwrap(np.array([p.theta_rad for p in poses]))
    vm, wm = _measured(x, y, th, dt)
    t0 = best[0]
    depth = MAX_DELAY_TICKS + 1 + path
    inflight = tuple(rlog.cmds.get(t0 - depth + i, STOP) for i in range(depth))
    return Dataset(name=name, dt_s=dt, x=x, y=y, theta=th, cmd=[rlog.cmds.get(t, STOP) for t in best],
                   inflight=inflight, v0=poses[0].v_mps, w0=poses[0].w_radps, vm=vm, wm=wm,
                   ok=np.array([not p.stalled for p in poses[1:]]), path=path)


def datasets(logs: Sequence[str | Path], robots: Sequence[str] = ()) -> tuple[list[Dataset], DriveLimits]:
    """Every chosen robot's stretch of every log, and the first log's own limits (the starting point).

    Raises:
        FleetError: an unreadable log, a robot in none of them, or no usable stretch of poses.
    """
    out: list[Dataset] = []
    base: DriveLimits | None = None
    for log in logs:
        spec, rlogs = read_robot_logs(log)
        base = base or spec.scenario.limits
        for rid, rl in rlogs.items():
            if robots and rid not in robots:
                continue
            ds = _dataset(f"{Path(log).name}:{rid}", rl, spec.scenario.dt_s, path=path_ticks(spec.meta))
            if ds is not None:
                out.append(ds)
    if not out or base is None:
        which = f"robot {', '.join(robots)}" if robots else "robot"
        raise FleetError(f"no {which} with enough consecutive poses (32 ticks) in " + ", ".join(map(str, logs)))
    if len({d.dt_s for d in out}) > 1:
        raise FleetError("the logs have different ticks (dt_s): calibrate each on its own")
    return out, base


_CACHE: dict[tuple[int, DriveLimits, int], tuple[np.ndarray, np.ndarray]] = {}
"""Model speeds already computed during one fit (finite differences in f reuse them)."""


def model_speeds(ds: Dataset, lim: DriveLimits, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The model's executed (v, w) over each tick of ``ds`` with a robot delay of ``n`` whole ticks (and
    the ``ds.path`` ticks of its backend's path on top)."""
    key = (id(ds), lim, n)
    if key not in _CACHE:
        if len(_CACHE) > 256:
            _CACHE.clear()
        _CACHE[key] = _model_speeds(ds, lim, n)
    return _CACHE[key]


def _model_speeds(ds: Dataset, lim: DriveLimits, n: int) -> tuple[np.ndarray, np.ndarray]:
    n = max(0, n + ds.path)
    queue = list(ds.inflight[len(ds.inflight) - n:]) if n else []
    v, w = ds.v0, ds.w0
    m = len(ds.cmd) - 1
    vs, ws = np.empty(m), np.empty(m)
    for k in range(m):
        due = ds.cmd[k]
        if n:
            queue.append(due)
            due = queue.pop(0)
        v, w = execute(v, w, due[0], due[1], ds.dt_s, lim)
        vs[k], ws[k] = v, w
    return vs, ws


def blended_speeds(ds: Dataset, lim: DriveLimits, n: int, f: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's speeds with a delay of n + f ticks: (1 - f) of the n-tick response, f of the (n + 1)-tick."""
    v, w = model_speeds(ds, lim, n)
    if f <= 0.0:
        return v, w
    v1, w1 = model_speeds(ds, lim, n + 1)
    return (1.0 - f) * v + f * v1, (1.0 - f) * w + f * w1


LONG_WINDOW = 20
"""Ticks per window of the residuals that decide quantisation (a sub-unit offset shows over seconds)."""


def _windowed(a: np.ndarray, window: int = WINDOW) -> np.ndarray:
    return np.convolve(a, np.ones(window), mode="valid")


def _residuals(data: list[Dataset], lim: DriveLimits, n: int, f: float, window: int = WINDOW) -> np.ndarray:
    """Model minus measured speeds summed over sliding windows of ``window`` ticks, over their scale."""
    parts = []
    for ds in data:
        v, w = blended_speeds(ds, lim, n, f)
        ok = _windowed(ds.ok.astype(float), window) == window
        parts.append(((_windowed(v, window) - _windowed(ds.vm, window)) / (SIGMA_V * window))[ok])
        parts.append(((_windowed(w, window) - _windowed(ds.wm, window)) / (SIGMA_W * window))[ok])
    return np.concatenate(parts)


RATES = ("accel_mps2", "decel_mps2", "w_accel_radps2", "w_decel_radps2")
"""The parameters least squares fits (with the sub-tick delay part f); the speed limits are read off plateaus."""
LOWER = np.array([0.01, 0.01, 0.02, 0.02, 0.0])
UPPER = np.array([20.0, 20.0, 60.0, 60.0, 1.0])


def _with(base: DriveLimits, p: np.ndarray, **flags: bool) -> DriveLimits:
    return msgspec.structs.replace(base, **{k: float(x) for k, x in zip(RATES, p[:4], strict=True)}, **flags)


def _vector(lim: DriveLimits, f: float = 0.0) -> np.ndarray:
    return np.clip(np.array([*(getattr(lim, k) for k in RATES), f]), LOWER, UPPER)


def _cost(data: list[Dataset], lim: DriveLimits, n: int, f: float, window: int = WINDOW) -> float:
    r = _residuals(data, lim, n, f, window)
    return float(np.mean(np.log1p(r * r)))


class _Solved(NamedTuple):
    n: int
    p: np.ndarray
    cost: float
    jac: np.ndarray
    m: int


def _solve(data: list[Dataset], base: DriveLimits, n: int, p0: np.ndarray, max_nfev: int = 40) -> _Solved:
    """Robust least squares of the rates and the sub-tick delay part, the whole delay ``n`` fixed."""
    from scipy.optimize import least_squares

    def fun(p: np.ndarray) -> np.ndarray:
        return _residuals(data, _with(base, p), n, float(p[4]))

    res = least_squares(fun, np.clip(p0, LOWER, UPPER), bounds=(LOWER, UPPER), loss="soft_l1", f_scale=1.0,
                        diff_step=2e-3, x_scale="jac", max_nfev=max_nfev)
    return _Solved(n, res.x, float(res.cost), res.jac, len(res.fun))


def _delay_scan(data: list[Dataset], base: DriveLimits) -> int:
    """The whole delay that fits best with the starting limits."""
    costs = [_cost(data, base, n, 0.0) for n in range(MAX_DELAY_TICKS)]
    return int(np.argmin(costs))


def _plateau(data: list[Dataset], n: int, axis: int, limit: float) -> tuple[float, float, bool]:
    """A speed limit read off the log: the measured speed where the due command asked for more and the
    speed held still (value, sigma, observed); ``limit`` (the log's own) when no command reached it."""
    found = []
    for ds in data:
        meas = np.abs(ds.vm if axis == 0 else ds.wm)
        due = np.abs(np.array([c[axis] for c in ds.cmd[:-1]]))
        if (shift := n + ds.path) > 0:
            due = np.concatenate([np.zeros(shift), due[:-shift]])
        steady = np.abs(np.diff(meas, prepend=meas[0])) < 0.02 * max(limit, 1e-3)
        held = steady & np.roll(steady, 1) & np.roll(steady, -1)
        pick = held & (due > 1.05 * meas) & (meas > 0.5 * limit) & ds.ok
        found.append(meas[pick])
    vals = np.concatenate(found)
    if len(vals) < 3:
        return limit, 0.0, False
    return float(np.median(vals)), float(np.std(vals) / math.sqrt(len(vals))), True


class Fit(msgspec.Struct, frozen=True, kw_only=True):
    """The fitted response model and how well it fits."""

    limits: DriveLimits
    """The model to write: whole-tick delay, parameters the logs did not determine from ``base``."""
    base: DriveLimits
    params: dict[str, tuple[float, float, bool]]
    """name -> (value, sigma, observed) of the continuous parameters and the delay [s]."""
    delay_ticks: float
    """The fitted delay of the robot in ticks, n + f (sub-tick part included), without the path's."""
    flags: dict[str, str]
    """instant_reversal, quantise -> how the log decided it."""
    ticks: int
    logs: list[str]
    path: tuple[int, ...] = (0,)
    """The path ticks of the logs' backends (``path_ticks``), each once: the delay from a command to the
    pose that shows it is ``delay_ticks`` plus these."""


def _uncertainty(s: _Solved) -> np.ndarray:
    dof = max(1, s.m - len(s.p))
    jtj = s.jac.T @ s.jac
    cov = np.linalg.pinv(jtj) * (2.0 * s.cost / dof)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _observed(s: _Solved) -> np.ndarray:
    """Columns of the Jacobian that carry information (a parameter the data moves)."""
    norms = np.sqrt((s.jac * s.jac).sum(axis=0))
    return norms > 1e-6 * max(1.0, float(norms.max()))


def _best(data: list[Dataset], base: DriveLimits, n0: int) -> _Solved:
    """The fit at the scanned whole delay, and at its neighbour when the sub-tick part ends at a bound."""
    best = _solve(data, base, n0, _vector(base))
    f = float(best.p[4])
    n1 = n0 - 1 if f < 0.05 else n0 + 1 if f > 0.95 else -1
    if 0 <= n1 < MAX_DELAY_TICKS:
        s = _solve(data, base, n1, np.concatenate([best.p[:4], [0.9 if n1 < n0 else 0.1]]))
        if s.cost < best.cost:
            best = s
    return best


def _flag(data: list[Dataset], base: DriveLimits, s: _Solved, name: str) -> tuple[DriveLimits, _Solved, str]:
    """Keep or flip a boolean of the model by which fits the log better."""
    now = getattr(base, name)
    other = msgspec.structs.replace(base, **{name: not now})
    window = LONG_WINDOW if name == "quantise" else WINDOW
    c_now = _cost(data, _with(base, s.p), s.n, float(s.p[4]), window)
    c_other = _cost(data, _with(other, s.p), s.n, float(s.p[4]), window)
    if abs(c_now - c_other) <= 1e-9 * max(1.0, c_now):
        return base, s, f"{str(now).lower()} (not determined by the log: kept)"
    if c_other < c_now:
        s2 = _solve(data, other, s.n, s.p)
        return other, s2, f"{str(not now).lower()} (fits better: cost {c_other:.4g} vs {c_now:.4g})"
    return base, s, f"{str(now).lower()} (fits better: cost {c_now:.4g} vs {c_other:.4g})"


def _snap_w(w: float) -> float:
    """A rotational limit on whole deg/s when it is within 0.05 deg/s of one (ARCOS RVEL units), else 3 decimals."""
    deg = math.degrees(w)
    return math.radians(round(deg)) if abs(deg - round(deg)) < 0.05 else round(w, 3)


def _speed_limits(data: list[Dataset], base: DriveLimits, n: int) -> dict[str, tuple[float, float, bool]]:
    v = _plateau(data, n, 0, base.v_max_mps)
    w = _plateau(data, n, 1, base.w_max_radps)
    return {"v_max_mps": v, "w_max_radps": w}


def fit(data: list[Dataset], base: DriveLimits, logs: Sequence[str] = (), start: DriveLimits | None = None) -> Fit:
    """Fit the response model to ``data`` from ``start`` (default: ``DriveLimits()``, the documented P3-DX
    model); a parameter the data does not excite keeps its value in ``base`` (the log's own limits)."""
    _CACHE.clear()
    start = start or DriveLimits()
    n0 = _delay_scan(data, start)
    speeds = _speed_limits(data, base, n0)
    lim = msgspec.structs.replace(start, v_max_mps=round(speeds["v_max_mps"][0], 3),
                                  w_max_radps=_snap_w(speeds["w_max_radps"][0]))
    s = _best(data, lim, n0)
    flags = {}
    for name in ("instant_reversal", "quantise"):
        lim, s, flags[name] = _flag(data, lim, s, name)
    sig, obs = _uncertainty(s), _observed(s)
    params: dict[str, tuple[float, float, bool]] = {}
    values = {}
    for i, name in enumerate(RATES):
        values[name] = round(float(s.p[i]), 3) if obs[i] else getattr(base, name)
        params[name] = (float(s.p[i]), float(sig[i]), bool(obs[i]))
    params |= speeds
    f = float(s.p[4])
    dt = data[0].dt_s
    whole = s.n + (1 if f >= 0.5 else 0)
    params["delay_s"] = ((s.n + f) * dt, float(sig[4]) * dt, True)
    out = msgspec.structs.replace(lim, **values, delay_s=round(whole * dt, 6))
    _CACHE.clear()
    return Fit(limits=out, base=base, params=params, delay_ticks=s.n + f, flags=flags,
               ticks=sum(len(d.cmd) for d in data), logs=list(logs), path=tuple(sorted({d.path for d in data})))


def prediction_errors(ds: Dataset, lim: DriveLimits, horizons_s: Sequence[float] = HORIZONS_S,
                      sub_tick: float = 0.0) -> dict[float, float]:
    """RMS position error [m] of the model's pose ``h`` seconds ahead of each measured pose, per horizon.

    From the measured pose at tick k, the model's speeds (open loop from the commands, as an agent's
    delay predictor has them; ``sub_tick``: a fractional delay part on top of the limits') are
    integrated h / dt ticks (``world.kinematics.unicycle_step``) and compared with the pose at k + h.
    """
    n = round(lim.delay_s / ds.dt_s)  # the robot's; model_speeds adds the path's
    v, w = blended_speeds(ds, lim, n, sub_tick)
    out = {}
    for h_s in horizons_s:
        h = max(1, round(h_s / ds.dt_s))
        errs = []
        for k in range(len(v) - h + 1):
            if not ds.ok[k:k + h].all():
                continue
            x, y, th = float(ds.x[k]), float(ds.y[k]), float(ds.theta[k])
            for j in range(k, k + h):
                x, y, th = unicycle_step(x, y, th, float(v[j]), float(w[j]), ds.dt_s)
            errs.append((x - ds.x[k + h]) ** 2 + (y - ds.y[k + h]) ** 2)
        out[h_s] = float(np.sqrt(np.mean(errs))) if errs else math.nan
    return out


def residual_table(data: list[Dataset], lim: DriveLimits, sub_tick: float = 0.0) -> dict[float, float]:
    """:func:`prediction_errors` over every dataset together (RMS weighted by ticks)."""
    acc: dict[float, list[float]] = {h: [] for h in HORIZONS_S}
    for ds in data:
        for h, e in prediction_errors(ds, lim, HORIZONS_S, sub_tick).items():
            if not math.isnan(e):
                acc[h].append(e * e * len(ds.vm))
    total = sum(len(d.vm) for d in data)
    return {h: math.sqrt(sum(v) / total) if v else math.nan for h, v in acc.items()}


UNITS = {"accel_mps2": ("m/s^2", 1.0), "decel_mps2": ("m/s^2", 1.0), "v_max_mps": ("m/s", 1.0),
         "w_accel_radps2": ("deg/s^2", math.degrees(1.0)), "w_decel_radps2": ("deg/s^2", math.degrees(1.0)),
         "w_max_radps": ("deg/s", math.degrees(1.0)), "delay_s": ("s", 1.0)}


def report_lines(result: Fit, data: list[Dataset]) -> list[str]:
    """The fitted values with their uncertainty, the flags and the prediction residuals, as text."""
    dt = data[0].dt_s
    names = ", ".join(d.name for d in data)
    out = [f"calibrate: {len(data)} robot stretch(es), {result.ticks} ticks of {dt} s: {names}"]
    for name, (value, sigma, observed) in result.params.items():
        unit, k = UNITS[name]
        note = "" if observed else f" (not excited by the log: kept {getattr(result.base, name)})"
        out.append(f"  {name:16s} {value * k:10.4f} +- {sigma * k:.4f} {unit}{note}")
    n = round(result.limits.delay_s / dt)
    out.append(f"  delay            {result.delay_ticks:.2f} ticks: {n} whole ({result.limits.delay_s} s) + "
               f"{result.delay_ticks - n:+.2f} sub-tick")
    for path in (p for p in result.path if p):
        out.append(f"  link             + {path} tick(s) on the log's backend's path (the world sends a tick's "
                   f"commands at its end): {result.delay_ticks + path:.2f} ticks from a command to the pose "
                   f"that shows it; the written delay is the robot's")
    for name, how in result.flags.items():
        out.append(f"  {name:16s} {how}")
    rows = (("the log's own [limits]", result.base, 0.0), ("fitted, whole-tick delay", result.limits, 0.0),
            ("fitted, with the sub-tick part", result.limits, result.delay_ticks - n))
    out.append("pose prediction RMS error [m] at " + ", ".join(f"{h} s" for h in HORIZONS_S) + ":")
    for label, lim, sub in rows:
        if sub < 0:
            lim, sub = msgspec.structs.replace(lim, delay_s=(n - 1) * dt), 1.0 + sub
        errs = residual_table(data, lim, sub)
        out.append(f"  {label:32s} " + "  ".join(f"{errs[h]:.4f}" for h in HORIZONS_S))
    return out


def limits_toml(result: Fit) -> str:
    """The ``[limits]`` table of the fit, with what it came from as comments (a scenario or ``--limits`` takes it)."""
    lim = result.limits
    dt_note = "; ".join(f"{k} {v[0]:.5g} +- {v[1]:.2g}" for k, v in result.params.items())
    lines = [f"# fleet calibrate: the response model fitted to {', '.join(result.logs) or 'a log'} "
             f"({result.ticks} ticks)",
             f"# fitted delay {result.delay_ticks:.2f} ticks (the model runs whole ticks)"
             + "".join(f", + {p} tick(s) of the backend's path in the log" for p in result.path if p)
             + f"; {dt_note}",
             "[limits]"]
    for f in msgspec.structs.fields(DriveLimits):
        value = getattr(lim, f.name)
        lines.append(f"{f.name} = {str(value).lower() if isinstance(value, bool) else repr(float(value))}")
    return "\n".join(lines) + "\n"


def plot_fit(result: Fit, data: list[Dataset], out: Path) -> Path:
    """Commanded, measured and model v and w over time, one row per robot stretch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(data), 2, figsize=(13, 3.6 * len(data)), squeeze=False)
    n = round(result.limits.delay_s / data[0].dt_s)
    for row, ds in zip(axes, data, strict=True):
        t = np.arange(len(ds.vm)) * ds.dt_s
        v, w = model_speeds(ds, result.limits, n)
        cv = np.array([c[0] for c in ds.cmd[:-1]])
        cw = np.array([c[1] for c in ds.cmd[:-1]])
        for ax, c, m, mod, unit, k in ((row[0], cv, ds.vm, v, "v [m/s]", 1.0),
                                       (row[1], cw, ds.wm, w, "w [deg/s]", math.degrees(1.0))):
            ax.step(t, c * k, where="post", color="0.6", lw=1, label="commanded")
            ax.plot(t, m * k, ".", ms=2.5, color="C0", label="measured (poses)")
            ax.plot(t, mod * k, "-", lw=1, color="C3", label="fitted model")
            ax.set_ylabel(unit)
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
        row[0].set_title(ds.name)
        row[0].legend(fontsize="small", loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def calibrate(logs: Sequence[str | Path], robots: Sequence[str] = ()) -> tuple[Fit, list[Dataset]]:
    """Read ``logs`` and fit the model (see the module's docstring)."""
    data, base = datasets(logs, robots)
    return fit(data, base, [str(x) for x in logs]), data


def scenario_with_limits(scenario: str | Path, limits_file: str | Path, out_dir: Path) -> Path:
    """A copy of ``scenario`` whose ``[limits]`` table is ``limits_file``'s, written into ``out_dir``
    (``fleet up --limits``: the run's log then holds the scenario it ran, so replay reruns it).

    Raises:
        FleetError: an unreadable limits file or scenario.
    """
    import tomllib

    from replay.spec import to_toml

    lim = load_limits(limits_file)
    src = Path(scenario)
    try:
        data = tomllib.loads(src.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise FleetError(f"{src}: {getattr(exc, 'strerror', None) or exc}") from None
    data["limits"] = msgspec.to_builtins(lim)
    out = out_dir / src.name
    out.write_text(f"# {src.name} with the [limits] of {Path(limits_file).name} (fleet up --limits)\n"
                   + to_toml(data), encoding="utf-8")
    return out


def up_scenario(scenario: str, scn: Scenario, limits_file: str, out_dir: Path) -> tuple[str, Scenario]:
    """``fleet up --limits``: the scenario file and Scenario to run (unchanged without ``limits_file``).

    Raises:
        FleetError: an unreadable limits file.
    """
    if not limits_file:
        return scenario, scn
    path = scenario_with_limits(scenario, limits_file, out_dir)
    return str(path), msgspec.structs.replace(scn, limits=load_limits(limits_file))


def cmd_calibrate(a: argparse.Namespace) -> int:
    """Fit, print, write the limits file and the plot."""
    result, data = calibrate(a.logs, a.robot)
    print("\n".join(report_lines(result, data)))
    out = Path(a.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(limits_toml(result), encoding="utf-8")
    print(f"wrote {out} (a scenario's [limits], or fleet up --limits {out})")
    if not a.no_plot:
        print(f"wrote {plot_fit(result, data, Path(a.plot) if a.plot else out.with_suffix('.png'))}")
    return 0


def add_calibrate_parser(sub: argparse._SubParsersAction, epilog: str) -> None:  # type: ignore[type-arg]
    """``fleet calibrate LOG... -o limits.toml``."""
    c = sub.add_parser("calibrate", epilog=epilog,
                       help="fit the response model ([limits]: delay, accelerations, speed limits, reversal, "
                            "quantisation) to logs' commands and poses; write a [limits] file and a plot")
    c.add_argument("logs", nargs="+", metavar="LOG", help="MCAP logs (e.g. of scenarios/calibration.toml)")
    c.add_argument("-o", "--output", required=True, metavar="FILE", help="the [limits] TOML to write")
    c.add_argument("--robot", action="append", default=[], metavar="ID",
                   help="fit only this robot's poses (repeatable; default: every robot of the logs, one model)")
    c.add_argument("--plot", default="", metavar="FILE",
                   help="commanded vs measured v and w (default: FILE with .png)")
    c.add_argument("--no-plot", action="store_true", help="do not draw the figure")
    c.set_defaults(func=cmd_calibrate)
