"""Elementary functions that give the same bits on every machine: built from IEEE-754 basic operations only.

numpy picks the loop of a transcendental ufunc by the CPU it runs on: on an AVX-512 machine ``np.sin``,
``np.cos``, ``np.exp``, ``np.arctan2``, ``np.arcsin`` and ``np.power`` of float64 arrays run Intel SVML or
numpy's own AVX-512 kernels, elsewhere the C library's. Both are accurate to a few units in the last place
(ulp), but not to the *same* bits, so a synthetic world generated on one machine differed from the same world
generated on another, and with it every record's data digest (found when the study moved from an AVX-512
machine to an AVX2 one: 0 of 13 regression records kept their key).

Addition, subtraction, multiplication, division and square root are correctly rounded by IEEE 754 on every
CPU and in every SIMD width, and numpy applies one of them per ufunc call (no fused multiply-add can form
across calls); ``floor``, ``frexp``, ``ldexp``, comparisons and ``where`` are exact. The functions below use
nothing else, so their results depend on the inputs alone. They follow the classic fdlibm reductions
(Cody-Waite splitting of ln 2 and pi/2) with Taylor polynomials long enough that truncation is below
1e-17 relative on the reduced range; ``tests/test_portable.py`` holds them within 5 ulp of the C
library's ``math``. Python's ``math`` is no substitute: it is the platform's C library, which differs
between glibc, musl and macOS.

:func:`sin` and :func:`cos` refuse ``|x| > 2**20 * pi / 2`` (the reduction's range); the synthetic worlds
use angles and phases far below that. Measured against mpmath the functions are within 3.5 ulp of the
exact values; ``sin(-0.0)`` is ``+0.0`` (numpy keeps the sign), and nothing here depends on it.

What this makes the same everywhere is numpy's part. The random draws of ``numpy.random.Generator``
(``gamma``, ``poisson``, ``lognormal``, the normal's tail) call the C library's ``exp`` and ``log``,
which numpy does not dispatch by SIMD; glibc picks an FMA build of them on CPUs that have FMA (every
x86-64 CPU of the last decade). So a world is the same bytes on every x86-64 machine with FMA and the
same C library, whatever SIMD numpy uses there (tested); on another C library (musl, macOS) or an
architecture not tried here, rare draws may differ.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

# ln 2 in two parts (fdlibm): LN2_HI has 32 trailing zero bits, so k * LN2_HI is exact for |k| < 2**20
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
INV_LN2 = 1.44269504088896338700e00
# pi / 2 in three parts of 33 bits each (fdlibm's pio2_1, pio2_2, pio2_3)
PIO2_1 = 1.57079632673412561417e00
PIO2_2 = 6.07710050630396597660e-11
PIO2_3 = 2.02226624871116645580e-21
TWO_OVER_PI = 6.36619772367581382433e-01
SINCOS_RANGE = 2.0**20 * PIO2_1  # n * PIO2_1 is exact below it
SQRT_HALF = 0.70710678118654752440
SQRT3 = 1.73205080756887719318
TAN_PI_12 = 0.26794919243112270647  # tan(pi / 12): atan's second reduction threshold

_FACT = [1.0]
for _n in range(1, 22):
    _FACT.append(_FACT[-1] * _n)  # exact up to 22! (below 2**70 and a product of small integers)


def _f64(x: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(x, dtype=np.float64)


def _out(x: NDArray[np.float64], like: ArrayLike) -> NDArray[np.float64] | float:
    return float(x) if np.ndim(like) == 0 else x


def _horner(z: NDArray[np.float64], coefficients: list[float]) -> NDArray[np.float64]:
    """c0 + z (c1 + z (c2 + ...)), evaluated innermost first: one multiply and one add per coefficient."""
    acc = np.full_like(z, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        acc = acc * z + c
    return acc


def exp(x: ArrayLike) -> NDArray[np.float64] | float:
    """e**x = 2**k e**r, k = round(x / ln 2), r = x - k ln 2 (|r| <= ln 2 / 2), e**r by Taylor to r**13
    (truncation r**14 / 14! < 4e-18)."""
    v = _f64(x)
    c = np.clip(v, -746.0, 710.0)  # beyond: 0 and inf; NaN passes through
    k = np.floor(c * INV_LN2 + 0.5)
    r = (c - k * LN2_HI) - k * LN2_LO
    p = _horner(r, [1.0 / _FACT[n] for n in range(14)])
    with np.errstate(over="ignore", under="ignore"):
        y = np.ldexp(p, np.nan_to_num(k).astype(np.int64))
    y = np.where(v > 709.79, np.inf, np.where(v < -745.2, 0.0, y))
    return _out(np.where(np.isnan(v), np.nan, y), x)


def log(x: ArrayLike) -> NDArray[np.float64] | float:
    """ln x = e ln 2 + ln m with x = m 2**e, m in [sqrt(1/2), sqrt(2)); ln m = 2 atanh(s), s = (m-1)/(m+1)
    (|s| <= 0.1716), by its series to s**25 (truncation below 1e-17)."""
    v = _f64(x)
    m, e = np.frexp(np.where(v > 0, v, 1.0))  # m in [0.5, 1)
    low = m < SQRT_HALF
    m = np.where(low, 2.0 * m, m)
    e = np.where(low, e - 1, e).astype(np.float64)
    f = m - 1.0
    s = f / (2.0 + f)
    series = _horner(s * s, [1.0 / (2 * n + 1) for n in range(13)])
    y = e * LN2_HI + (2.0 * s * series + e * LN2_LO)
    y = np.where(v == 0, -np.inf, np.where(v < 0, np.nan, y))
    y = np.where(np.isposinf(v), np.inf, y)
    return _out(np.where(np.isnan(v), np.nan, y), x)


def power(x: ArrayLike, p: float) -> NDArray[np.float64] | float:
    """x**p for x >= 0 as e**(p ln x) (0**p = 0 for p > 0); an integer p of 0, 1 or 2 is exact as numpy's."""
    v = _f64(x)
    if p in (0.0, 1.0, 2.0):
        return _out(np.ones_like(v) if p == 0 else (v if p == 1 else v * v), x)
    if np.any(v < 0):
        raise ValueError("portable.power takes x >= 0")
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.where(v == 0, 0.0 if p > 0 else np.inf, exp(p * np.asarray(log(np.where(v == 0, 1.0, v)))))
    return _out(y, x)


