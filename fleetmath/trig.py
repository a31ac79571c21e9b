"""Deterministic sin, cos, atan2, acos and log: the same bits on every CPU, OS and libm.

Why not ``math``: CPython's ``math.sin`` and friends call the platform libm, and glibc on x86-64
picks an FMA or a non-FMA build of each function at load time. The two disagree in the last bit
for about 1 input in 1,500 (measured: ``benchmarks/numerics.py``), and macOS or musl libm differ
again; so does ``x ** 2`` (libm ``pow``, not ``x * x``). Everything here is built from IEEE-754
``+ - * /`` and ``math.sqrt``, each rounded once by CPython, never fused, so the result is fixed
by the inputs alone (docs/NUMERICS.md).

The algorithms are the classic fdlibm ones (Cody-Waite reduction by pi/2 in three parts, odd and
even minimax kernels on [-pi/4, pi/4], atan by range reduction to four breakpoints, log by
``f - f^2/2 + s R(s^2)``); errors are below 1 ulp on the ranges the project uses (tested against
the platform libm in ``tests/test_trig.py``). Arguments beyond |x| = 2^19 pi/2 lose accuracy but
stay deterministic; beyond 2^51 pi/2 the reduction is meaningless (but
still deterministic). Angles here are wrapped headings and sums of a few of them.
"""

from __future__ import annotations

import math

__all__ = ["acos", "atan", "atan2", "cos", "log", "sin", "sincos"]

_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of pi/2: n * _PIO2_1 is exact for |n| < 2^20
_PIO2_2 = 6.07710050630396597660e-11  # next 33 bits
_PIO2_3 = 2.02226624871116645580e-21  # next 33 bits
_PIO2_HI = 1.57079632679489655800e00
_PIO2_LO = 6.12323399573676603587e-17
_PI = 3.14159265358979311600e00
_PI_LO = 1.2246467991473532e-16
_PIO4 = 0.7853981633974483
_ROUNDER = 6755399441055744.0  # 1.5 * 2^52

_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

_ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01,
            1.57079632679489655800e00)
_ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17,
            6.12323399573676603587e-17)
_AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
       -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
       6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
       -3.65315727442169155270e-02, 1.62858201153657823623e-02)

_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_SQRT2 = 1.4142135623730951


def _reduce(x: float) -> tuple[float, float]:
    """(n mod 4, r) with x = n pi/2 + r, |r| <= pi/4 (about); n mod 4 as a float in {0, 1, 2, 3}.

    n = x 2/pi rounded to nearest with the 1.5 * 2^52 trick (exact for |x 2/pi| < 2^51).
    """
    fn = (x * _INV_PIO2 + _ROUNDER) - _ROUNDER
    return fn % 4.0, ((x - fn * _PIO2_1) - fn * _PIO2_2) - fn * _PIO2_3


def _ksin(x: float) -> float:
    """sin(x) for |x| <= pi/4."""
    z = x * x
    return x + z * x * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))


def _kcos(x: float) -> float:
    """cos(x) for |x| <= pi/4."""
    z = x * x
    r = z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    return w + (((1.0 - w) - hz) + z * r)


