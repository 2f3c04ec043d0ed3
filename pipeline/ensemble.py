"""The lockstep ensemble kernel: many noisy paths of Eqs. (4)-(5) advanced together, one step a round.

The scalar kernel (reference.evolve) is latency-bound: each step waits for the last one's sin, cos and
normal, and those are library calls. Here a round visits every lane once, so the lanes' independent
chains overlap in the core's pipelines, and nothing in a round is a call: the normals and uniforms
are inline SFC64 with numpy's ziggurat (rng.py), sin and cos a polynomial (trig.py).

Each lane is one path, with exactly what reference.evolve keeps for one path:
  states[i]   a kernels.STATE record (t, v, phi, flowing, Schmitt trigger, streak, trajectory clock)
  accs[i]     a kernels.ACCUMULATORS record (time integrals, rest time, stops, extremes, longest runs)
  lanes[i]    a LANE record: the path's own coefficients, omega, the end of this segment, where its
              trajectory goes, and its status
  words[:, i] its two streams: normals in words 0-3, bridge uniforms in words 4-7 (rng.py)
A lane touches only its own records and its own streams, and its arithmetic is the same whichever
lanes share the call (no fast-math, no reduction across lanes): a cell's numbers do not depend on
its neighbours, on the chunking or on the number of workers.

Lanes are masked, not branched out: the vectorised pass computes every lane's flowing step and
keeps it only where the step is ordinary (a select). Whatever is not ordinary (a rest phase, a stop
and its bridge uniform, a release, a Schmitt extreme, a trajectory sample, a failure, the end of a
segment) flags the lane for _full_step, which does that lane's step as reference.evolve does: rare in
continuous flow, once per rest phase and stop in stick-slip. Failed and finished lanes stay in the
passes, masked, and are never advanced again.
"""
from __future__ import annotations

import math
import sys
from enum import IntEnum

import numpy as np
from numba import njit

from . import kernels, model, rng, schemes, status, trig
from .jitcache import track_sources
from .kernels import (ACCUMULATORS, BRIDGE_CUTOFF, STATE, bridge_crossed, drift, drum_rate, end_flowing_phase,
                      flow_integrals, flowing_at_end, record_sample, relaxation_rate, rest_integrals, rest_phase,
                      tally_extreme)
from .schemes import SIEM
from .status import Status

JIT = dict(cache=True, nogil=True)

LANE = np.dtype([
    ("phi_s", "f8"), ("tan_phi_d", "f8"), ("dOm", "f8"),   # model.Coefficients of the lane's cell
    ("noise", "f8"),      # Delta sqrt(dt / m_sub): the amplitude of one normal
    ("rate", "f8"),       # model.bridge_rate(Delta, dt): crossing chance exp(-rate v v')
    ("omega", "f8"),      # the drum, for this segment: kernels.drum_rate(omega, omega_rate, t), t the path's time
    ("omega_rate", "f8"), # d omega / dt (a ramp; 0: a constant drum)
    ("level", "f8"),      # the Schmitt band's centre, for this segment
    ("t_stop", "f8"),     # the segment ends within half a step of t_stop
    ("traj_row", "i8"),   # row of `traj` this lane samples into, -1: none
    ("phase_row", "i8"),  # row of `phases` this lane logs its flowing phases into, -1: none
    ("n_phases", "i8"),   # phases logged into that row so far (beyond its length: lost, and counted)
    ("status", "i8"),     # a Status; a lane that is not OK is never advanced again
])
STREAM_WORDS = 2 * rng.WORDS   # normals, then uniforms
# The passes run over a multiple of LANE_BLOCK lanes, the extra ones idle (never running, never
# flagged): LLVM's vector loops take 4 lanes at a time (256 bits) and leave the rest to a scalar loop that
# costs 2-4 times as much per lane. One lane alone is cheaper unpadded (measured: docs/benchmarks.md, run N).
LANE_BLOCK = 4
MIN_PADDED = 2
# Lanes a round takes at once, and so the length of a row of its tables (P_SIZE): 256 lanes' round data are
# about 90 KB, over a 32 KB L1; in blocks of 32, a stick-slip lane-step took 18 % less time on Zen 3,
# continuous flow 7 % (docs/benchmarks.md, run K). With the tables, blocks of 16, 64 or 128 were no faster
# (run N).
ROUND_LANES = 32
GAUSS, UNIF = 0, rng.WORDS     # offsets of the two streams in a lane's words


