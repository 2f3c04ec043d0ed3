"""numpy's SeedSequence and SFC64 seeding, written out over many cells at once (issue 18: a million cells).

A cell's two streams are `SFC64(child)` for the two children of `SeedSequence(base_seed, spawn_key=key)`
(studies/_paths.stream_seeds). Made cell by cell that costs 30 us: five SeedSequence and SFC64 objects
and their Python-level hashing. The arithmetic is plain uint32 and uint64 words, the same for every
cell but for the key's values, so here it runs as numpy array operations over the cells, with the
constants and the algorithm of numpy's bit_generator.pyx (SeedSequence: mix_entropy, generate_state)
and sfc64.h (sfc64_set_seed: the seed words, a counter of 1, twelve rounds). tests/test_ensemble.py
checks every word against numpy's own objects, edge cases included.
"""
from __future__ import annotations

import numpy as np

POOL = 4
INIT_A, MULT_A = np.uint32(0x43B0D7E5), np.uint32(0x931E8875)
INIT_B, MULT_B = np.uint32(0x8B51F9DD), np.uint32(0x58F38DED)
MIX_MULT_L, MIX_MULT_R = np.uint32(0xCA01F9DD), np.uint32(0x4973F715)
XSHIFT = np.uint32(16)
SFC64_ROUNDS = 12


def words32(n: int) -> list[int]:
    """numpy's _int_to_uint32_array: the 32-bit words of a non-negative int, least significant first."""
    if n < 0:
        raise ValueError("a seed or key value must be non-negative")
    out = [n & 0xFFFFFFFF]
    n >>= 32
    while n:
        out.append(n & 0xFFFFFFFF)
        n >>= 32
    return out


def _hashmix(value, h):
    value = value ^ h
    value = value * np.uint32(h * MULT_A)   # the constant is advanced before the multiply, as in numpy
    return value ^ (value >> XSHIFT)


def _mix(x, y):
    r = MIX_MULT_L * x - MIX_MULT_R * y
    return r ^ (r >> XSHIFT)


def pools(entropy: np.ndarray) -> np.ndarray:
    """SeedSequence.mix_entropy over cells: entropy (n, L) uint32, the assembled entropy of each (L of all
    equal) -> the pools (n, POOL)."""
    with np.errstate(over="ignore"):
        n, length = entropy.shape
        h = INIT_A
        mixer = np.empty((n, POOL), dtype=np.uint32)

        def hashmix(value):
            nonlocal h
            out = _hashmix(value, h)
            h = np.uint32(h * MULT_A)
            return out

        for i in range(POOL):
            mixer[:, i] = hashmix(entropy[:, i] if i < length else np.zeros(n, np.uint32))
        for src in range(POOL):
            for dst in range(POOL):
                if src != dst:
                    mixer[:, dst] = _mix(mixer[:, dst], hashmix(mixer[:, src]))
        for src in range(POOL, length):
            for dst in range(POOL):
                mixer[:, dst] = _mix(mixer[:, dst], hashmix(entropy[:, src]))
        return mixer


def generate_state(pool: np.ndarray, n_words64: int) -> np.ndarray:
    """SeedSequence.generate_state(n_words64, np.uint64) over cells: (n, POOL) -> (n, n_words64) uint64."""
    with np.errstate(over="ignore"):
        h = INIT_B
        out = np.empty((pool.shape[0], 2 * n_words64), dtype=np.uint32)
        for i in range(2 * n_words64):
            data = pool[:, i % POOL] ^ h
            h = np.uint32(h * MULT_B)
            data = data * h
            out[:, i] = data ^ (data >> XSHIFT)
        wide = out.astype(np.uint64)   # little-endian pairs of 32-bit words, as numpy views them
        return wide[:, 0::2] | (wide[:, 1::2] << np.uint64(32))


def sfc64_states(seed: np.ndarray) -> np.ndarray:
    """SFC64's seeding from generate_state(3): (n, 3) uint64 -> the four state words (n, 4) after 12 rounds."""
    a, b, c = seed[:, 0].copy(), seed[:, 1].copy(), seed[:, 2].copy()
    w = np.ones_like(a)
    with np.errstate(over="ignore"):
        for _ in range(SFC64_ROUNDS):
            out = a + b + w
            a, b, c, w = (b ^ (b >> np.uint64(11)), c + (c << np.uint64(3)),
                          ((c << np.uint64(24)) | (c >> np.uint64(40))) + out, w + np.uint64(1))
    return np.stack([a, b, c, w], axis=1)


def stream_states(base_seed: int, keys) -> np.ndarray:
    """The (n, 2, 4) SFC64 state words of each cell's two streams: children 0 and 1 of
    SeedSequence(base_seed, spawn_key=key), for integer keys (floats as their IEEE bits, _paths.value_key)."""
    base = words32(int(base_seed))
    run = base + [0] * (POOL - len(base)) if len(base) < POOL else base   # padded: the key follows
    rows = [[run + [w for v in key for w in words32(int(v))] + words32(child) for child in (0, 1)] for key in keys]
    out = np.empty((len(rows), 2, 4), dtype=np.uint64)
    by_length = {}
    for i, row in enumerate(rows):
        for child in (0, 1):
            by_length.setdefault(len(row[child]), []).append((i, child))
    for length, members in by_length.items():
        entropy = np.array([rows[i][child] for i, child in members], dtype=np.uint32).reshape(len(members), length)
        states = sfc64_states(generate_state(pools(entropy), 3))
        idx = np.array(members)
        out[idx[:, 0], idx[:, 1]] = states
    return out
