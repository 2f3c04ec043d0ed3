"""The noisy kernel's step, one step at a time, against Eqs. (4)-(5) and the Brownian-bridge formula.

Each test copies the path's generators, so it knows the normal and the uniform the kernel will
draw next, and computes what one step must give from the paper's equations written out here.
The tolerances are far below 1e-7, so a change of that size in the drift, the noise amplitude or
the bridge probability fails.
"""
import copy
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pipeline import kernels as K
from pipeline.status import Status

from .helpers import PAPER as P
from .helpers import noisy_path


OMEGA = 0.1


def eq4(v, phi):
    """Eq. (4) as printed, chi = 1, no noise."""
    return math.cos(phi) * (math.tan(phi) - P.tan_phi_d - P.dOm * v * v)


def one_step(path, omega=OMEGA):
    t0 = path.t
    return path.run(omega, t0 + path.cfg.path.dt, float(P.phi_CF(omega)))


@pytest.mark.parametrize("Delta", [0.0, 0.05])
def test_one_flowing_step_is_semi_implicit_euler_maruyama(Delta):
    """v' = v + f(v, phi) dt + Delta sqrt(dt) xi, then phi' = phi + (omega - v') dt (above phi_s: no stop)."""
    dt, v, phi = 0.01, 0.3, P.phi_s + 0.05
    path, gauss, _ = noisy_path(OMEGA, Delta, 0, dt)
    path.set_flowing(v, phi)
    xi = copy.deepcopy(gauss).standard_normal() if Delta > 0 else 0.0
    assert one_step(path) == Status.OK
    v1 = v + eq4(v, phi) * dt + Delta * math.sqrt(dt) * xi
    assert path.v == pytest.approx(v1, rel=1e-14, abs=1e-16)
    assert path.phi == pytest.approx(phi + (OMEGA - v1) * dt, rel=1e-15)
    assert path.t == pytest.approx(dt, rel=1e-15) and path.stops == 0


def test_coarse_step_sums_m_sub_normals():
    """A coarse step of a shared Brownian path: xi = (sum of m normals) / sqrt(m)."""
    dt, m, Delta, v, phi = 0.008, 4, 0.05, 0.3, P.phi_s + 0.05
    path, gauss, _ = noisy_path(OMEGA, Delta, 0, dt, m_sub=m)
    path.set_flowing(v, phi)
    xi = sum(copy.deepcopy(gauss).standard_normal(m)) / math.sqrt(m)
    one_step(path)
    assert path.v == pytest.approx(v + eq4(v, phi) * dt + Delta * math.sqrt(dt) * xi, rel=1e-14)


@pytest.mark.parametrize("side", [+1, -1])
def test_bridge_stop_probability_is_the_brownian_bridge_crossing_chance(side):
    """Between v > 0 and v' > 0 the path stops when u < exp(-2 v v' / (Delta^2 dt)), u the next uniform.

    The start velocity is solved for so that the crossing chance lies a relative 5e-8 above (side +1:
    the kernel must stop) or below (side -1: it must not) the uniform the kernel will draw.
    """
    Delta, dt, phi = 0.05, 1e-3, P.phi_s - 0.01   # below phi_s, where the flow can stop
    path, gauss, unif = noisy_path(OMEGA, Delta, 3, dt)
    xi = copy.deepcopy(gauss).standard_normal()
    u = copy.deepcopy(unif).random()
    target = -math.log(u * (1 + side * 5e-8))

    def exponent(v):
        v1 = v + eq4(v, phi) * dt + Delta * math.sqrt(dt) * xi
        return 2 * v * v1 / (Delta**2 * dt)

    v = brentq(lambda v: exponent(v) - target, 1e-9, 0.5, xtol=1e-18, rtol=1e-15)
    assert 0.1 < target < K.BRIDGE_CUTOFF   # a uniform is drawn, and the chance is not tiny
    path.set_flowing(v, phi)
    assert one_step(path) == Status.OK
    assert path.stops == (1 if side > 0 else 0)
    assert path.v == (0.0 if side > 0 else pytest.approx(v + eq4(v, phi) * dt + Delta * math.sqrt(dt) * xi))


def test_path_state_is_typed():
    """Flags are booleans and counts integers in the kernel's records, not floats."""
    assert K.STATE["flowing"] == np.bool_ and K.STATE["streak"].kind == "i" and K.STATE["mode"].kind == "i"
    for name in ("stops", "n_max", "n_min", "streak_max"):
        assert K.ACCUMULATORS[name].kind == "i", name


@pytest.mark.parametrize("omega, omega_rate", [(0.1, 0.0), (0.1, 1e-3), (0.3, -2e-3), (0.05, 0.2)])
def test_a_rest_phase_on_a_ramp_is_exact(omega, omega_rate):
    """At rest phi is the drum's turn: phi(t0 + s) = phi + the integral of omega(t) = omega + omega_rate t.
    The phase ends on phi_s (or at t_stop), and its integrals of phi and phi^2 equal adaptive quadrature's."""
    from scipy.integrate import quad
    from pipeline.kernels import drum_rate, rest_integrals, rest_phase

    phi0, phi_s, t0, t_stop = 0.77, 0.87, 12.0, 1e3
    h, phi1 = rest_phase(phi0, phi_s, omega, omega_rate, t0, t_stop)
    w = drum_rate(omega, omega_rate, t0)
    turn = quad(lambda s: drum_rate(omega, omega_rate, t0 + s), 0.0, h, epsabs=1e-15)[0]
    assert abs(phi0 + turn - phi_s) < 1e-14 and abs(phi1 - phi_s) < 1e-14
    phi = lambda s: phi0 + quad(lambda u: drum_rate(omega, omega_rate, t0 + u), 0.0, s, epsabs=1e-15)[0]
    i1, i2 = rest_integrals(phi0, phi1, h, w, omega_rate)
    assert abs(i1 - quad(phi, 0.0, h, epsabs=1e-14)[0]) < 1e-13
    assert abs(i2 - quad(lambda s: phi(s) ** 2, 0.0, h, epsabs=1e-14)[0]) < 1e-13


def test_a_drum_that_halts_before_phi_s_never_releases_the_pile():
    """Slowing at omega_rate from omega, the drum turns the pile by at most omega^2 / (2 |omega_rate|): short
    of phi_s, the rest phase lasts to t_stop (no release, no NaN)."""
    from pipeline.kernels import rest_phase

    h, phi1 = rest_phase(0.77, 0.87, 0.01, -1e-3, 0.0, 5.0)   # turns by at most 0.05 < 0.1
    assert h == 5.0 and abs(phi1 - (0.77 + 0.01 * 5.0 - 0.5e-3 * 25.0)) < 1e-15