EnsembleConfig = kernels.PathConfig   # what all lanes of a call share: the step and the observables' definitions


def new_lanes(n: int):
    """(states, accs, lanes, words) for n paths at rest at phi = 0, t = 0; the caller fills them in."""
    return np.zeros(n, STATE), np.zeros(n, ACCUMULATORS), np.zeros(n, LANE), np.zeros((STREAM_WORDS, n), np.uint64)


def lane_constants(lanes, i, p, Delta, dt, m_sub):
    """Lane i's coefficients from a model.Params p at noise Delta and step dt."""
    lanes[i]["phi_s"], lanes[i]["tan_phi_d"], lanes[i]["dOm"] = p.phi_s, p.tan_phi_d, p.dOm
    lanes[i]["noise"] = Delta * math.sqrt(dt / m_sub)
    lanes[i]["rate"] = float(model.bridge_rate(Delta, dt)) if Delta > 0.0 else 0.0


def seed_lane(words, i, gauss: np.random.SeedSequence, unif: np.random.SeedSequence):
    words[GAUSS:GAUSS + rng.WORDS, i] = rng.sfc64_state(gauss)
    words[UNIF:UNIF + rng.WORDS, i] = rng.sfc64_state(unif)


class StepOutcome(IntEnum):
    """What _full_step did with a lane."""

    STEPPED = 0   # took its step and runs on
    ENDED = 1     # reached the end of its segment
    FAILED = 2    # failed (its status says how): never advanced again


STEPPED, ENDED, FAILED = StepOutcome.STEPPED, StepOutcome.ENDED, StepOutcome.FAILED

# The round's working set is one flat table of doubles a block of lanes, row r holding lane i at
# P[r + i], r a multiple of ROUND_LANES (the rows below are those offsets), and one of words. So every
# array a pass touches is one of two objects, at offsets LLVM knows at compile time: it proves the rows
# apart and vectorises with no runtime alias check. With a dozen separate arrays it needed hundreds of
# checks, and their cost made its vector loops start only from 32 to 56 lanes, so a block of 32 lanes
# ran some passes as scalar loops (docs/benchmarks.md, run N).
N_ROWS = 40
(  # the lane's constants for the call, and its flags
 P_TAN, P_DOM, P_PHI_S, P_OMEGA, P_OMEGA_RATE, P_NOISE, P_T_LAST, P_RUN, P_FLOWING, P_LOW, P_HIGH, P_RATE, P_NEXT,
 P_MODE, P_GO, P_DRAW, P_V_SAFE,
 # its state, its integrals over this call, and the common pass's flag
 P_V, P_PHI, P_T, P_EXT, P_TIME, P_APHI, P_APHI2, P_AV, P_PEAK, P_ANOISE, P_FLAG,
 # the common pass's scratch: the flowing step, then what the lane keeps or advances to
 P_V1, P_PHI1, P_NEW_V, P_NEW_PHI, P_NEW_T, P_NEW_EXT, P_NEW_PEAK,
 # the draw pass's scratch: the normals' sum, its layer's constants, and which lanes (still) draw
 P_XI, P_NEW_XI, P_WI, P_KI, P_DRAWING) = range(0, N_ROWS * ROUND_LANES, ROUND_LANES)
P_SIZE = N_ROWS * ROUND_LANES
# P_GO: running and flowing; P_DRAW: that, with noise. Derived from P_RUN and P_FLOWING by _set_go
# whenever those change, so that the hot loops read one row instead of three.
# The words: the two streams, rng.WORDS rows each (rng's calls read them as W, U[:U_STREAMS] shaped
# (STREAM_WORDS, ROUND_LANES)), then each draw's raw word and its magnitude's bits.
U_STREAMS = STREAM_WORDS * ROUND_LANES
U_RAW, U_MAG = U_STREAMS, U_STREAMS + ROUND_LANES
U_SIZE = U_STREAMS + 2 * ROUND_LANES
U_A, U_B, U_C, U_W = range(GAUSS * ROUND_LANES, (GAUSS + rng.WORDS) * ROUND_LANES, ROUND_LANES)   # the normals' stream