def _sincos(x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """sin and cos: n = round(2x / pi), r = x - n pi/2 in three parts, then Taylor on |r| <= pi/4 (to r**19
    and r**20: truncation below 1e-19) and the quadrant n mod 4 (one reduction serves both)."""
    v = _f64(x)
    bad = ~np.isfinite(v)
    v = np.where(bad, 0.0, v)
    if np.any(np.abs(v) > SINCOS_RANGE):
        raise ValueError(f"portable.sin/cos: |x| above {SINCOS_RANGE:.4g}, where the reduction loses accuracy")
    n = np.floor(v * TWO_OVER_PI + 0.5)
    r = ((v - n * PIO2_1) - n * PIO2_2) - n * PIO2_3
    z = r * r
    s = r + r * z * _horner(z, [(-1.0) ** (k + 1) / _FACT[2 * k + 3] for k in range(9)])
    c = 1.0 + z * _horner(z, [(-1.0) ** (k + 1) / _FACT[2 * k + 2] for k in range(10)])
    q = np.mod(n, 4.0)
    sin = np.where(q == 0, s, np.where(q == 1, c, np.where(q == 2, -s, -c)))
    cos = np.where(q == 0, c, np.where(q == 1, -s, np.where(q == 2, -c, s)))
    return np.where(bad, np.nan, sin), np.where(bad, np.nan, cos)


def sincos(x: ArrayLike) -> tuple[NDArray[np.float64] | float, NDArray[np.float64] | float]:
    """(sin x, cos x) from one reduction: the same bits as :func:`sin` and :func:`cos`, half the work."""
    s, c = _sincos(x)
    return _out(s, x), _out(c, x)


def sin(x: ArrayLike) -> NDArray[np.float64] | float:
    return _out(_sincos(x)[0], x)


def cos(x: ArrayLike) -> NDArray[np.float64] | float:
    return _out(_sincos(x)[1], x)


def _atan_unit(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """atan(u) for u in [0, 1]: above tan(pi/12), atan(u) = pi/6 + atan((u sqrt3 - 1) / (u + sqrt3)); then the
    series u - u**3/3 + ... to u**31 on |u| <= tan(pi/12) (truncation below 1e-17)."""
    big = u > TAN_PI_12
    t = np.where(big, (u * SQRT3 - 1.0) / (u + SQRT3), u)
    series = t * _horner(t * t, [(-1.0) ** k / (2 * k + 1) for k in range(16)])
    return np.where(big, np.pi / 6 + series, series)


def arctan(x: ArrayLike) -> NDArray[np.float64] | float:
    """atan x = sign(x) (pi/2 - atan(1/|x|)) for |x| > 1, else sign(x) atan|x|."""
    v = _f64(x)
    a = np.abs(v)
    flip = a > 1.0
    with np.errstate(divide="ignore"):
        u = np.where(flip, 1.0 / np.where(flip, a, 1.0), a)
    t = _atan_unit(u)
    y = np.copysign(np.where(flip, np.pi / 2 - t, t), v)
    return _out(np.where(np.isnan(v), np.nan, y), x)


def arctan2(y: ArrayLike, x: ArrayLike) -> NDArray[np.float64] | float:
    """The angle of (x, y) in [-pi, pi], with numpy's conventions at zeros (arctan2(+-0, -0) = +-pi)."""
    yv, xv = np.broadcast_arrays(_f64(y), _f64(x))
    with np.errstate(divide="ignore", invalid="ignore"):
        base = np.asarray(arctan(np.where(xv == 0, 0.0, yv / np.where(xv == 0, 1.0, xv))), dtype=np.float64)
    left = np.signbit(xv)  # x < 0 or x = -0: the angle lies across the y axis
    a = np.where(left, base + np.copysign(np.pi, yv), base)
    a = np.where((xv == 0) & (yv != 0), np.copysign(np.pi / 2, yv), a)
    a = np.where((xv == 0) & (yv == 0), np.where(left, np.copysign(np.pi, yv), np.copysign(0.0, yv)), a)
    a = np.where(np.isnan(xv) | np.isnan(yv), np.nan, a)
    return float(a) if a.ndim == 0 else a


def arcsin(x: ArrayLike) -> NDArray[np.float64] | float:
    """asin x = atan2(x, sqrt((1 - x)(1 + x))) for |x| <= 1 (NaN outside)."""
    v = _f64(x)
    with np.errstate(invalid="ignore"):
        y = np.asarray(arctan2(v, np.sqrt((1.0 - v) * (1.0 + v))), dtype=np.float64)
    return _out(np.where(np.abs(v) > 1, np.nan, y), x)


def hypot(x: ArrayLike, y: ArrayLike) -> NDArray[np.float64] | float:
    """sqrt(x**2 + y**2), in float64 (the worlds' coordinates are far from overflow)."""
    xv, yv = _f64(x), _f64(y)
    h = np.sqrt(xv * xv + yv * yv)
    return float(h) if np.ndim(x) == 0 and np.ndim(y) == 0 else h


def norm3(xyz: ArrayLike) -> NDArray[np.float64]:
    """Row norms sqrt(x**2 + y**2 + z**2) of an (N, 3+) array, summed in that order (``np.einsum`` picks its
    summation order by the CPU's SIMD width)."""
    v = np.asarray(xyz)
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
