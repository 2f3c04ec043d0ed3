"""Stiff and extreme cases: a correct finite result checked against a reference, or a clear refusal."""
import math

import numpy as np
import pytest

from pipeline import store
from pipeline.cli import main
from pipeline.model import PHI_BOUND, Params
from pipeline.status import Status

from .helpers import SMALL_DETERMINISTIC, noisy_lanes, noisy_path, reference_avalanche, write_spec
from .helpers import avalanche as det



def test_stiff_friction_refuses_with_the_largest_stable_step_which_then_works(project, capsys):
    """delta = 1e3: v relaxes at ~2 delta Omega0sq v cos(phi), far beyond 1/dt at dt = 0.1."""
    text = SMALL_DETERMINISTIC.replace("delta = 0.1", "delta = 1000.0").replace("dt = 0.01", "dt = 0.1").replace(
        "omega = { start = 0.02, stop = 0.6, num = 12 }", "omega = [0.3]")
    path = write_spec(project / "experiments", text)
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert "integrator.dt" in err and "largest stable step" in err
    largest = float(err.rsplit("largest stable step is ", 1)[1].split()[0])
    # stable is not accurate: at half the limit v_min is off by ~5e-6, at a twentieth by ~1e-9
    out = det(0.3, 0.05 * largest, delta=1000.0)
    assert out.status == Status.OK and not out.stopped
    ref = reference_avalanche(0.3, delta=1000.0)
    assert out.v_min == pytest.approx(ref["v_min"], abs=1e-8)


def test_omega_to_zero_long_rest_phases():
    omega = 1e-4
    out = det(omega, 0.005)
    ref = reference_avalanche(omega)
    assert out.status == Status.OK and out.stopped
    assert out.T_av == pytest.approx(ref["T_av"], abs=1e-9) and out.phi_r == pytest.approx(ref["phi_r"], abs=1e-10)
    T_rpr = (0.87 - out.phi_r) / omega
    assert 1900 < T_rpr < 2100 and math.isfinite(T_rpr)


def test_phi_s_close_to_phi_d_small_avalanches():
    phi_s, phi_d = 0.7701, 0.77
    out = det(1e-3, 0.005, phi_s=phi_s, phi_d=phi_d)  # omega_T is tiny here: 0.01 already flows
    assert out.status == Status.OK and out.stopped
    ref = reference_avalanche(1e-3, phi_s=phi_s, phi_d=phi_d)
    for key in ("T_av", "phi_r", "phi_max"):
        assert getattr(out, key) == pytest.approx(ref[key], abs=1e-9), key


def test_large_omega_phi_CF_approaches_but_never_reaches_pi_half():
    """phi_max - phi_s ~ omega^2 / (2 F_s) on the start-up: past pi/2 at omega = 1, past pi from omega = 3."""
    p = Params(0.87, 0.77, 0.1)
    for omega in (1.0, 3.0, 10.0):
        assert p.phi_CF(omega) < math.pi / 2
    flows = det(1.0, 0.005)
    assert flows.status == Status.OK and not flows.stopped and math.pi / 2 < flows.phi_peak < PHI_BOUND
    for omega in (3.0, 10.0):   # the start-up from rest would turn the pile past pi: refused, not continued
        out = det(omega, 0.005)
        assert out.status == Status.DOMAIN_EXIT and out.phi_peak >= PHI_BOUND, omega


def test_a_cell_that_leaves_the_domain_is_flagged_and_the_others_kept(project, capsys):
    """omega = 5: the start-up from rest turns the pile past pi. That row is flagged; the others are exact."""
    text = SMALL_DETERMINISTIC.replace("omega = { start = 0.02, stop = 0.6, num = 12 }", "omega = [0.1, 0.5, 5.0]")
    path = write_spec(project / "experiments", text)
    assert main(["run", str(path)]) == 3   # dataset written, some cells failed
    err = capsys.readouterr().err
    assert len([line for line in err.splitlines() if "warning" in line]) == 1 and "omega=5" in err
    ds = store.read(project / "results" / "det_small.nc")
    assert ds.status.attrs["flag_meanings"].split()[int(ds.status.sel(omega=5.0))] == "domain_exit"
    assert (ds.status.sel(omega=[0.1, 0.5]) == Status.OK).all()
    assert np.isnan(ds.v_min.sel(omega=5.0)) and np.isnan(ds.phi_peak.sel(omega=5.0))
    for omega in (0.1, 0.5):   # exactly what the kernel gives for that omega alone
        alone = det(omega, 0.01)
        assert float(ds.v_min.sel(omega=omega)) == alone.v_min and float(ds.phi_peak.sel(omega=omega)) == alone.phi_peak
    assert float(ds.T_av.sel(omega=0.1)) == det(0.1, 0.01).T_av


@pytest.mark.parametrize("Delta", [1.0, 3.0])
def test_large_noise_leaves_the_domain_and_says_so(Delta):
    """Noise of order 1 kicks phi to -pi or +pi within a few avalanches (both seeds here, measured: t ~ 11-15).

    Both kernels stop at the step that would leave, keeping the last state inside the domain, whose
    statistics so far are finite; the lanes of the production kernel fail at the same step as the
    scalar reference on the same streams.
    """
    path, _, _ = noisy_path(0.3, Delta, 0, 1e-3, base_seed=3)
    status = path.run(0.3, 200.0, float(path.p.phi_CF(0.3)))
    assert status == Status.DOMAIN_EXIT
    assert path.t < 200.0 and PHI_BOUND - 0.1 < abs(path.phi) < PHI_BOUND
    stats = path.statistics()
    assert math.isfinite(stats["phi_mean"]) and 0.0 <= stats["stuck_fraction"] <= 1.0
    lanes = noisy_lanes(0.3, Delta, [0], 1e-3, base_seed=3)
    assert lanes.run(0.3, 200.0, float(path.p.phi_CF(0.3)))[0] == Status.DOMAIN_EXIT
    assert lanes.t[0] == pytest.approx(path.t, abs=1e-9) and lanes.phi[0] == pytest.approx(path.phi, abs=1e-9)


def test_noisy_dt_beyond_the_explicit_limit_is_refused_before_running(project, capsys):
    text = """name = "stiff"
study = "noisy"
[model]
phi_s = 0.87
phi_d = 0.77
delta = 1000.0
[sweep]
omega = [0.3]
Delta = [0.05]
seeds = 1
base_seed = 1
[integrator]
dt = 0.05
t_end = 10
transient = 1
"""
    path = write_spec(project / "experiments", text)
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert "integrator.dt" in err and "dt <=" in err
    bound = float(err.split("dt <= ")[1].split()[0])
    path.write_text(text.replace("dt = 0.05", f"dt = {bound}"))
    assert main(["run", str(path)]) == 0
    ds = store.read(project / "results" / "stiff.nc")
    assert np.isfinite(ds.phi_mean).all() and np.isfinite(ds.phi_std).all()
    # stiff friction holds v near omega, so phi climbs from phi_s towards phi_CF (~1.563) and stays below it
    assert 0.87 < ds.phi_mean.item() < ds.phi_CF.item() < math.pi / 2