@njit(inline="always", **JIT)
def flow_step(v, phi, tan_phi_d, dOm, omega, noise, xi, dt, explicit):
    """One semi-implicit Euler-Maruyama step while flowing (Eqs. 4-5, chi = 1); with `explicit`, explicit
    Euler-Maruyama (phi with the old v). The same expression in the round's common pass and in _full_step,
    so a step's numbers do not depend on which takes it. Returns (v', phi', cos phi)."""
    s, c = trig.sincos(phi)
    v1 = v + drift(v, s, c, tan_phi_d, dOm) * dt
    v1 = v1 + noise * xi
    return v1, phi + (omega - (v if explicit else v1)) * dt, c


@njit(inline="always", **JIT)
def _set_go(P, i):
    go = P[P_RUN + i] > 0.0 and P[P_FLOWING + i] > 0.0
    P[P_GO + i] = 1.0 if go else 0.0
    P[P_DRAW + i] = 1.0 if (go and P[P_NOISE + i] > 0.0) else 0.0


@njit(**JIT)
def _schmitt_window(P, i, mode, level, band, phi_bound):
    """phi' may stay in [low, high] without the trigger recording or changing mode (kernels.schmitt):
    tracking a maximum (mode +1) it records when phi falls below level - band, tracking a minimum when
    phi rises above level + band; in mode 0 it starts on leaving the band. The window also ends inside the
    domain, |phi'| < phi_bound (the next double towards 0 is the last one inside), so that the common pass
    tests both at once."""
    P[P_MODE + i] = mode
    P[P_LOW + i] = max(level - band if mode >= 0 else -np.inf, np.nextafter(-phi_bound, 0.0))
    P[P_HIGH + i] = min(level + band if mode <= 0 else np.inf, np.nextafter(phi_bound, 0.0))


@njit(**JIT)
def evolve_lanes(states, accs, lanes, words, cfg, traj, sample_dt, phases):
    """Advance every OK lane to its lanes[i].t_stop, in lockstep rounds of ROUND_LANES lanes at a time;
    returns the lanes that failed (see _evolve_block). Lanes are independent, so the blocks change no
    number: they keep a round's working set (some 40 values a lane) in the core's L1 cache."""
    n, failed = states.shape[0], 0
    for a in range(0, n, ROUND_LANES):
        b = min(n, a + ROUND_LANES)
        failed += _evolve_block(states[a:b], accs[a:b], lanes[a:b], words[:, a:b], cfg, traj, sample_dt, phases)
    return failed


