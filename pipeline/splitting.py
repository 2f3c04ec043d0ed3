"""Adaptive multilevel splitting (AMS) on the lanes' step: rare escapes from continuous flow, and rare captures.

The estimator is the generalized AMS of Brehier, Gazeau, Goudenege, Lelievre and Rousset (Ann. Appl. Probab.
26, 2016), unbiased for any score function, any number of replicas N and any number k killed per iteration,
in discrete time and with ties: N replicas run from the entrance distribution until they reach A (a failure)
or B (the rare event); each iteration takes the level z_q, the k-th lowest maximum score, kills every replica
whose maximum is at or below it (K_q >= k of them, ties included; all N: extinction, the estimate is 0) and
replaces each by a copy of a uniformly chosen survivor, branched at the first step where the survivor's score
exceeded z_q and continued with fresh noise. It stops when z_q reaches B's level, and

    p = prod_q (1 - K_q / N) * (replicas in B) / N.

Scores are quantised onto n_levels levels (a discrete score is a score function like any other), so that a
replica keeps one state per level it reached, the state where it first reached it: the branching points.

The dynamics is the production model's step (ensemble.flow_step: siem with the lanes' sin and cos and
normals, the Brownian-bridge stop test, `flow`), each replica run to its end in turn (`advance`). A
replica's state is (v, phi, t): every replica flows, so that is its whole state (no rest phase to carry).
Every clone draws from a stream keyed by its cell, run, iteration and replica, laid out as a lane's
(ensemble.GAUSS, ensemble.UNIF): a cell is bit-reproducible on any number of workers.

Two problems use it (the escape study):
  escape   from the continuous-flow focus (v, phi) = (omega, phi_CF); A: the linearised energy
           E = u^2/2 + k y^2/2 (u = v - omega, y = phi - phi_CF) below E_A; B: a stop. The rate is the
           forward-flux product h = Phi_1 P(B before A), Phi_1 the rate of first crossings of E = E_1 > E_A
           by paths that came from A (`flux`), P from AMS started at those crossings.
  capture  from release, (0, phi_s); A: a stop (a short avalanche); B: still flowing at cf_duration; score:
           the time survived. p = 1 - p_short.
  basin    from release; A: a stop; B: a depth `hi` inside the basin of continuous flow (theory.basin_edge);
           score: the depth (the capture study, at noise so small that nearly every avalanche is short:
           they stop at about the same time, so the time survived tells them apart no more).
"""
from __future__ import annotations

import math
import sys
import time
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numba import njit

from . import ensemble, kernels, model, rng, schemes, status, trig
from .ensemble import flow_step
from .jitcache import track_sources
from .kernels import BRIDGE_CUTOFF, bridge_crossed, relaxation_rate
from .schemes import SIEM
from .status import Status

JIT = dict(cache=True, nogil=True)


class Score(IntEnum):
    """What a replica's progress towards B is measured by."""

    ENERGY = 0     # the linearised energy E of the flow about its focus, from E_1 to the wall's minimum omega^2/2
    VELOCITY = 1   # (omega - v) / omega, the way from the flow's velocity to the wall v = 0, from 0 to 1
    TIME = 2       # the time survived since release, from 0 to cf_duration (capture)
    NONLINEAR_ENERGY = 3   # u^2/2 + V(phi), V the potential of the drift at v = omega (energy_nonlinear)
    BASIN = 4      # 1 - r / r_edge(angle) about the focus: 0 on the basin's edge, 1 at the focus (basin_depth)
    INSTANTON = 5  # the action from release along the optimal path of capture, tabulated (instanton_table)


SCORES = {"energy": Score.ENERGY, "velocity": Score.VELOCITY, "nonlinear_energy": Score.NONLINEAR_ENERGY}


class Outcome(IntEnum):
    RUNNING = 0
    IN_A = 1        # returned to A (escape) or stopped (capture): a failure
    IN_B = 2        # reached B: a stop (escape) or cf_duration flowing (capture)
    FAILED = 3      # unstable step or left the domain: the run is refused, not counted


