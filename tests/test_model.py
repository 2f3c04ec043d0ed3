import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pipeline.model import ParameterError, Params, drift, phi_CF, validate_omega


def test_phi_CF_closed_form_is_the_numerical_fixed_point():
    p = Params(0.87, 0.77, 0.1)
    for omega in (0.01, 0.2, 0.5, 1.0, 3.0, 30.0):
        numerical = brentq(lambda phi: drift(omega, phi, p), p.phi_d, math.pi / 2, xtol=1e-15)
        assert phi_CF(omega, p) == pytest.approx(numerical, abs=1e-13)


def test_phi_CF_quadratic_at_small_omega_and_bounded_by_pi_half():
    p = Params(0.87, 0.77, 0.1)
    w = 1e-3
    # Eq. (6) expanded: phi_CF - phi_d ~ delta w^2 / Omega0sq
    assert (phi_CF(w, p) - p.phi_d) / w**2 == pytest.approx(p.delta / p.Omega0sq, rel=1e-5)
    assert phi_CF(1e6, p) < math.pi / 2
    assert phi_CF(1e6, p) == pytest.approx(math.pi / 2, abs=1e-9)


def test_default_Omega0sq_and_drift_finite_at_pi_half():
    p = Params(0.87, 0.77, 0.1)
    assert p.Omega0sq == pytest.approx(1 / math.cos(0.77))
    assert p.Omega0sq == pytest.approx(1.4, abs=0.01)  # the paper's quoted value
    assert np.isfinite(drift(1.0, math.pi / 2, p))
    assert drift(0.0, math.pi / 2, p) == pytest.approx(1.0)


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


def test_omega_must_be_positive():
    with pytest.raises(ParameterError):
        validate_omega([0.1, 0.0])
