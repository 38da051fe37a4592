"""Sine, cosine and expm1 in plain arithmetic, so that numba loops over them vectorise.

``math.sin``, ``math.cos`` and ``math.expm1`` compile to calls of the C
library, one element at a time, which keeps a loop around them from using the
processor's vector units. These versions are polynomials and selects only, so
LLVM vectorises a loop over them like any arithmetic (the structured tree's
impedance, :mod:`hemolib.simulator.structured_tree`, runs over 4097 frequencies
per segment).

* :func:`sincos`: Cody-Waite reduction by pi/2 (pi/2 split in three parts, exact
  products for |x| < 2^20 pi/2) and fdlibm's minimax kernels on [-pi/4, pi/4];
  absolute error about 1e-16 for |x| < 1e5.
* :func:`expm1`: exp(y) - 1 by scaling y by 2^-7, a Taylor polynomial of degree
  12 and seven doublings expm1(2x) = expm1(x) (expm1(x) + 2); relative error
  below 1e-15 for -32 <= y <= 0 (the structured tree's arguments), growing to
  about 1e-14 at y = 32; wider arguments lose accuracy.
"""

from __future__ import annotations

import math

from numba import njit

_JIT = dict(cache=True, inline="always", error_model="numpy")

_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00  # first 33 bits of pi/2
_PIO2_2 = 6.07710050630396597660e-11  # next 33 bits
_PIO2_2T = 2.02226624879595063154e-21  # pi/2 - _PIO2_1 - _PIO2_2
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_S1, _S2, _S3, _S4, _S5, _S6 = _S
_C1, _C2, _C3, _C4, _C5, _C6 = _C

EXPM1_DOUBLINGS = 7
"""Doublings of :func:`expm1` (its argument is scaled by 2^-7)."""
_EXPM1_SCALE = 0.5**EXPM1_DOUBLINGS
_TAYLOR = tuple(1.0 / math.factorial(k) for k in range(2, 13))
_T2, _T3, _T4, _T5, _T6, _T7, _T8, _T9, _T10, _T11, _T12 = _TAYLOR


@njit(**_JIT)
def sincos(x):
    """(sin x, cos x) of a float x, |x| < 1e5 for full accuracy."""
    fn = math.floor(x * _INV_PIO2 + 0.5)
    r = ((x - fn * _PIO2_1) - fn * _PIO2_2) - fn * _PIO2_2T
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    w = z * z
    tail = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    half = 0.5 * z
    one = 1.0 - half
    c = one + (((1.0 - one) - half) + z * tail)
    n = int(fn) & 3  # quadrant: sin = s, c, -s, -c and cos = c, -s, -c, s
    sin_x = c if n & 1 else s
    cos_x = s if n & 1 else c
    if n & 2:
        sin_x = -sin_x
    if (n + 1) & 2:
        cos_x = -cos_x
    return sin_x, cos_x


@njit(**_JIT)
def expm1(y):
    """exp(y) - 1 of a float y, accurate near 0; -32 <= y <= 0 for full accuracy."""
    x = y * _EXPM1_SCALE
    e = x * (1.0 + x * (_T2 + x * (_T3 + x * (_T4 + x * (_T5 + x * (_T6 + x * (
        _T7 + x * (_T8 + x * (_T9 + x * (_T10 + x * (_T11 + x * _T12)))))))))))
    for _ in range(EXPM1_DOUBLINGS):
        e = e * (e + 2.0)
    return e