class Problem(NamedTuple):
    """The dynamics and the sets of one rare-event problem, for the kernels."""

    dt: float
    noise: float       # Delta sqrt(dt)
    rate: float        # model.bridge_rate(Delta, dt): a crossing chance exp(-rate v v')
    phi_s: float
    tan_phi_d: float
    dOm: float
    omega: float
    phi_CF: float
    k: float           # the restoring rate at the focus (Params.linearised): the energy's stiffness
    score: int         # a Score
    E_A: float         # A = {E < E_A} (escape); unused for capture
    lo: float          # the score's level 0 starts here ...
    hi: float          # ... and level n_levels - 1 ends here; B is level n_levels
    n_levels: int
    t_max: float       # a replica still running after this long fails (a guard, never reached in practice)
    phi_bound: float
    edge: np.ndarray = np.ones(1)   # Score.BASIN: the basin edge's radii about the focus at evenly spaced angles
                                    # from -pi (theory.basin_radii); unread by the other scores
    table: np.ndarray = np.zeros((1, 1))   # Score.INSTANTON: the score on a grid of (v, phi) (instanton_table)
    grid: np.ndarray = np.zeros(6)         # ... its (v_lo, 1 / v step, phi_lo, 1 / phi step, the score above
                                           # which basin_depth is tested, B's depth)


@njit(inline="always", **JIT)
def energy(v, phi, omega, phi_CF, k):
    u, y = v - omega, phi - phi_CF
    return 0.5 * u * u + 0.5 * k * y * y


@njit(inline="always", **JIT)
def energy_nonlinear(v, phi, omega, phi_CF, tan_phi_CF):
    """u^2/2 + V(phi), V' = f(omega, phi) = sin phi - cos phi tan phi_CF (Eq. 4's drift at v = omega, which
    vanishes at phi_CF): V = cos phi_CF - cos phi - tan phi_CF (sin phi - sin phi_CF), k y^2 / 2 near the focus."""
    u = v - omega
    return 0.5 * u * u + math.cos(phi_CF) - math.cos(phi) - tan_phi_CF * (math.sin(phi) - math.sin(phi_CF))


@njit(inline="always", **JIT)
def basin_depth(v, phi, omega, phi_CF, edge):
    """1 - r / r_edge(angle), (v, phi) about the focus: 0 on the basin's edge, 1 at the focus, < 0 outside; the
    edge's radius interpolated linearly between the table's evenly spaced angles."""
    du, dy = v - omega, phi - phi_CF
    n = edge.shape[0]
    x = (math.atan2(du, dy) + math.pi) * (n / (2.0 * math.pi))
    j = int(x)
    f = x - j
    j = j % n
    return 1.0 - math.sqrt(du * du + dy * dy) / (edge[j] * (1.0 - f) + edge[(j + 1) % n] * f)


@njit(inline="always", **JIT)
def tabulated(v, phi, table, grid):
    """table's bilinear interpolation at (v, phi), grid = (v_lo, 1 / v step, phi_lo, 1 / phi step, ...); clipped
    to the table's edge outside it."""
    nv, nphi = table.shape
    x = min(max((v - grid[0]) * grid[1], 0.0), nv - 1.000001)
    y = min(max((phi - grid[2]) * grid[3], 0.0), nphi - 1.000001)
    i, j = int(x), int(y)
    fx, fy = x - i, y - j
    return ((table[i, j] * (1.0 - fy) + table[i, j + 1] * fy) * (1.0 - fx)
            + (table[i + 1, j] * (1.0 - fy) + table[i + 1, j + 1] * fy) * fx)


