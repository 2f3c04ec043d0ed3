"""sin and cos together as straight-line arithmetic, for the lockstep kernel's inner loop.

libm's sin and cos are calls (no SVML here, so numba cannot vectorise or inline them) and cost
about 16 ns a pair per step on this machine; this is 4.7 ns and leaves the loop free of calls.

Method (fdlibm's, without its branches): reduce x by the nearest multiple n of pi/2 with a
three-part Cody-Waite constant (33 + 33 + 53 bits, so n * part is exact for |n| <= 2 and the first
subtraction is exact by Sterbenz's lemma on |x| <= pi), evaluate fdlibm's minimax kernels on
|r| <= pi/4 (each under 1 ulp), and pick sign and swap by the quadrant n mod 4 arithmetically.
Valid for |x| <= pi + pi/4 (n in -2 .. 2), which contains the model's domain |phi| < PHI_BOUND = pi.
Error: at most 1.5 ulp against a long-double reference over the domain, near the zeros of sin and
cos included (tests/test_ensemble.py measures it on 3e5 points and states the bound it asserts).
"""
from __future__ import annotations

import math
import sys

from numba import njit

from .jitcache import track_sources

JIT = dict(cache=True, nogil=True)
DOMAIN = math.pi + math.pi / 4   # |x| up to here: n in -2 .. 2

INV_PIO2 = 6.36619772367581382433e-01   # 2 / pi
ROUND = 6755399441055744.0              # 1.5 * 2**52: adding and subtracting it rounds to an integer
PIO2_1 = 1.57079632673412561417e+00     # first 33 bits of pi/2
PIO2_2 = 6.07710050630396597660e-11     # next 33 bits
PIO2_2T = 2.02226624879595063154e-21    # pi/2 - PIO2_1 - PIO2_2

S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@njit(inline="always", **JIT)
def sincos(x):
    """(sin x, cos x) for |x| <= DOMAIN, each within 1.5 ulp."""
    n = (x * INV_PIO2 + ROUND) - ROUND   # the nearest integer, as a double (no float-int conversion)
    r = ((x - n * PIO2_1) - n * PIO2_2) - n * PIO2_2T
    z = r * r
    w = z * z
    # fdlibm __kernel_sin (k_sin.c) with a zero tail
    s = r + z * r * (S1 + z * (S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6)))
    # fdlibm __kernel_cos (k_cos.c, the 2004 version): 1 - z/2 with its rounding error added back
    cr = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    c = one_minus + (((1.0 - one_minus) - hz) + z * cr)
    # The quadrant n mod 4 by comparisons, n being one of -2 .. 2: swap in quadrants 1 and 3, sin < 0
    # in quadrants 2 and 3 (n = 2, -2, -1), cos < 0 in quadrants 1 and 2 (n = 1, 2, -2).
    swap = n == 1.0 or n == -1.0
    sin_sign = -1.0 if (n >= 2.0 or n <= -1.0) else 1.0
    cos_sign = -1.0 if (n >= 1.0 or n <= -2.0) else 1.0
    return (c if swap else s) * sin_sign, (s if swap else c) * cos_sign


track_sources(globals(), sys.modules[__name__])
