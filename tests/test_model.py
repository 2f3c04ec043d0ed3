import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pipeline.errors import ParameterError
from pipeline import theory
from pipeline.model import Params

from .helpers import linearised_variances



def test_phi_CF_closed_form_is_the_numerical_fixed_point():
    p = Params(0.87, 0.77, 0.1)
    for omega in (0.01, 0.2, 0.5, 1.0, 3.0, 30.0):
        # Eq. (4) as printed (tan form), independent of the sin/cos form the model uses
        eq4 = lambda phi: math.cos(phi) * (math.tan(phi) - p.tan_phi_d - p.dOm * omega**2)  # noqa: E731
        numerical = brentq(eq4, p.phi_d, math.pi / 2 - 1e-12, xtol=1e-15)
        assert p.phi_CF(omega) == pytest.approx(numerical, abs=1e-13)


def test_phi_CF_quadratic_at_small_omega_and_bounded_by_pi_half():
    p = Params(0.87, 0.77, 0.1)
    w = 1e-3
    # Eq. (6) expanded: phi_CF - phi_d ~ delta w^2 / Omega0sq
    assert (p.phi_CF(w) - p.phi_d) / w**2 == pytest.approx(p.delta / p.Omega0sq, rel=1e-5)
    assert p.phi_CF(1e6) < math.pi / 2
    assert p.phi_CF(1e6) == pytest.approx(math.pi / 2, abs=1e-9)


def test_default_Omega0sq_and_drift_finite_at_pi_half():
    p = Params(0.87, 0.77, 0.1)
    assert p.Omega0sq == pytest.approx(1 / math.cos(0.77))
    assert p.Omega0sq == pytest.approx(1.4, abs=0.01)  # the paper's quoted value
    assert np.isfinite(p.drift(1.0, math.pi / 2))
    assert p.drift(0.0, math.pi / 2) == pytest.approx(1.0)
    # away from pi/2 it is Eq. (4) as printed
    v, phi = 0.3, 0.8
    assert p.drift(v, phi) == pytest.approx(math.cos(phi) * (math.tan(phi) - p.tan_phi_d - p.dOm * v * v), rel=1e-14)


@pytest.mark.parametrize("kwargs, key", [
    (dict(phi_s=0.7, phi_d=0.77, delta=0.1), "phi_s"),
    (dict(phi_s=1.6, phi_d=0.77, delta=0.1), "phi_s"),
    (dict(phi_s=0.87, phi_d=-0.1, delta=0.1), "phi_d"),
    (dict(phi_s=0.87, phi_d=0.77, delta=-1.0), "delta"),
    (dict(phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=0.0), "Omega0sq"),
    (dict(phi_s=float("nan"), phi_d=0.77, delta=0.1), "phi_s"),
])
def test_impossible_parameters_are_refused(kwargs, key):
    with pytest.raises(ParameterError) as e:
        Params(**kwargs)
    assert e.value.key == key


@pytest.mark.parametrize("omega", [0.1, 0.8, 3.0])
@pytest.mark.parametrize("params", [Params(0.87, 0.77, 0.1), Params(0.6, 0.3, 2.0, Omega0sq=1.1)])
def test_ou_variances_solve_the_lyapunov_equation_of_the_linearised_flow(params, omega):
    """The closed forms Delta^2/(2 gamma k) and Delta^2/(2 gamma) against a numerical Lyapunov solution
    with a finite-difference Jacobian."""
    Delta = 0.05
    var_phi, var_v = theory.ou_variances(params, omega, Delta)
    ref_phi, ref_v = linearised_variances(omega, Delta, params)
    assert var_phi == pytest.approx(ref_phi, rel=1e-7) and var_v == pytest.approx(ref_v, rel=1e-7)