@njit(**JIT)
def _instanton_nodes(path, v_nodes, phi_nodes, scale_v, scale_phi, omega, phi_CF, edge, depth_B, margin):
    """instanton_table's nodes: inside the basin S_cap (1 + margin depth / depth_B); outside, S_j + p_j . (x - x_j)
    at the path's point j nearest in the metric scaled by (scale_v, scale_phi)."""
    S_cap = path[path.shape[0] - 1, 4]
    out = np.empty((v_nodes.shape[0], phi_nodes.shape[0]))
    for a in range(v_nodes.shape[0]):
        for b in range(phi_nodes.shape[0]):
            v, phi = v_nodes[a], phi_nodes[b]
            depth = basin_depth(v, phi, omega, phi_CF, edge)
            if depth > 0.0:
                out[a, b] = S_cap * (1.0 + margin * depth / depth_B)
                continue
            best, jb = np.inf, 0
            for j in range(path.shape[0]):
                dv, dphi = (v - path[j, 0]) / scale_v, (phi - path[j, 1]) / scale_phi
                d = dv * dv + dphi * dphi
                if d < best:
                    best, jb = d, j
            out[a, b] = path[jb, 4] + path[jb, 2] * (v - path[jb, 0]) + path[jb, 3] * (phi - path[jb, 1])
    return out


def instanton_table(path, omega, phi_CF, edge, depth_B, margin=0.05, nodes=(400, 400)):
    """The capture score on a grid (Score.INSTANTON): (table, grid, hi).

    Near the optimal path of capture (theory.capture_instanton: rows (v, phi, p_v, p_phi, S)) the action from
    release is S_j + p_j . (x - x_j), p its gradient, j the path's nearest point (in v and phi scaled by the
    path's extent in each). Ln of the committor is about (that - S_cap) / Delta^2 near the path, to first order
    across it; this score's level sets are the committor's there, where the depth's are not. Inside the basin
    the score is S_cap (1 + margin depth / depth_B), so B (depth_B) is S_cap (1 + margin) = hi. The grid spans
    the path and the focus with a fifth more on each side; beyond it the score is the edge's."""
    S_cap = float(path[-1, 4])
    v_hi = max(float(path[:, 0].max()), omega)
    phi_lo, phi_hi = min(float(path[:, 1].min()), phi_CF), max(float(path[:, 1].max()), phi_CF)
    pad_v, pad_phi = 0.2 * v_hi, 0.2 * (phi_hi - phi_lo)
    v_nodes = np.linspace(0.0, v_hi + pad_v, nodes[0])
    phi_nodes = np.linspace(phi_lo - pad_phi, phi_hi + pad_phi, nodes[1])
    table = _instanton_nodes(np.ascontiguousarray(path), v_nodes, phi_nodes, float(np.ptp(path[:, 0])),
                             float(np.ptp(path[:, 1])), float(omega), float(phi_CF), edge, float(depth_B), margin)
    # B is tested as a depth where the table reaches half-way from the edge to B: there the depth can reach
    # depth_B between nodes
    grid = np.array([v_nodes[0], 1.0 / (v_nodes[1] - v_nodes[0]), phi_nodes[0], 1.0 / (phi_nodes[1] - phi_nodes[0]),
                     S_cap * (1.0 + 0.5 * margin), depth_B])
    return table, grid, S_cap * (1.0 + margin)


@njit(inline="always", **JIT)
def stops(v0, v1, phi1, words, i, pb):
    """Whether the step from v0 to v1 (landing at phi1) stops the flow, as reference.evolve decides: phi1 at
    or below phi_s and v1 <= 0, or v touched 0 in between with the Brownian bridge's chance."""
    if phi1 > pb.phi_s:
        return False
    if v1 <= 0.0:
        return True
    if v0 > 0.0:
        a = pb.rate * v0 * v1
        if a < BRIDGE_CUTOFF:
            return bridge_crossed(rng.uniform(words, ensemble.UNIF, i), a)[0]
    return False


