"""The minimal model of granular surface flow (paper Eqs. 4-6): parameters and closed forms.

Dimensionless equations (Eqs. 4-5)::

    dv/dt   = [cos(phi) (tan(phi) - tan(phi_d) - delta Omega0sq v^2) + zeta(t)] chi(phi, v)
    dphi/dt = omega - v

with chi(phi, v) = Theta(v) OR Theta(phi - phi_s) and <zeta(t) zeta(t')> = Delta^2 delta(t - t').

This module is pure numpy so that the figure path never imports numba; the jitted
kernels (pipeline.kernels) implement the same drift.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


class ParameterError(ValueError):
    """An impossible parameter value: ``key`` names it, ``constraint`` says what must hold."""

    def __init__(self, key: str, constraint: str):
        super().__init__(f"{key}: {constraint}")
        self.key = key
        self.constraint = constraint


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
            object.__setattr__(self, "Omega0sq", 1.0 / math.cos(self.phi_d))
        validate(self)

    @property
    def tan_phi_d(self) -> float:
        return math.tan(self.phi_d)

    @property
    def dOm(self) -> float:
        """delta * Omega0sq, the coefficient of v^2 in the friction term of Eq. (4)."""
        return self.delta * self.Omega0sq

    def as_dict(self) -> dict:
        return asdict(self)


def validate(p: Params) -> None:
    for key in ("phi_s", "phi_d", "delta", "Omega0sq"):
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


def validate_omega(omega) -> None:
    omega = np.asarray(omega, dtype=float)
    if not np.all(np.isfinite(omega)) or np.any(omega <= 0):
        raise ParameterError("omega", "every rotation rate must be finite and > 0")


def drift(v, phi, p: Params):
    """Deterministic part of Eq. (4) with chi = 1, written without tan(phi) so it stays finite at pi/2."""
    return np.sin(phi) - np.cos(phi) * (p.tan_phi_d + p.dOm * v * v)


def phi_CF(omega, p: Params):
    """Continuous-flow inclination, Eq. (6): the fixed point v = omega of Eqs. (4)-(5)."""
    dw2 = p.delta * np.asarray(omega, dtype=float) ** 2
    return p.phi_d + np.arctan(dw2 / (p.Omega0sq + dw2 * p.tan_phi_d))


def ou_variance(omega, Delta, p: Params):
    """Stationary variances of phi and v in small-noise continuous flow (README: the OU limit).

    Linearised about (v, phi) = (omega, phi_CF), y = phi - phi_CF obeys y'' + gamma y' + k y = -zeta
    with gamma = 2 delta Omega0sq omega cos(phi_CF) and
    k = cos(phi_CF) + sin(phi_CF) (tan(phi_d) + delta Omega0sq omega^2), so that
    Var(phi) = Delta^2 / (2 gamma k) and Var(v) = Delta^2 / (2 gamma).
    """
    c = float(phi_CF(omega, p))
    gamma = 2.0 * p.dOm * omega * math.cos(c)
    k = math.cos(c) + math.sin(c) * (p.tan_phi_d + p.dOm * omega * omega)
    return Delta * Delta / (2.0 * gamma * k), Delta * Delta / (2.0 * gamma)
