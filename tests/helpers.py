"""What several test modules share: an independent scipy reference, small specs, kernel shortcuts."""
from __future__ import annotations

import math
import textwrap

import numpy as np
from scipy.integrate import solve_ivp

from pipeline.model import Params
from pipeline.observables import observed_order  # noqa: F401  (re-exported: the one log-log fit)
from pipeline.studies import deterministic as D
from pipeline.studies._paths import Paths, ReferencePath, streams

PAPER = Params(0.87, 0.77, 0.1)
MODEL = "[model]\nphi_s = 0.87\nphi_d = 0.77\ndelta = 0.1\n"   # PAPER as a spec section
BAND, TAU_CF = 0.01, 50.0   # the canonical observables


def reference_avalanche(omega, phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=None):
    """Independent reference: scipy DOP853 at tight tolerance with events, chi = 1 flow from (0, phi_s).

    Eq. (4) is written out here from the paper, not taken from pipeline.model. Returns a dict with
    T_av, phi_r (first v -> 0), phi_max, phi_min (v = omega crossings), v_min.
    """
    Om = 1 / math.cos(phi_d) if Omega0sq is None else Omega0sq

    def rhs(t, y):
        v, p = y
        return [math.cos(p) * (math.tan(p) - math.tan(phi_d) - delta * Om * v * v), omega - v]

    stop = lambda t, y: y[0]  # noqa: E731
    stop.direction = -1
    phi_ev = lambda t, y: y[0] - omega  # noqa: E731
    vmin = lambda t, y: rhs(t, y)[0]  # noqa: E731
    vmin.direction = 1
    vmin.terminal = True
    s = solve_ivp(rhs, (0, 200), [0.0, phi_s], method="DOP853", rtol=1e-13, atol=1e-14,
                  events=[stop, phi_ev, vmin])
    out = dict(T_av=math.nan, phi_r=math.nan, v_min=s.y_events[2][0][0])
    if s.t_events[0].size:
        out["T_av"], out["phi_r"] = s.t_events[0][0], s.y_events[0][0][1]
    phis = s.y_events[1][:, 1]
    out["phi_max"], out["phi_min"] = (phis[0], phis[1]) if len(phis) >= 2 else (math.nan, math.nan)
    return out


def avalanche(omega, dt=0.005, phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=None, t_max=1e4):
    """The deterministic study's kernel call for one omega: a kernels.Avalanche."""
    p = Params(phi_s, phi_d, delta, Omega0sq)
    return D.avalanche_cell((p.coefficients(), omega), D.rk4_config(dt, t_max))


def noisy_path(omega, Delta, seed, dt, p=PAPER, base_seed=1, m_sub=1, band=BAND, tau_cf=TAU_CF):
    """A path of the scalar reference kernel at rest at phi_s on the streams of cell (omega, Delta, seed),
    and its two generators."""
    g, u = streams(base_seed, omega, Delta, seed)
    return ReferencePath(p, Delta, dt, band, tau_cf, g, u, m_sub=m_sub), g, u


def noisy_lanes(omega, Delta, seeds, dt, p=PAPER, base_seed=1, m_sub=1, band=BAND, tau_cf=TAU_CF):
    """Lanes of the production (lockstep) kernel on the streams of cells (omega, Delta, seed) for each seed."""
    return Paths(p, Delta, dt, band, tau_cf, [(base_seed, (omega, Delta, s)) for s in seeds], m_sub=m_sub)


def write_spec(folder, text, name="spec.toml"):
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def linearised(omega, p=PAPER, h=1e-6):
    """(gamma, k) = (-df/dv, df/dphi) at (omega, phi_CF), by central differences of Eq. (4) as printed:
    independent of the model's closed forms."""
    c = float(p.phi_CF(omega))
    f = lambda v, phi: math.cos(phi) * (math.tan(phi) - p.tan_phi_d - p.dOm * v * v)  # noqa: E731
    return -(f(omega + h, c) - f(omega - h, c)) / (2 * h), (f(omega, c + h) - f(omega, c - h)) / (2 * h)


def linearised_variances(omega, Delta, p=PAPER):
    """Stationary (Var(phi), Var(v)) of the flow linearised about (omega, phi_CF), from the continuous
    Lyapunov equation with a finite-difference Jacobian: independent of theory.ou_variances' closed form."""
    from scipy.linalg import solve_continuous_lyapunov

    gamma, k = linearised(omega, p)
    A = np.array([[-gamma, k], [-1.0, 0.0]])         # d(v, phi)/dt, linearised
    Q = np.array([[Delta**2, 0.0], [0.0, 0.0]])      # noise enters v only
    cov = solve_continuous_lyapunov(A, -Q)
    return cov[1, 1], cov[0, 0]                      # Var(phi), Var(v)


SMALL_DETERMINISTIC = """\
name = "det_small"
study = "deterministic"
[model]
phi_s = 0.87
phi_d = 0.77
delta = 0.1
[sweep]
omega = { start = 0.02, stop = 0.6, num = 12 }
[integrator]
dt = 0.01
"""