@njit(inline="always", **JIT)
def flow(v0, phi0, words, i, pb):
    """Replica i's flowing step from (v0, phi0) on its own streams: (v1, phi1, failed, stopped), v1 = 0 when it
    stopped. Failed: the explicit update beyond its stability bound, or phi out of the domain (then the
    caller keeps (v0, phi0)). The flux's step; advance writes the same out (see there)."""
    xi = rng.normal(words, ensemble.GAUSS, i)
    v1, phi1, c = flow_step(v0, phi0, pb.tan_phi_d, pb.dOm, pb.omega, pb.noise, xi, pb.dt, False)
    failed = pb.dt * relaxation_rate(v0, c, pb.dOm) > SIEM.stability or not (-pb.phi_bound < phi1 < pb.phi_bound)
    stopped = not failed and stops(v0, v1, phi1, words, i, pb)
    if stopped:
        v1 = 0.0
    return v1, phi1, failed, stopped


@njit(inline="always", **JIT)
def level_of(s, lo, hi, n_levels):
    """The quantised score: 0 .. n_levels - 1 over [lo, hi), clipped (B is n_levels, never reached here)."""
    x = (s - lo) / (hi - lo) * n_levels
    if x < 0.0:
        return 0
    if x >= n_levels - 1:
        return n_levels - 1
    return int(x)


@njit(**JIT)
def advance(rows, v, phi, t, level, outcome, rec, rec_level, words, pb):
    """Run the replicas `rows` to A or B (or failure), one after another; returns the path-steps taken.

    v, phi, t: (N,) the replicas' states; level: (N,) their maximum quantised score so far; outcome: (N,) an
    Outcome; rec: (N, n_levels + 1, 3) the state (v, phi, t) where each level was first reached, rec_level:
    (N, n_levels + 1) the replica's level there; words: (2 * rng.WORDS, N) each replica's normals and bridge
    uniforms. A step is ensemble.flow_step with the bridge test of reference.evolve. A replica runs in locals
    to its end, 26 ns a step, about the minimal loop's (one normal and the step, one path): interleaving all
    replicas in rounds through their arrays cost 57 ns a step, two side by side in locals 55-60 ns
    (measured), numba keeping neither chain in registers."""
    dt, noise, L = pb.dt, pb.noise, pb.n_levels
    tan_phi_d, dOm, omega, phi_CF, k = pb.tan_phi_d, pb.dOm, pb.omega, pb.phi_CF, pb.k
    energy_score, time_score, nonlinear = pb.score == Score.ENERGY, pb.score == Score.TIME, pb.score == Score.NONLINEAR_ENERGY
    basin = pb.score == Score.BASIN
    instanton = pb.score == Score.INSTANTON
    tan_phi_CF = math.tan(phi_CF)
    steps = 0
    for i in rows:
        v0, phi0, t0, top = v[i], phi[i], t[i], level[i]
        done = Outcome.RUNNING
        while done == Outcome.RUNNING:
            # flow()'s step, written out: called here it cost a third more per step (35 against 25 ns,
            # measured side by side), the hot loop's whole cost
            xi = rng.normal(words, ensemble.GAUSS, i)
            v1, phi1, c = flow_step(v0, phi0, tan_phi_d, dOm, omega, noise, xi, dt, False)
            t1 = t0 + dt
            steps += 1
            if dt * relaxation_rate(v0, c, dOm) > SIEM.stability or not (-pb.phi_bound < phi1 < pb.phi_bound) \
                    or t1 > pb.t_max:
                done = Outcome.FAILED
                break
            stop = stops(v0, v1, phi1, words, i, pb)
            if stop:
                v1 = 0.0
            if time_score:
                if stop:
                    new, done = top, Outcome.IN_A
                elif t1 >= pb.hi:
                    new, done = L, Outcome.IN_B
                else:
                    new = level_of(t1, pb.lo, pb.hi, L)
            elif basin or instanton:   # A a stop, B a depth in the basin
                if stop:
                    new, done = top, Outcome.IN_A
                else:
                    if basin:
                        score = basin_depth(v1, phi1, omega, phi_CF, pb.edge)
                        in_B = score >= pb.hi
                    else:
                        score = tabulated(v1, phi1, pb.table, pb.grid)
                        # the depth tested only where the table says the basin is near: its atan2 and square
                        # root would double the step's cost
                        in_B = score >= pb.grid[4] and basin_depth(v1, phi1, omega, phi_CF, pb.edge) >= pb.grid[5]
                    if in_B:
                        new, done = L, Outcome.IN_B
                    else:
                        new = level_of(score, pb.lo, pb.hi, L)
            elif stop:
                new, done = L, Outcome.IN_B
            else:
                E = energy(v1, phi1, omega, phi_CF, k)
                if energy_score:
                    score = E
                elif nonlinear:
                    score = energy_nonlinear(v1, phi1, omega, phi_CF, tan_phi_CF)
                else:
                    score = (omega - v1) / omega
                new = level_of(score, pb.lo, pb.hi, L)
                if E < pb.E_A:
                    done = Outcome.IN_A
            if new > top:
                for m in range(top + 1, new + 1):
                    rec[i, m, 0], rec[i, m, 1], rec[i, m, 2] = v1, phi1, t1
                    rec_level[i, m] = new
                top = new
            v0, phi0, t0 = v1, phi1, t1
        v[i], phi[i], t[i], level[i], outcome[i] = v0, phi0, t0, top, done
    return steps