@njit(**JIT)
def _evolve_block(states, accs, lanes, words, cfg, traj, sample_dt, phases):
    """Advance every OK lane (at most ROUND_LANES) to its lanes[i].t_stop, in lockstep rounds; returns the
    lanes that failed.

    The physics of each lane is reference.evolve's (see there): semi-implicit Euler-Maruyama while
    flowing, v' = v + drift dt + noise xi, phi' = phi + (omega - v') dt (xi the sum of m_sub normals;
    with cfg.explicit, explicit Euler-Maruyama: phi' = phi + (omega - v) dt);
    a stop when phi' <= phi_s and v' <= 0 or by the Brownian-bridge chance; exact rigid rotation at
    rest, one rest phase a round; the same statistics. traj: (rows, n, 3) samples (t, v, phi) every
    sample_dt for lanes with traj_row >= 0 (their states' next_sample set by the caller). phases:
    (rows, n, 2), the (start, end) times of each flowing phase that ends in a stop, for lanes with
    phase_row >= 0; the caller empties a row (n_phases = 0) before it fills up.

    A round is three passes over the lanes: the normals of the flowing lanes, the ordinary step of every
    lane as selects, then the exact step (_full_step) of the lanes the second pass flagged. The hot
    values live in the tables P and U for the call (see P_SIZE); the records get them back at its end.

    The first two passes are written out here rather than called: numba counts a reference for every
    array a function takes, inlined or not, and those locked adds and subtracts, a dozen or two a round,
    were 90 % of a one-lane round (a locked instruction also waits for every store before it;
    docs/benchmarks.md).
    """
    dt, m_sub, band, phi_bound, explicit = cfg.dt, cfg.m_sub, cfg.band, cfg.phi_bound, cfg.explicit
    n = states.shape[0]
    m = n if n < MIN_PADDED else -(-n // LANE_BLOCK) * LANE_BLOCK   # padded (see LANE_BLOCK)
    P = np.zeros(P_SIZE)
    U = np.zeros(U_SIZE, np.uint64)
    W = U[:U_STREAMS].reshape((STREAM_WORDS, ROUND_LANES))   # the streams, as rng's calls take them
    Uf = U.view(np.float64)   # the same memory: rng.magnitude_bits as doubles
    opaque_zero = np.uint64(m_sub) >> np.uint64(63)   # 0, as a value LLVM cannot fold (m_sub is a runtime int)
    W[:, :n] = words
    started = np.zeros(n, np.bool_)   # lanes this call advances (not failed before it)
    for i in range(n):
        ln, st, acc = lanes[i], states[i], accs[i]
        started[i] = ln.status == Status.OK
        P[P_TAN + i], P[P_DOM + i], P[P_PHI_S + i], P[P_OMEGA + i] = ln.tan_phi_d, ln.dOm, ln.phi_s, ln.omega
        P[P_OMEGA_RATE + i] = ln.omega_rate
        P[P_NOISE + i], P[P_T_LAST + i] = ln.noise, ln.t_stop - 0.5 * dt   # within half a step of t_stop
        P[P_RUN + i] = 1.0 if started[i] else 0.0
        P[P_FLOWING + i] = 1.0 if st.flowing else 0.0
        _set_go(P, i)
        # Without the bridge a stop needs v' <= 0: an infinite rate makes every v' > 0 step ordinary.
        P[P_RATE + i] = ln.rate if (cfg.bridge and ln.noise > 0.0) else np.inf
        P[P_NEXT + i] = st.next_sample if ln.traj_row >= 0 else np.inf
        _schmitt_window(P, i, st.mode, ln.level, band, phi_bound)
        # |v| up to this keeps dt * relaxation_rate(v, c, dOm) <= SIEM.stability whatever cos phi, with a factor
        # 4 to spare for rounding: the common pass tests |v| against it, and a lane beyond it takes the exact
        # step's own test (no flow of the model comes near: v ~ omega, the bound ~ 1e4 at dt = 1e-3).
        P[P_V_SAFE + i] = 0.25 * SIEM.stability / (2.0 * ln.dOm * dt) if ln.dOm > 0.0 else np.inf
        P[P_V + i], P[P_PHI + i], P[P_T + i], P[P_EXT + i] = st.v, st.phi, st.t, st.ext
        # This call's integrals start from 0 and join the totals at its end, as in reference.evolve: small
        # partial sums, and the same rounding as the reference when a path runs in segments.
        P[P_PEAK + i] = acc.phi_peak
    failed = 0
    running = np.sum(started)
    # A call whose lanes all have Delta = 0 draws nothing, and the first pass would only copy each lane's
    # stream and xi onto themselves: it is skipped, a third of a noiseless round (docs/benchmarks.md).
    draws = m_sub if np.any(P[P_NOISE:P_NOISE + n] > 0.0) else 0
    while running > 0:
        # 1. xi: the sum of m_sub normals for each lane that flows and runs (others draw nothing), numpy's
        # ziggurat (rng.py) in four steps per normal: advance the streams of the drawing lanes (selects:
        # a lane that does not draw keeps its stream) and keep each raw word; look up the ziggurat's
        # tables for each word (a scalar loop: vector gathers cost more than the whole rest here); the
        # fast path as selects (98.5 % of draws); then, in a round that has them, the rejected draws,
        # finished one by one. The first and third vectorise (the lookups merged into the fast path's loop made
        # the pass 3.0 ns a lane against 2.7: docs/benchmarks.md).
        for j in range(draws):
            for i in range(m):
                a, b, c, w = U[U_A + i], U[U_B + i], U[U_C + i], U[U_W + i]
                drawing = (P[P_DRAW + i] > 0.0) & (P[P_T + i] < P[P_T_LAST + i])
                r, a1, b1, c1, w1 = rng.next_uint64(a, b, c, w)
                # A kept word xor a zero LLVM cannot see: stored where it was loaded, the word itself would
                # be a masked store (see P_NEW_V); this one is a blend and a plain store.
                U[U_A + i] = a1 if drawing else a ^ opaque_zero
                U[U_B + i] = b1 if drawing else b ^ opaque_zero
                U[U_C + i] = c1 if drawing else c ^ opaque_zero
                U[U_W + i] = w1 if drawing else w ^ opaque_zero
                U[U_RAW + i] = r
                P[P_DRAWING + i] = 1.0 if drawing else 0.0
            for i in range(m):
                r = U[U_RAW + i]
                idx = r & np.uint64(0xff)
                P[P_WI + i] = rng.WI[idx]
                P[P_KI + i] = rng.KI_F[idx]
                U[U_MAG + i] = rng.magnitude_bits(r)
            rejected = 0
            for i in range(m):
                x, accepted = rng.ziggurat_fast_from(Uf[U_MAG + i] - rng.TWO52, U[U_RAW + i], P[P_WI + i], P[P_KI + i])
                drawing = P[P_DRAWING + i] > 0.0
                kept = P[P_XI + i]
                total = x if j == 0 else kept + x
                P[P_NEW_XI + i] = total if (drawing & accepted) else kept
                reject = drawing & ~accepted
                P[P_DRAWING + i] = 1.0 if reject else 0.0
                rejected += 1 if reject else 0
            for i in range(m):
                P[P_XI + i] = P[P_NEW_XI + i]
            if rejected:
                for i in range(m):
                    if P[P_DRAWING + i] > 0.0:
                        x = rng.normal_finish(W, GAUSS, i, U[U_RAW + i])
                        P[P_XI + i] = x if j == 0 else P[P_XI + i] + x
        # 2. The step of every lane whose step is ordinary, as selects in two loops that LLVM vectorises: the
        # flowing step of every lane, then the test and what each lane keeps. (In one loop, the body of some
        # 270 instructions for four lanes filled the core's reorder buffer, and rounds could not overlap.)
        # Ordinary: running and flowing, stable, inside the domain, no stop possible (phi' > phi_s, or
        # v' > 0 with a bridge crossing chance below exp(-BRIDGE_CUTOFF)), phi' inside the Schmitt window
        # of its mode (no extreme recorded, no mode change) and no trajectory sample due. Every other
        # running lane is flagged, unchanged; most rounds of a continuous flow flag none.
        for i in range(m):
            omega = drum_rate(P[P_OMEGA + i], P[P_OMEGA_RATE + i], P[P_T + i] + 0.5 * dt)   # its mean over the step
            P[P_V1 + i], P[P_PHI1 + i], _ = flow_step(P[P_V + i], P[P_PHI + i], P[P_TAN + i], P[P_DOM + i], omega,
                                                      P[P_NOISE + i], P[P_XI + i], dt, explicit)
        flagged = 0
        for i in range(m):
            v, phi, t, ext, v1, phi1 = P[P_V + i], P[P_PHI + i], P[P_T + i], P[P_EXT + i], P[P_V1 + i], P[P_PHI1 + i]
            mode = P[P_MODE + i]
            # Conservative where cheaper (the domain inside the window, stability as |v| <= P_V_SAFE): a lane
            # it flags takes the exact step, which gives the same numbers.
            ordinary = ((P[P_GO + i] > 0.0) & (t < P[P_T_LAST + i]) & (abs(v) <= P[P_V_SAFE + i])
                        & ((phi1 > P[P_PHI_S + i]) | ((v1 > 0.0) & (P[P_RATE + i] * v * v1 >= BRIDGE_CUTOFF)))
                        & (phi1 >= P[P_LOW + i]) & (phi1 <= P[P_HIGH + i]) & (t + dt < P[P_NEXT + i]))
            follows = ((mode > 0.0) & (phi1 > ext)) | ((mode < 0.0) & (phi1 < ext))
            # The kept-or-advanced state goes to the P_NEW_ rows and a plain loop copies it back: a select
            # stored where its kept operand was loaded becomes a masked store (the kept value's store is
            # dropped as a no-op), which AMD's Zen cores microcode at about 12 cycles each (run G).
            P[P_NEW_V + i] = v1 if ordinary else v
            P[P_NEW_PHI + i] = phi1 if ordinary else phi
            P[P_NEW_T + i] = t + dt if ordinary else t
            P[P_NEW_EXT + i] = phi1 if (ordinary & follows) else ext
            peak = P[P_PEAK + i]
            P[P_NEW_PEAK + i] = max(peak, phi1) if ordinary else peak
            # The sums add +0.0 when the step is not taken: exact, as a sum that starts at +0.0 is never -0.0.
            dphi, dphi2, dv = flow_integrals(phi, phi1, v, v1, dt)
            P[P_TIME + i] = P[P_TIME + i] + (dt if ordinary else 0.0)
            P[P_APHI + i] = P[P_APHI + i] + (dphi if ordinary else 0.0)
            P[P_APHI2 + i] = P[P_APHI2 + i] + (dphi2 if ordinary else 0.0)
            P[P_AV + i] = P[P_AV + i] + (dv if ordinary else 0.0)
            kick = P[P_NOISE + i] * P[P_XI + i]   # loaded whatever the step: loads under a condition are masked too
            P[P_ANOISE + i] = P[P_ANOISE + i] + (kick if ordinary else 0.0)
            flag = (not ordinary) & (P[P_RUN + i] > 0.0)
            P[P_FLAG + i] = 1.0 if flag else 0.0
            flagged += 1 if flag else 0
        for i in range(m):
            P[P_V + i], P[P_PHI + i], P[P_T + i] = P[P_NEW_V + i], P[P_NEW_PHI + i], P[P_NEW_T + i]
            P[P_EXT + i], P[P_PEAK + i] = P[P_NEW_EXT + i], P[P_NEW_PEAK + i]
        # 3. The exact step of each flagged lane.
        if flagged:
            for i in range(n):
                if P[P_FLAG + i] > 0.0:
                    outcome = _full_step(i, P, states[i], accs[i], lanes[i], W, cfg, traj, sample_dt, phases)
                    if outcome != STEPPED:
                        running -= 1
                        failed += outcome == FAILED
    for i in range(n):
        st, acc = states[i], accs[i]
        st.v, st.phi, st.t, st.ext = P[P_V + i], P[P_PHI + i], P[P_T + i], P[P_EXT + i]
        acc.time += P[P_TIME + i]
        acc.phi += P[P_APHI + i]
        acc.phi2 += P[P_APHI2 + i]
        acc.v += P[P_AV + i]
        acc.phi_peak = P[P_PEAK + i]
        acc.noise += P[P_ANOISE + i]
        if started[i]:
            flowing_at_end(st, acc, st.t, cfg.tau_cf)
    words[:, :] = W[:, :n]
    return failed


@njit(**JIT)
def _full_step(i, P, st, acc, ln, W, cfg, traj, sample_dt, phases):
    """Lane i's step done in full, as reference.evolve does it: the end of its segment, a rest phase, a
    failure, a stop (with the bridge uniform), an extreme, a trajectory sample. Returns STEPPED, or
    ENDED or FAILED for a lane that stops running."""
    dt, band, tau_cf = cfg.dt, cfg.band, cfg.tau_cf
    t, v, phi, xi = P[P_T + i], P[P_V + i], P[P_PHI + i], P[P_XI + i]
    if t >= P[P_T_LAST + i]:
        P[P_RUN + i] = 0.0
        _set_go(P, i)
        return ENDED
    flowing = P[P_FLOWING + i] > 0.0
    phi_s = ln.phi_s
    if flowing:
        omega = drum_rate(ln.omega, ln.omega_rate, t + 0.5 * dt)
        v1, phi1, c = flow_step(v, phi, ln.tan_phi_d, ln.dOm, omega, ln.noise, xi, dt, cfg.explicit)
        unstable = dt * relaxation_rate(v, c, ln.dOm) > SIEM.stability
        if unstable or not (-cfg.phi_bound < phi1 < cfg.phi_bound):   # also catches NaN
            ln.status = Status.UNSTABLE if unstable else Status.DOMAIN_EXIT
            P[P_RUN + i] = 0.0
            _set_go(P, i)
            return FAILED
        stop = phi1 <= phi_s and v1 <= 0.0
        if phi1 <= phi_s and not stop and cfg.bridge and ln.noise > 0.0 and v > 0.0:
            a = ln.rate * v * v1
            if a < BRIDGE_CUTOFF:
                stop, chance = bridge_crossed(rng.uniform(W, UNIF, i), a)
                acc.bridge += chance
        if stop:
            v1 = 0.0
        h = dt
        dphi, dphi2, dv = flow_integrals(phi, phi1, v, v1, dt)
        P[P_TIME + i] += dt
        P[P_APHI + i] += dphi
        P[P_APHI2 + i] += dphi2
        P[P_AV + i] += dv
        P[P_PEAK + i] = max(P[P_PEAK + i], phi1)
        P[P_ANOISE + i] += ln.noise * xi
    else:
        # Rest: rigid rotation up to phi_s or the end of the segment (Eq. 5 with v = 0), exactly.
        h, phi1 = rest_phase(phi, phi_s, ln.omega, ln.omega_rate, t, ln.t_stop)
        v1, stop = v, False
        dphi, dphi2 = rest_integrals(phi, phi1, h, drum_rate(ln.omega, ln.omega_rate, t), ln.omega_rate)
        P[P_TIME + i] += h
        acc.rest += h
        P[P_APHI + i] += dphi
        P[P_APHI2 + i] += dphi2
    t_new = t + h
    mode, ext, kind, value = kernels.schmitt(st.mode, P[P_EXT + i], phi1, ln.level + band, ln.level - band)
    acc.n_max, acc.sum_max, acc.n_min, acc.sum_min = tally_extreme(kind, value, acc.n_max, acc.sum_max, acc.n_min,
                                                                   acc.sum_min)
    st.mode, P[P_EXT + i] = mode, ext
    _schmitt_window(P, i, mode, ln.level, band, cfg.phi_bound)
    if stop:   # the end of a flowing phase: an avalanche if it lasted at most tau_cf
        end_flowing_phase(st, acc, t_new - st.flow_start, tau_cf)
        if ln.phase_row >= 0:
            k = ln.n_phases
            if k < phases.shape[1]:
                phases[ln.phase_row, k, 0], phases[ln.phase_row, k, 1] = st.flow_start, t_new
            ln.n_phases = k + 1
    row = ln.traj_row
    if row >= 0:
        if not flowing:   # the corner at the end of the rest phase
            record_sample(st, traj[row], t_new, 0.0, phi1)
            st.next_sample = t_new + sample_dt
        elif t_new >= st.next_sample:
            record_sample(st, traj[row], t_new, v1, phi1)
            st.next_sample += sample_dt
        P[P_NEXT + i] = st.next_sample
    P[P_T + i], P[P_V + i], P[P_PHI + i] = t_new, v1, phi1
    if not flowing and phi1 >= phi_s:   # released
        P[P_PHI + i] = phi_s
        st.flowing, st.flow_start = True, t_new
    P[P_FLOWING + i] = 1.0 if st.flowing else 0.0
    _set_go(P, i)
    return STEPPED


SOURCES = (sys.modules[__name__], kernels, model, rng, schemes, status, trig)
track_sources(globals(), *SOURCES)
