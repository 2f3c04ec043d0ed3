"""The schemes study: omega_T against the step for each deterministic integrator (where the paper's 0.35 comes from)."""
import numpy as np
import pytest

from pipeline import store
from pipeline.cli import main

from pipeline.observables import observed_order

from .helpers import MODEL, write_spec

SPEC = """name = "omega_T_scheme"
study = "schemes"
""" + MODEL + """[sweep]
omega = {{ start = 0.05, stop = 1.0, num = 20 }}
[integrator]
schemes = {schemes}
dt = {dt}
"""


def run(project, schemes, dt):
    spec = write_spec(project / "experiments", SPEC.format(schemes=schemes, dt=dt), "schemes.toml")
    assert main(["run", str(spec), "--workers", "2"]) == 0
    return store.read(project / "results" / "omega_T_scheme.nc")


def test_explicit_euler_reaches_the_papers_omega_T_at_a_coarse_step(project):
    ds = run(project, '["rk4", "euler", "semi_implicit_euler"]', "[0.001, 0.002, 0.004, 0.03, 0.04]")
    assert ds.omega_T.dims == ("scheme", "dt")
    rk4 = ds.omega_T.sel(scheme="rk4")
    assert np.allclose(rk4, 0.2271484, atol=1e-6)                     # converged at every step
    euler = ds.omega_T.sel(scheme="euler")
    assert float(euler.sel(dt=0.03)) < 0.35 < float(euler.sel(dt=0.04))   # the paper's value, near dt = 0.036
    assert float(ds.omega_T.sel(scheme="semi_implicit_euler", dt=0.04)) < 0.2271484   # converges from below
    # Both first-order schemes converge to RK4's omega_T at order 1.
    fine = [0.001, 0.002, 0.004]
    for scheme in ("euler", "semi_implicit_euler"):
        err = abs(ds.omega_T.sel(scheme=scheme, dt=fine).values - float(rk4.sel(dt=0.001)))
        assert 0.8 < observed_order(np.array(fine), err) < 1.2, (scheme, err)
    assert (ds.status == 0).all()


def test_an_unknown_scheme_is_refused(project, capsys):
    spec = write_spec(project / "experiments", SPEC.format(schemes='["rk4", "leapfrog"]', dt="[0.01]"))
    assert main(["run", str(spec)]) == 2
    assert "integrator.schemes[1]" in capsys.readouterr().err


@pytest.mark.parametrize("scheme", ["euler", "semi_implicit_euler"])
def test_the_deterministic_study_takes_a_scheme(project, scheme):
    from .helpers import SMALL_DETERMINISTIC

    text = SMALL_DETERMINISTIC.replace("dt = 0.01", f"dt = 0.01\nscheme = \"{scheme}\"")
    spec = write_spec(project / "experiments", text)
    assert main(["run", str(spec)]) == 0
    ds = store.read(project / "results" / "det_small.nc")
    assert scheme.replace("_", "-").split("-")[0] in ds.attrs["integrator"].lower()


def test_a_continuous_deterministic_ramp_switches_at_omega_T_minus_a_gap_linear_in_epsilon(project):
    """omega(t) = 0.15 + epsilon t with RK4: the last stop approaches omega_T, the gap falling as epsilon^1."""
    text = """name = "ramp_continuous"
study = "continuous_ramp"
""" + MODEL + """[ramp]
epsilon = [1e-3, 3e-4, 1e-4, 3e-5]
"""
    spec = write_spec(project / "experiments", text)
    assert main(["run", str(spec), "--workers", "2"]) == 0
    ds = store.read(project / "results" / "ramp_continuous.nc")
    assert float(ds.omega_T) == pytest.approx(0.2271484, abs=1e-6)
    assert np.all(np.diff(ds.switch_omega.values) > 0) and np.all(ds.switch_omega < ds.omega_T)
    assert 0.9 < ds.gap.attrs["fitted_power"] < 1.1
    # the stops: about (omega_T - 0.15) / (epsilon * period), more the slower the ramp
    assert np.all(np.diff(ds.avalanches.values) > 0)
