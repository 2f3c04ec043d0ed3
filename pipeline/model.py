"""The minimal model of granular surface flow (paper Eqs. 4-6): its parameters and every formula, once.

Dimensionless equations (Eqs. 4-5)::

    dv/dt   = [cos(phi) (tan(phi) - tan(phi_d) - delta Omega0sq v^2) + zeta(t)] chi(phi, v)
    dphi/dt = omega - v

with chi(phi, v) = Theta(v) OR Theta(phi - phi_s) and <zeta(t) zeta(t')> = Delta^2 delta(t - t').

The formulas are leaf functions of plain floats written with numpy ufuncs, so that the same
source serves numpy (arrays, in the studies, figures and tests) and numba: pipeline.kernels
compiles them with njit. They call no other function of this module, because a compiled function
can only call compiled ones. This module imports no numba, so the figure path never loads it.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from .errors import ParameterError

PHI_BOUND = math.pi   # beyond it the pile is upside down; pi/2 is passed by fast start-ups from rest
KEYS = ("phi_s", "phi_d", "delta", "Omega0sq")


# ---------------------------------------------------------------- formulas (numpy and numba alike)

def drift(v, sin_phi, cos_phi, tan_phi_d, dOm):
    """Deterministic part of Eq. (4) with chi = 1, from sin and cos of phi so that it stays finite at pi/2."""
    return sin_phi - cos_phi * (tan_phi_d + dOm * v * v)


def relaxation_rate(v, cos_phi, dOm):
    """-d(drift)/dv = 2 delta Omega0sq |v| cos(phi): the rate at which friction relaxes v."""
    return 2.0 * dOm * np.abs(v) * cos_phi


def restoring_rate(v, sin_phi, cos_phi, tan_phi_d, dOm):
    """d(drift)/dphi = cos(phi) + sin(phi) (tan(phi_d) + delta Omega0sq v^2): the stiffness of phi."""
    return cos_phi + sin_phi * (tan_phi_d + dOm * v * v)


def phi_CF_of(omega, phi_d, tan_phi_d, delta, Omega0sq):
    """Continuous-flow inclination, Eq. (6): the fixed point v = omega of Eqs. (4)-(5)."""
    dw2 = delta * (omega * omega)
    return phi_d + np.arctan(dw2 / (Omega0sq + dw2 * tan_phi_d))


def default_Omega0sq(phi_d):
    """Omega0sq = 1/cos(phi_d), the paper's definition below Eq. (5), used unless a spec gives it."""
    return 1.0 / np.cos(phi_d)


def bridge_rate(Delta, dt):
    """2 / (Delta^2 dt): a Brownian bridge of variance Delta^2 dt between v0 > 0 and v1 > 0 touches 0
    with probability exp(-bridge_rate * v0 * v1)."""
    return 2.0 / (Delta * Delta * dt)


# ---------------------------------------------------------------- parameters

class Coefficients(NamedTuple):
    """What the kernels need of a parameter set: the parameters and the two derived constants."""

    phi_s: float
    phi_d: float
    delta: float
    Omega0sq: float
    tan_phi_d: float
    dOm: float


@dataclass(frozen=True)
class Params:
    """Model parameters of Eqs. (4)-(5); angles in radians.

    phi_s     maximum angle of repose (a pile at rest starts to flow above it)
    phi_d     dynamic angle, arctan(b0); roughly (phi_s + phi_r)/2
    delta     nonlinearity ("Bagnold") friction parameter
    Omega0sq  1/cos(phi_d) unless given
    """

    phi_s: float
    phi_d: float
    delta: float
    Omega0sq: float | None = None

    def __post_init__(self):
        if self.Omega0sq is None:
            object.__setattr__(self, "Omega0sq", float(default_Omega0sq(self.phi_d)))
        validate(self)

    @property
    def tan_phi_d(self) -> float:
        return math.tan(self.phi_d)

    @property
    def dOm(self) -> float:
        """delta * Omega0sq, the coefficient of v^2 in the friction term of Eq. (4)."""
        return self.delta * self.Omega0sq

    def coefficients(self) -> Coefficients:
        return Coefficients(self.phi_s, self.phi_d, self.delta, self.Omega0sq, self.tan_phi_d, self.dOm)

    def as_dict(self) -> dict:
        return asdict(self)

    def drift(self, v, phi):
        """Eq. (4) without noise, chi = 1."""
        return drift(v, np.sin(phi), np.cos(phi), self.tan_phi_d, self.dOm)

    def phi_CF(self, omega):
        """Eq. (6), for a number or an array of rotation rates."""
        return phi_CF_of(np.asarray(omega, dtype=float), self.phi_d, self.tan_phi_d, self.delta, self.Omega0sq)

    def linearised(self, omega) -> tuple[float, float]:
        """(gamma, k) of the flow linearised about (v, phi) = (omega, phi_CF): y'' + gamma y' + k y = -zeta."""
        c = float(self.phi_CF(omega))
        s, co = math.sin(c), math.cos(c)
        return (float(relaxation_rate(omega, co, self.dOm)),
                float(restoring_rate(omega, s, co, self.tan_phi_d, self.dOm)))

    def max_relaxation_rate(self, omega_max) -> float:
        """Largest relaxation rate of v a flowing path is expected to meet for rotation rates up to omega_max.

        In continuous flow v stays near omega; in an avalanche it stays below the terminal velocity
        sqrt((tan phi - tan phi_d)/(delta Omega0sq)), where the rate is at most 2 sqrt(delta Omega0sq).
        A factor 1.5 covers overshoot and noise.
        """
        at_cf = float(relaxation_rate(omega_max, math.cos(float(self.phi_CF(omega_max))), self.dOm))
        return 1.5 * max(at_cf, 2 * math.sqrt(self.dOm))


    def max_spectral_rate(self, omega_max) -> float:
        """Largest spectral radius of the Jacobian of Eqs. (4)-(5) expected on a deterministic path: the
        relaxation bound above, plus the root of the stiffness at the start (v = 0, phi_s), times 1.5."""
        k0 = float(restoring_rate(0.0, math.sin(self.phi_s), math.cos(self.phi_s), self.tan_phi_d, self.dOm))
        return self.max_relaxation_rate(omega_max) + 1.5 * math.sqrt(abs(k0))


def validate(p: Params) -> None:
    for key in KEYS:
        value = getattr(p, key)
        if not math.isfinite(value):
            raise ParameterError(key, f"must be a finite number, got {value!r}")
    if not 0.0 < p.phi_d < p.phi_s < math.pi / 2:
        raise ParameterError(
            "phi_s" if p.phi_d > 0 else "phi_d",
            f"need 0 < phi_d < phi_s < pi/2, got phi_d={p.phi_d}, phi_s={p.phi_s}",
        )
    if p.delta < 0:
        raise ParameterError("delta", f"must be >= 0, got {p.delta}")
    if p.Omega0sq <= 0:
        raise ParameterError("Omega0sq", f"must be > 0, got {p.Omega0sq}")
