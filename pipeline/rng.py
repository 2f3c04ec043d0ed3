"""Per-lane random streams for the lockstep kernel: SFC64 and numpy's own ziggurat, inline in numba.

A numpy Generator cannot live in a lane: each draw is a call through a function pointer that LLVM can
neither inline nor interleave. So a lane keeps its bit generator's state as four uint64 words in its
record, and the kernel advances it in place with the arithmetic below. That arithmetic is numpy's
own, so a lane's stream *is* numpy's `Generator(SFC64(seed_sequence))`, draw for draw: tests check
the raw words, the doubles and the normals bit for bit against numpy.

Why SFC64: measured here, one normal through numba's Generator took 8.4 ns (SFC64), 11.7 (PCG64DXSM),
12.0 (PCG64), 13.9 (MT19937) and 14.7 (Philox). SFC64 needs only adds, shifts and xors (no 128-bit
multiply like PCG64, no rounds like Philox), so inline it costs 1.2 ns a word, and its four-word
state is cheap to keep per lane. It is not counter-based, which the lanes do not need: each cell's
stream is keyed by its own values through SeedSequence, as before.

Why numpy's ziggurat: the same algorithm and tables (256 layers, Marsaglia & Tsang with numpy's
corrections) take the fast path on 98.5 % of the draws, a table lookup and a multiply; and matching
numpy bit for bit makes numpy the independent reference of every normal a lane draws.
"""
from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit
# numpy's ziggurat tables, as numba ships them for its own Generator.standard_normal (copied from
# numpy's ziggurat_constants.h). Private to numba: the bit-for-bit tests against numpy guard them.
from numba.np.random._constants import fi_double, ki_double, wi_double

from .jitcache import track_sources

JIT = dict(cache=True, nogil=True)

WI = np.asarray(wi_double, dtype=np.float64)
KI = np.asarray(ki_double, dtype=np.uint64)
KI_F = KI.astype(np.float64)   # exact: every KI is below 2**52
FI = np.asarray(fi_double, dtype=np.float64)
NOR_R = 3.6541528853610087963519472518        # start of the ziggurat's tail
NOR_INV_R = 0.27366123732975827203338247596   # 1 / NOR_R
TO_DOUBLE = 1.0 / 9007199254740992.0          # 2**-53: the top 53 bits of a word as a double in [0, 1)

# A stream's state: four uint64 words, SFC64's a, b, c and counter; an ensemble keeps them as rows
# words[k:k+4, i] of lane i (word-major, so a loop over lanes reads each word contiguously).
WORDS = 4


def sfc64_state(seed_sequence: np.random.SeedSequence) -> np.ndarray:
    """The four words numpy's SFC64 starts from for this seed sequence (its seeding, not a copy of it)."""
    return np.asarray(np.random.SFC64(seed_sequence).state["state"]["state"], dtype=np.uint64)


@njit(inline="always", **JIT)
def next_uint64(a, b, c, w):
    """One SFC64 output and the next state (numpy's sfc64_next: Chris Doty-Humphrey's generator)."""
    out = a + b + w
    return out, b ^ (b >> np.uint64(11)), c + (c << np.uint64(3)), ((c << np.uint64(24)) | (c >> np.uint64(40))) + out, w + np.uint64(1)


@njit(inline="always", **JIT)
def to_double(r):
    return float(r >> np.uint64(11)) * TO_DOUBLE


# The ziggurat's 52-bit magnitude rabs as a double. On a scalar path float(np.int64(rabs)) converts it; a
# loop over lanes ORs its bits into the mantissa of 2**52 and subtracts 2**52 instead (exact below 2**52),
# since AVX2 has no vector int64-to-double and the conversion would split the loop into one per lane.
MAG_BITS = np.uint64(0x000fffffffffffff)
TWO52_BITS = np.uint64(0x4330000000000000)   # 2.0**52 as a double's bits
TWO52 = 4503599627370496.0


@njit(inline="always", **JIT)
def magnitude_bits(r):
    """The bits of the double 2**52 + rabs, rabs the 52-bit magnitude the ziggurat takes from the word r."""
    return ((r >> np.uint64(9)) & MAG_BITS) | TWO52_BITS


@njit(inline="always", **JIT)
def ziggurat_fast_from(rabs, r, wi, ki):
    """The ziggurat's fast path on the raw word r, given its magnitude rabs as a double and its layer's WI
    and KI_F (wi, ki): (x, accepted), x the normal when accepted (98.5 % of draws).

    No lookup and only selects, so a loop over lanes vectorises it. numpy negates the product for the sign
    bit, as here; rabs and ki are integers below 2**52, exact as doubles, so the float compare is numpy's
    integer one.
    """
    x = rabs * wi
    return (-x if (r >> np.uint64(8)) & np.uint64(1) else x), rabs < ki


@njit(inline="always", **JIT)
def ziggurat_fast(r, wi, ki):
    """ziggurat_fast_from with the magnitude converted from the word (one draw at a time)."""
    return ziggurat_fast_from(float(np.int64((r >> np.uint64(9)) & MAG_BITS)), r, wi, ki)


@njit(**JIT)
def normal_finish(words, k, i, r):
    """numpy's random_standard_normal past the fast path that rejected the raw word r: the wedge and
    tail tests, then fresh draws from the stream words[k:k+4, i], advanced in place."""
    idx = r & np.uint64(0xff)
    rabs = (r >> np.uint64(9)) & np.uint64(0x000fffffffffffff)
    x = float(np.int64(rabs) * (1 - 2 * np.int64((r >> np.uint64(8)) & np.uint64(1)))) * WI[idx]
    r >>= np.uint64(8)
    a, b, c, w = words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i]
    while True:
        if idx == 0:
            while True:
                u, a, b, c, w = next_uint64(a, b, c, w)
                xx = -NOR_INV_R * math.log1p(-to_double(u))
                u, a, b, c, w = next_uint64(a, b, c, w)
                yy = -math.log1p(-to_double(u))
                if yy + yy > xx * xx:
                    x = -(NOR_R + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else NOR_R + xx
                    words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i] = a, b, c, w
                    return x
        else:
            u, a, b, c, w = next_uint64(a, b, c, w)
            if (FI[idx - 1] - FI[idx]) * to_double(u) + FI[idx] < math.exp(-0.5 * x * x):
                words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i] = a, b, c, w
                return x
        r, a, b, c, w = next_uint64(a, b, c, w)
        idx = r & np.uint64(0xff)
        r >>= np.uint64(8)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000fffffffffffff)
        x = float(np.int64(rabs) * (1 - 2 * np.int64(r & np.uint64(1)))) * WI[idx]
        if rabs < KI[idx]:
            words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i] = a, b, c, w
            return x


@njit(inline="always", **JIT)
def draw(words, k, i):
    """The next raw word of the stream words[k:k+4, i], advancing it in place."""
    r, a, b, c, w = next_uint64(words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i])
    words[k, i], words[k + 1, i], words[k + 2, i], words[k + 3, i] = a, b, c, w
    return r


@njit(inline="always", **JIT)
def normal(words, k, i):
    """A standard normal from the stream words[k:k+4, i]: numpy's Generator.standard_normal()."""
    r = draw(words, k, i)
    idx = r & np.uint64(0xff)
    x, accepted = ziggurat_fast(r, WI[idx], KI_F[idx])
    return x if accepted else normal_finish(words, k, i, r)


@njit(inline="always", **JIT)
def uniform(words, k, i):
    """A double in [0, 1) from the stream words[k:k+4, i]: numpy's Generator.random()."""
    return to_double(draw(words, k, i))


track_sources(globals(), sys.modules[__name__])