def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x) of an angle [rad], with one shared argument reduction."""
    if -_PIO4 <= x <= _PIO4:
        return _ksin(x), _kcos(x)
    if not math.isfinite(x):
        return math.nan, math.nan
    q, r = _reduce(x)
    s, c = _ksin(r), _kcos(r)
    if q == 0.0:
        return s, c
    if q == 1.0:
        return c, -s
    if q == 2.0:
        return -s, -c
    return -c, s


def sin(x: float) -> float:
    """sin of an angle [rad]."""
    if -_PIO4 <= x <= _PIO4:
        return _ksin(x)
    if not math.isfinite(x):
        return math.nan
    q, r = _reduce(x)
    if q == 0.0:
        return _ksin(r)
    if q == 1.0:
        return _kcos(r)
    return -_ksin(r) if q == 2.0 else -_kcos(r)


def cos(x: float) -> float:
    """cos of an angle [rad]."""
    if -_PIO4 <= x <= _PIO4:
        return _kcos(x)
    if not math.isfinite(x):
        return math.nan
    q, r = _reduce(x)
    if q == 0.0:
        return _kcos(r)
    if q == 1.0:
        return -_ksin(r)
    return -_kcos(r) if q == 2.0 else _ksin(r)


def atan(x: float) -> float:
    """arctangent [rad] in [-pi/2, pi/2]."""
    if x != x:
        return x
    ax = -x if x < 0.0 else x
    if ax < 0.4375:
        if ax < 1e-29:
            return x
        idx = -1
    elif ax < 1.1875:
        if ax < 0.6875:
            idx, ax = 0, (2.0 * ax - 1.0) / (2.0 + ax)
        else:
            idx, ax = 1, (ax - 1.0) / (ax + 1.0)
    elif ax < 2.4375:
        idx, ax = 2, (ax - 1.5) / (1.0 + 1.5 * ax)
    elif ax < 3.6893488147419103e19:
        idx, ax = 3, -1.0 / ax
    else:
        return _ATAN_HI[3] + _ATAN_LO[3] if x > 0.0 else -_ATAN_HI[3] - _ATAN_LO[3]
    z = ax * ax
    w = z * z
    s1 = z * (_AT[0] + w * (_AT[2] + w * (_AT[4] + w * (_AT[6] + w * (_AT[8] + w * _AT[10])))))
    s2 = w * (_AT[1] + w * (_AT[3] + w * (_AT[5] + w * (_AT[7] + w * _AT[9]))))
    if idx < 0:
        return x - x * (s1 + s2)
    r = _ATAN_HI[idx] - ((ax * (s1 + s2) - _ATAN_LO[idx]) - ax)
    return -r if x < 0.0 else r


def _atan2_inf(y: float, x: float) -> float:
    """atan2 when x or y is infinite (C99 Annex F special values)."""
    if math.isinf(y):
        a = _PIO2_HI if not math.isinf(x) else (_PIO2_HI / 2.0 if x > 0.0 else 3.0 * _PIO2_HI / 2.0)
        return math.copysign(a, y)
    return math.copysign(0.0 if x > 0.0 else _PI, y)


def atan2(y: float, x: float) -> float:
    """Angle [rad] in [-pi, pi] of the vector (x, y), as ``math.atan2`` defines it."""
    if x != x or y != y:
        return math.nan
    if y == 0.0:
        if math.copysign(1.0, x) > 0.0:
            return y  # +-0
        return math.copysign(_PI, y)
    if x == 0.0:
        return _PIO2_HI if y > 0.0 else -_PIO2_HI
    if math.isinf(x) or math.isinf(y):
        return _atan2_inf(y, x)
    a = atan(abs(y / x))
    if x > 0.0:
        return a if y > 0.0 else -a
    r = _PI - (a - _PI_LO)
    return r if y > 0.0 else -r


def acos(x: float) -> float:
    """arccosine [rad] in [0, pi] of x in [-1, 1] (nan outside)."""
    if not -1.0 <= x <= 1.0:
        return math.nan
    return atan2(math.sqrt((1.0 - x) * (1.0 + x)), x)


def log(x: float) -> float:
    """Natural logarithm of x > 0 (nan for x < 0, -inf at 0)."""
    if x != x or x < 0.0:
        return math.nan
    if x == 0.0:
        return -math.inf
    if math.isinf(x):
        return x
    m, e = math.frexp(x)  # x = m 2^e, 0.5 <= m < 1: exact
    if m < _SQRT2 / 2.0:
        m, e = m * 2.0, e - 1
    f = m - 1.0  # exact (Sterbenz)
    k = float(e)
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG[1] + w * (_LG[3] + w * _LG[5]))
    t2 = z * (_LG[0] + w * (_LG[2] + w * (_LG[4] + w * _LG[6])))
    r = t2 + t1
    hfsq = 0.5 * f * f
    return k * _LN2_HI - ((hfsq - (s * (hfsq + r) + k * _LN2_LO)) - f)
