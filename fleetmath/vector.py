"""Array versions of fleetmath's scalar kernels: the same bits, element for element.

Each function here repeats the scalar one's IEEE-754 operations in the same order on float64
numpy arrays (element-wise ``+ - * /``, comparisons, ``where``, ``rint``, ``fmod``, ``copysign``:
one correctly rounded or exact operation per element, docs/NUMERICS.md), and every branch of the
scalar code becomes a ``where``, so ``sincos(a)[0][k] == trig.sin(a[k])`` bit for bit (signed
zeros and NaNs included); tests/test_sim.py holds it. Python's ``min(a, b)`` and ``max(a, b)``
are mirrored by :func:`_pymin` / :func:`_pymax` (their tie and NaN rules differ from
``np.minimum``). For many robots at once (``world.sim``); one scalar call is cheaper for a few.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fleetmath import trig
from fleetmath.angles import TWO_PI
from fleetmath.drive import MM_PER_M

if TYPE_CHECKING:
    from schemas.config import DriveLimits

__all__ = ["execute", "sincos", "wrap"]

_RAD_TO_DEG = 180.0 / math.pi
"""What ``math.degrees`` multiplies by (CPython: ``x * (180.0 / pi)``)."""
_DEG_TO_RAD = math.pi / 180.0
"""What ``math.radians`` multiplies by (CPython: ``x * (pi / 180.0)``)."""


def _ksin(x: np.ndarray) -> np.ndarray:
    z = x * x
    return x + z * x * (trig._S1 + z * (trig._S2 + z * (trig._S3 + z * (trig._S4 + z * (trig._S5 + z * trig._S6)))))


def _kcos(x: np.ndarray) -> np.ndarray:
    z = x * x
    r = z * (trig._C1 + z * (trig._C2 + z * (trig._C3 + z * (trig._C4 + z * (trig._C5 + z * trig._C6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + z * r)


def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(``trig.sin``, ``trig.cos``) of every element of ``x`` [rad], the same bits."""
    x = np.asarray(x, dtype=np.float64)
    small = (x >= -trig._PIO4) & (x <= trig._PIO4)
    fn = (x * trig._INV_PIO2 + trig._ROUNDER) - trig._ROUNDER
    q = np.where(small, 0.0, np.mod(fn, 4.0))
    r = np.where(small, x, ((x - fn * trig._PIO2_1) - fn * trig._PIO2_2) - fn * trig._PIO2_3)
    s, c = _ksin(r), _kcos(r)
    sin = np.where(q == 0.0, s, np.where(q == 1.0, c, np.where(q == 2.0, -s, -c)))
    cos = np.where(q == 0.0, c, np.where(q == 1.0, -s, np.where(q == 2.0, -c, s)))
    bad = ~(small | np.isfinite(x))
    return np.where(bad, np.nan, sin), np.where(bad, np.nan, cos)


def wrap(a: np.ndarray) -> np.ndarray:
    """``fleetmath.angles.wrap`` of every element [rad] (finite), the same bits.

    ``math.remainder(a, 2 pi)`` is exact; so is ``fmod`` and, by Sterbenz's lemma, the one
    correction by 2 pi of a result in (pi, 2 pi) or (-2 pi, -pi); a result of exactly -pi or pi
    (the tie) is pi either way.
    """
    r = np.fmod(np.asarray(a, dtype=np.float64), TWO_PI)
    r = np.where(r > math.pi, r - TWO_PI, r)
    r = np.where(r < -math.pi, r + TWO_PI, r)
    return np.where(r == -math.pi, math.pi, r)


def _pymin(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Python's ``min(a, b)``: b when b < a, else a (ties and NaN as CPython)."""
    return np.where(b < a, b, a)


def _pymax(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Python's ``max(a, b)``: b when b > a, else a."""
    return np.where(b > a, b, a)


def _clamp(x: np.ndarray, limit: float) -> np.ndarray:
    return _pymax(-limit, _pymin(limit, x))


def _saturate(v: np.ndarray, w: np.ndarray, v_max: float, w_max: float) -> tuple[np.ndarray, np.ndarray]:
    av, aw = np.abs(v), np.abs(w)
    within = (av <= v_max) & (aw <= w_max)
    s = np.where(av > v_max, v_max / av, 1.0)
    s = np.where(aw > w_max, _pymin(s, w_max / aw), s)
    return np.where(within, v, _clamp(v * s, v_max)), np.where(within, w, _clamp(w * s, w_max))


def _quantise(v: np.ndarray, w: np.ndarray, limits: DriveLimits) -> tuple[np.ndarray, np.ndarray]:
    if not limits.quantise:
        return v, w
    kv = np.rint(v * MM_PER_M)  # round() is half-to-even, as rint; an int has no -0
    kv = np.where(kv == 0.0, 0.0, kv)
    kw = np.rint(w * _RAD_TO_DEG)
    kw = np.where(kw == 0.0, 0.0, kw)
    gv = np.where(v != 0.0, kv / MM_PER_M, 0.0)
    gw = np.where(w != 0.0, kw * _DEG_TO_RAD, 0.0)
    return _clamp(gv, limits.v_max_mps), _clamp(gw, limits.w_max_radps)


def _step_toward(prev: np.ndarray, target: np.ndarray, max_step: np.ndarray | float) -> np.ndarray:
    return np.where(target > prev, _pymin(target, prev + max_step), _pymax(target, prev - max_step))


def _rate_v(v_prev: np.ndarray, v_cmd: np.ndarray, dt: float, limits: DriveLimits) -> np.ndarray:
    accel, decel = limits.accel_mps2, limits.decel_mps2
    prod = v_prev * v_cmd
    rate = np.where(np.abs(v_cmd) >= np.abs(v_prev), accel, decel)
    same = _step_toward(v_prev, v_cmd, rate * dt)
    t_zero = np.abs(v_prev) / decel
    down = _step_toward(v_prev, v_cmd, decel * dt)
    through = np.copysign(_pymin(np.abs(v_cmd), accel * (dt - t_zero)), v_cmd)
    out = np.where((t_zero >= dt) | (v_cmd == 0.0), down, through)
    out = np.where((v_prev == 0.0) | (prod > 0.0), same, out)
    if limits.instant_reversal:
        out = np.where(prod < 0.0, v_cmd, out)
    return out


def _rate_w(w_prev: np.ndarray, w_cmd: np.ndarray, dt: float, limits: DriveLimits) -> np.ndarray:
    prod = w_prev * w_cmd
    grows = (prod >= 0.0) & (np.abs(w_cmd) > np.abs(w_prev))
    out = _step_toward(w_prev, w_cmd, np.where(grows, limits.w_accel_radps2, limits.w_decel_radps2) * dt)
    if limits.instant_reversal:
        out = np.where(prod < 0.0, w_cmd, out)
    return out


def execute(
    v_prev: np.ndarray, w_prev: np.ndarray, v_cmd: np.ndarray, w_cmd: np.ndarray, dt_s: float, limits: DriveLimits
) -> tuple[np.ndarray, np.ndarray]:
    """``fleetmath.drive.execute`` of every element (one response model for all), the same bits."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        v, w = _quantise(*_saturate(v_cmd, w_cmd, limits.v_max_mps, limits.w_max_radps), limits)
        return _rate_v(v_prev, v, dt_s, limits), _rate_w(w_prev, w, dt_s, limits)
