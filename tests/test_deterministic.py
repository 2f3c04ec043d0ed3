"""The deterministic kernel against analytic limits and an independent scipy reference."""
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.special import ellipk

from pipeline.observables import observed_order
from pipeline.schemes import EULER, RK4, SEMI_IMPLICIT_EULER
from pipeline.status import Status

from .helpers import avalanche as run
from .helpers import reference_avalanche


PHI_S, PHI_D = 0.87, 0.77
OM = 1 / math.cos(PHI_D)


@pytest.mark.parametrize("omega", [0.01, 0.1, 0.3])
def test_delta_zero_is_a_pendulum(omega):
    """delta = 0: phi'' = -sin(phi - phi_d)/cos(phi_d), a pendulum about phi_d started at phi_s with phi' = omega.

    Energy conservation gives phi_r = 2 phi_d - phi_s (the paper's phi_d = (phi_s + phi_r)/2) and
    cos(phi_max - phi_d) = cos(phi_s - phi_d) - omega^2 cos(phi_d)/2; T_av is a pendulum period
    less the time from phi_r up to phi_s.
    """
    r = run(omega, delta=0.0)
    assert r.status == Status.OK and r.stopped
    assert r.phi_r == pytest.approx(2 * PHI_D - PHI_S, abs=1e-10)
    amp = math.acos(math.cos(PHI_S - PHI_D) - 0.5 * omega**2 * math.cos(PHI_D))
    assert r.phi_max == pytest.approx(PHI_D + amp, abs=1e-10)
    assert r.phi_min == pytest.approx(PHI_D - amp, abs=1e-10)
    period = 4 * ellipk(math.sin(amp / 2) ** 2) / math.sqrt(OM)
    E = 0.5 * omega**2 - OM * math.cos(PHI_S - PHI_D)
    rise, _ = quad(lambda p: 1 / math.sqrt(2 * (E + OM * math.cos(p - PHI_D))), 2 * PHI_D - PHI_S, PHI_S,
                   epsabs=1e-13, epsrel=1e-13)
    assert r.T_av == pytest.approx(period - rise, abs=1e-9)


@pytest.mark.parametrize("omega", [0.05, 0.2])
def test_matches_independent_reference(omega):
    ref = reference_avalanche(omega)
    r = run(omega, dt=0.005)
    for key in ("T_av", "phi_r", "phi_max", "phi_min", "v_min"):
        assert getattr(r, key) == pytest.approx(ref[key], abs=1e-9), key


# Observed order of the RK4 kernel against the independent scipy reference (not against itself, as the
# accuracy study does): declared order and the band it must fall in. phi_max converges faster
# (measured ~5.4): dphi/dt = 0 there, so the event-time error does not enter.
RK4_AGAINST_SCIPY = [
    ("T_av", RK4.order, (-0.5, 0.5)),
    ("phi_r", RK4.order, (-0.5, 0.5)),
    ("phi_min", RK4.order, (-0.5, 0.5)),
    ("phi_max", RK4.order, (-0.5, 2.0)),
]


@pytest.mark.parametrize("key, declared, band", RK4_AGAINST_SCIPY)
def test_observed_order_against_scipy_is_the_declared_one(key, declared, band):
    """Nested step ladder; errors below 1e-13 (the reference's own floor) are left out of the fit."""
    omega = 0.15
    ref = reference_avalanche(omega)
    dts = np.array([0.16, 0.08, 0.04, 0.02, 0.01, 0.005, 0.0025])
    err = np.array([abs(getattr(run(omega, dt=dt), key) - ref[key]) for dt in dts])
    order = observed_order(dts, err, 1e-13)
    assert declared + band[0] < order < declared + band[1], (key, err, order)
    assert err[dts == 0.01][0] < 1e-9, (key, err)


def test_small_omega_scaling_of_phi_max():
    """phi_max - phi_s -> omega^2 / (2 F_s), F_s = dv/dt at (0, phi_s): v grows linearly until v = omega."""
    F_s = math.sin(PHI_S) - math.cos(PHI_S) * math.tan(PHI_D)
    ratios = [(run(w).phi_max - PHI_S) / w**2 for w in (4e-3, 2e-3, 1e-3)]
    assert ratios[-1] == pytest.approx(1 / (2 * F_s), rel=2e-3)
    # the correction is O(omega^2): halving omega cuts the deviation by about 4
    dev = [abs(x - 1 / (2 * F_s)) for x in ratios]
    assert dev[0] > dev[1] > dev[2]


