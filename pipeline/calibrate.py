"""This machine's cost per step of each kernel, measured in a fraction of a second, for a run's first time
estimate: before the run history has a run of the study on this machine (tracking.ns_per_step), the
estimate is the study's steps of each kernel times these, not constants measured on another machine.

Measured once per process, after the kernels are loaded (a run loads them anyway):
  lanes      the lockstep ensemble (ensemble.evolve_lanes): 256 lanes at dt = 1e-3, half in continuous
             flow (omega = 0.8), half in stick-slip (omega = 0.1), 2000 steps each after a warm-up;
  few_lanes  the same with 8 lanes, as a study of a few cells runs them (a round's fixed cost is shared
             by fewer lanes: 1.1-1.6x the cost per lane-step of 256, docs/benchmarks.md, run N);
  rk4    the deterministic kernel: one stick-slip avalanche at omega = 0.1, dt = 1e-3, per estimated
         step of the deterministic studies (their estimates count min(t_max, 100) / dt a cell);
  ramp   a continuous deterministic up-ramp (epsilon = 1e-3 from omega 0.15, dt = 5e-3) per step its study
         estimates (to omega_max = 0.5: the ramp stops at its switch point, about a fifth of the way).
"""
from __future__ import annotations

import functools
import itertools
import time

import numpy as np

from .model import Params

P = Params(0.87, 0.77, 0.1)
LANES, STEPS, DT = 256, 2000, 1e-3


@functools.lru_cache(maxsize=None)
def ns_per_step(kernel: str) -> float:
    """Wall nanoseconds per step of `kernel` ("lanes" or "rk4") on one core of this machine."""
    return {"lanes": lambda: _lanes(LANES), "few_lanes": lambda: _lanes(FEW), "rk4": _rk4, "ramp": _ramp}[kernel]()


FEW = 8
ROUNDS = 3


def best_of(fn, rounds=ROUNDS):
    """Smallest wall time of `rounds` calls of fn(), and its last result: a shared machine disturbs single
    rounds (drumflow bench times with it too)."""
    best, out = float("inf"), None
    for _ in range(rounds):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def _lanes(n) -> float:
    from .studies._paths import Paths

    omega = np.where(np.arange(n) < n // 2, 0.8, 0.1)
    paths = Paths(P, 0.05, DT, 0.01, 50.0, [(1, (float(w), 0.05, k)) for k, w in enumerate(omega)])
    level = np.array([float(P.phi_CF(w)) for w in omega])
    paths.run(omega, 0.2, level)   # compile or load, and leave the start behind
    ends = itertools.count(1)       # each round runs STEPS more steps
    seconds, _ = best_of(lambda: paths.run(omega, 0.2 + next(ends) * STEPS * DT, level))
    return 1e9 * seconds / (n * STEPS)


def _rk4() -> float:
    from .studies import deterministic as D

    cfg = D.rk4_config(DT, 1000.0, "rk4")
    cell = (P.coefficients(), 0.1)
    D.avalanche_result(cell, cfg)
    seconds, _ = best_of(lambda: D.avalanche_result(cell, cfg))
    return 1e9 * seconds / (100.0 / DT)


def _ramp() -> float:
    from .studies import continuous_ramp as C

    omega0, eps, dt, omega_max = 0.15, 1e-3, 5e-3, 0.5
    cell, const = (P.coefficients(), eps), (omega0, omega_max, dt, 1e7)
    C.ramp_cell(cell, *const)
    seconds, _ = best_of(lambda: C.ramp_cell(cell, *const))
    return 1e9 * seconds / (omega_max / eps / dt)
