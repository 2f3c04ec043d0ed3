"""The integrators drumflow uses, each with its declared order and stability constant.

Numba-free declarations: the kernels implement them, the spec checks steps against their
stability constants a priori, and the order tests compare observed orders with these.
"""
from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple


class Scheme(NamedTuple):
    name: str
    order: float         # strong (pathwise) order; for the deterministic scheme, its order
    weak_order: float    # order of the bias of expectations (stop statistics included)
    stability: float     # a step is stable while dt * (rate bound) stays below this
    summary: str


# |dt lambda| inside RK4's stability region for real and imaginary eigenvalues alike: the region
# reaches 2.78 on the negative real axis and 2.83 on the imaginary one.
RK4 = Scheme("rk4", 4.0, 4.0, 2.5,
             "classical Runge-Kutta, fixed step, events located on the step length")
# Explicit Euler, the scheme a paper of its era may have used: |1 + dt lambda| < 1 on the negative real
# axis up to 2, and never on the imaginary one (it anti-damps the oscillation about phi_CF).
EULER = Scheme("euler", 1.0, 1.0, 2.0, "explicit Euler, fixed step, events located on the step length")
# Semi-implicit Euler: v first, then phi with the new v (the deterministic part of siem).
SEMI_IMPLICIT_EULER = Scheme("semi_implicit_euler", 1.0, 1.0, 2.0,
                             "semi-implicit Euler (v, then phi with the new v), events located on the step length")
# The explicit update of v is stable while dt * (relaxation rate of v) < 2 (|1 - dt rate| <= 1).
SIEM = Scheme("siem", 1.0, 1.0, 2.0,
              "semi-implicit Euler-Maruyama with Brownian-bridge stop detection")
# Explicit Euler-Maruyama (phi with the old v), with the bridge: a reading of the paper (the readings study),
# strong order 1 as siem (additive noise), but it anti-damps the oscillation about phi_CF by k dt.
EULER_MARUYAMA = Scheme("euler_maruyama", 1.0, 1.0, 2.0,
                        "explicit Euler-Maruyama (phi with the old v) with Brownian-bridge stop detection")
# Without the bridge, stops between two samples are missed: stop statistics converge at order 1/2.
SIEM_NOBRIDGE = Scheme("siem_nobridge", 1.0, 0.5, 2.0,
                       "semi-implicit Euler-Maruyama, stops detected at the samples only")

BY_NAME = {s.name: s for s in (RK4, EULER, SEMI_IMPLICIT_EULER, SIEM, EULER_MARUYAMA, SIEM_NOBRIDGE)}
NOISY = (SIEM, EULER_MARUYAMA)   # the noisy schemes of the lanes (EnsembleConfig.explicit: the second)
DETERMINISTIC = (RK4, EULER, SEMI_IMPLICIT_EULER)   # the choices of [integrator] scheme, by their code 0, 1, 2


class SchemeCode(IntEnum):
    """How the deterministic kernel names the scheme of DETERMINISTIC it takes (RK4Config.scheme)."""

    RK4 = 0
    EULER = 1
    SEMI_IMPLICIT_EULER = 2