@njit(**JIT)
def flux(v, phi, words, pb, E_1, n_steps, n_relax, out):
    """The forward flux through E = E_1 out of A = {E < E_A}, on lanes started at the focus and run n_steps each.

    A crossing is the first step with E >= E_1 after the path was in A; its state (v, phi) goes into `out`
    (rows filled in order, up to its length). A stop (an escape, rare by design) counts; the lane restarts
    at the focus and relaxes for n_relax steps uncounted, neither time nor crossings, since the focus (energy
    0, against T on average) is no state of the quasi-stationary flow whose flux this is. Returns
    (crossings, counted flowing time, stops, failures)."""
    n = v.shape[0]
    crossings, n_stops, failed = 0, 0, 0
    time = 0.0
    for i in range(n):
        in_A = True
        v0, phi0 = v[i], phi[i]
        relaxing = 0
        for _ in range(n_steps):
            v1, phi1, fails, stopped = flow(v0, phi0, words, i, pb)
            if fails:
                failed += 1
                break
            if stopped:
                n_stops += 1
                v0, phi0, in_A, relaxing = pb.omega, pb.phi_CF, True, n_relax
                continue
            E = energy(v1, phi1, pb.omega, pb.phi_CF, pb.k)
            if relaxing > 0:
                relaxing -= 1
                in_A = in_A or E < pb.E_A
            else:
                time += pb.dt
                if E < pb.E_A:
                    in_A = True
                elif in_A and E >= E_1:
                    if crossings < out.shape[0]:
                        out[crossings, 0], out[crossings, 1] = v1, phi1
                    crossings += 1
                    in_A = False
            v0, phi0 = v1, phi1
        v[i], phi[i] = v0, phi0
    return crossings, time, n_stops, failed


# ------------------------------------------------------------------------ the estimator

class AMSResult(NamedTuple):
    p: float             # the estimate of P(B before A)
    iterations: int      # Q
    killed: int          # sum of K_q
    in_B: int            # replicas in B at the end
    steps: int           # path-steps taken, initial replicas and clones
    extinct: bool        # all N replicas tied at a level: the estimate is 0 (a valid outcome of the estimator)
    status: int          # Status.OK, or the failure of a replica (the run is not counted)
    dynamics_seconds: float = 0.0   # wall time inside the dynamics (the rest is cloning and bookkeeping)