def test_extremes_bracket_the_angles_of_repose():
    for omega in (0.01, 0.1, 0.2, 0.226):
        r = run(omega)
        assert r.status == Status.OK and r.stopped
        assert r.phi_max > PHI_S and r.phi_min < r.phi_r < PHI_D


def reference_omega_T(delta=0.1):
    return brentq(lambda w: reference_avalanche(w, delta=delta)["v_min"], 0.1, 0.5, xtol=1e-13)


def test_omega_T_against_reference_and_under_refinement():
    ref = reference_omega_T()
    crit = lambda dt: (lambda w: run(w, dt=dt).v_min)  # noqa: E731
    from pipeline.observables import find_root

    w1 = find_root(crit(0.005), 0.1, 0.5, xtol=1e-12)[0]
    w2 = find_root(crit(0.0025), 0.1, 0.5, xtol=1e-12)[0]
    assert abs(w1 - w2) < 1e-8
    assert abs(w2 - ref) < 1e-8
    assert ref == pytest.approx(0.2271484, abs=1e-6)


def test_classification_on_both_sides_of_omega_T():
    """Just below omega_T v touches 0 nearly tangentially; just above, v stays positive for all time."""
    w_T = reference_omega_T()
    below, above = run(w_T - 1e-6), run(w_T + 1e-6)
    assert below.status == Status.OK and below.stopped and math.isfinite(below.T_av)
    assert above.status == Status.OK and not above.stopped and math.isnan(above.T_av)
    # independent: scipy's long run from rest never brings v back to 0 above omega_T
    from scipy.integrate import solve_ivp

    w = w_T + 1e-3
    s = solve_ivp(lambda t, y: [math.sin(y[1]) - math.cos(y[1]) * (math.tan(PHI_D) + 0.1 * OM * y[0] ** 2),
                                w - y[0]], (0, 400), [0, PHI_S], method="DOP853", rtol=1e-11, atol=1e-12,
                  dense_output=True)
    v = s.sol(np.linspace(2, 400, 200001))[0]
    assert v.min() > 0
    assert v.min() == pytest.approx(run(w).v_min, abs=1e-6)


def test_fast_drum_start_up_passes_pi_half_but_settles():
    r = run(1.0)
    assert r.status == Status.OK and not r.stopped
    assert r.phi_peak > math.pi / 2 and np.isfinite(r.v_min)


def test_step_beyond_stability_is_reported():
    r = run(0.1, dt=3.0)
    assert r.status == Status.UNSTABLE
    assert 3.0 * r.rho_max > RK4.stability


# The first-order schemes of the schemes study, against the same reference: (scheme, observable, declared, band).
EULER_AGAINST_SCIPY = [
    (EULER, "T_av", EULER.order, (-0.25, 0.25)),
    (EULER, "phi_r", EULER.order, (-0.25, 0.25)),
    (SEMI_IMPLICIT_EULER, "T_av", SEMI_IMPLICIT_EULER.order, (-0.25, 0.25)),
    (SEMI_IMPLICIT_EULER, "phi_r", SEMI_IMPLICIT_EULER.order, (-0.25, 0.25)),
]


@pytest.mark.parametrize("scheme, key, declared, band", EULER_AGAINST_SCIPY,
                         ids=[f"{s.name}-{k}" for s, k, *_ in EULER_AGAINST_SCIPY])
def test_first_order_schemes_have_their_declared_order(scheme, key, declared, band):
    from pipeline.model import Params
    from pipeline.studies import deterministic as D

    omega, p = 0.15, Params(PHI_S, PHI_D, 0.1)
    ref = reference_avalanche(omega)
    dts = np.array([4e-3, 2e-3, 1e-3, 5e-4])
    err = np.array([abs(getattr(D.avalanche_cell((p.coefficients(), omega), D.rk4_config(dt, 1e4, scheme.name)), key)
                        - ref[key]) for dt in dts])
    order = observed_order(dts, err)
    assert declared + band[0] < order < declared + band[1], (scheme.name, key, err, order)