class Replicas:
    """N replicas of one AMS run: their states, levels, outcomes, branching records and streams."""

    def __init__(self, n, n_levels):
        self.v, self.phi, self.t = np.zeros(n), np.zeros(n), np.zeros(n)
        self.level = np.full(n, -1, np.int64)
        self.outcome = np.zeros(n, np.int8)
        self.rec = np.zeros((n, n_levels + 1, 3))
        self.rec_level = np.zeros((n, n_levels + 1), np.int64)
        self.words = np.zeros((ensemble.STREAM_WORDS, n), np.uint64)
        self.seconds = 0.0   # wall time inside the dynamics, for drumflow bench

    def run(self, rows, pb, dynamics) -> int:
        rows = np.asarray(rows, np.int64)
        start = time.perf_counter()
        steps = int(dynamics(rows, self.v, self.phi, self.t, self.level, self.outcome, self.rec, self.rec_level,
                             self.words, pb))
        self.seconds += time.perf_counter() - start
        return steps


def ams(pb, starts, n, k, streams, choose: np.random.Generator, dynamics=advance,
        max_iterations=100_000) -> AMSResult:
    """One AMS run of n replicas killing at least k per iteration.

    pb: the problem (a NamedTuple with n_levels, handed to `dynamics`); starts: (n, 3) the initial states
    (v, phi, t), i.i.d. from the entrance distribution; streams(q, rows) -> (ensemble.STREAM_WORDS, len(rows))
    those replicas' streams at iteration q (q = 0: the initial run; _paths.lane_words); choose: the generator that
    picks the survivors a killed replica copies; dynamics: a kernel with advance's signature (the model's;
    a test passes a process with a known answer)."""
    if not (n >= 2 and 1 <= k < n):
        raise ValueError(f"AMS needs n >= 2 replicas and 1 <= k < n, got n={n}, k={k}")
    L = pb.n_levels
    R = Replicas(n, L)
    R.v[:], R.phi[:], R.t[:] = starts[:, 0], starts[:, 1], starts[:, 2]
    rows = np.arange(n)
    R.words[:] = streams(0, rows)
    steps = R.run(rows, pb, dynamics)
    log_weight, killed_total, q = 0.0, 0, 0
    while True:
        if np.any(R.outcome == Outcome.FAILED):
            return AMSResult(math.nan, q, killed_total, 0, steps, False, int(Status.UNSTABLE), R.seconds)
        z = np.partition(R.level, k - 1)[k - 1]
        if z >= L:
            break
        killed = np.flatnonzero(R.level <= z)
        if killed.size == n:
            return AMSResult(0.0, q, killed_total + n, 0, steps, True, int(Status.OK), R.seconds)
        if q >= max_iterations:
            return AMSResult(math.nan, q, killed_total, 0, steps, False, int(Status.TIME_LIMIT), R.seconds)
        survivors = np.flatnonzero(R.level > z)
        parents = survivors[choose.integers(0, survivors.size, killed.size)]
        # Each clone takes its parent's path up to the branching point, records included (those above the
        # clone's level are stale copies it overwrites before it could branch from them).
        branch = z + 1
        R.rec[killed, branch:] = R.rec[parents, branch:]
        R.rec_level[killed, branch:] = R.rec_level[parents, branch:]
        R.v[killed], R.phi[killed], R.t[killed] = R.rec[killed, branch].T
        R.level[killed] = R.rec_level[killed, branch]
        R.outcome[killed] = np.where(R.level[killed] >= L, Outcome.IN_B, Outcome.RUNNING)
        q += 1
        R.words[:, killed] = streams(q, killed)
        steps += R.run(killed[R.outcome[killed] == Outcome.RUNNING], pb, dynamics)
        log_weight += math.log1p(-killed.size / n)
        killed_total += killed.size
    in_B = int(np.sum(R.outcome == Outcome.IN_B))
    return AMSResult(math.exp(log_weight) * in_B / n, q, killed_total, in_B, steps, False, int(Status.OK), R.seconds)


SOURCES = (sys.modules[__name__], ensemble, kernels, model, rng, schemes, status, trig)
track_sources(globals(), *SOURCES)
