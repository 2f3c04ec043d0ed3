"""The readings study (issue 20, item 3) and what it rests on: explicit Euler-Maruyama in the lanes, the noise
conventions, the delta_eff mapping of explicit Euler, and the refusals of a readings spec.

References independent of the code under test: the deterministic kernel's explicit Euler (event location on
the step length, kernels.avalanche) for the lanes' scheme at Delta = 0; a fine path on the same Brownian path
for the strong order; the lanes run directly at Delta sqrt(dt) for the per-step convention; the linearised
oscillator for the widths; the omega_T_scheme ladder for Euler's omega_T at dt = 0.036.
"""
from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import xarray as xr

from pipeline import theory
from pipeline.cli import main
from pipeline.model import Params
from pipeline.observables import observed_order
from pipeline.status import Status
from pipeline.studies._paths import Paths
from pipeline.studies.deterministic import omega_T_of_sweep, rk4_config
from pipeline.studies.readings import effective_Delta

from .helpers import BAND, PAPER, TAU_CF, noisy_lanes, write_spec

GRID = np.linspace(0.1, 1.0, 19)


def _omega_T(p, scheme, dt):
    status, value = omega_T_of_sweep(p.coefficients(), GRID, rk4_config(dt, 1e4, scheme))
    assert status == Status.OK
    return value


@pytest.mark.parametrize("delta, dt", [(0.1, 0.036), (0.1, 0.02)])
def test_explicit_lanes_at_delta_zero_switch_where_the_deterministic_explicit_euler_does(delta, dt):
    """Just below the deterministic kernel's explicit-Euler omega_T the explicit lanes avalanche on and on; just
    above, they never stop; siem lanes at the same omegas (siem's omega_T is 0.227) flow continuously."""
    p = Params(0.87, 0.77, delta)
    omega_T = _omega_T(p, "euler", dt)
    assert omega_T > _omega_T(p, "semi_implicit_euler", dt) + 0.03   # the scheme matters here
    for omega, stops in ((omega_T - 0.01, "many"), (omega_T + 0.01, "none")):
        for explicit in (True, False):
            lanes = Paths(p, 0.0, dt, BAND, TAU_CF, [(1, (omega, 0.0, 0))], explicit=explicit)
            assert lanes.run(omega, 400.0, float(p.phi_CF(omega)))[0] == Status.OK
            n = int(lanes.stops[0])
            if explicit and stops == "many":
                assert n > 20, (omega, n)
            else:
                assert n == 0, (omega, explicit, n)


def test_explicit_euler_maruyama_converges_at_strong_order_one():
    """In continuous flow on one Brownian path (m_sub fine increments per coarse step), the end state's RMS
    error against the finest path falls as dt^1 (the noise is additive: order 1, as EULER_MARUYAMA declares)."""
    from pipeline.schemes import EULER_MARUYAMA

    omega, Delta, h, T, seeds = 0.8, 0.05, 2.5e-4, 8.0, list(range(16))
    phi0 = float(PAPER.phi_CF(omega))

    def end_state(m_sub):
        lanes = noisy_lanes(omega, Delta, seeds, h * m_sub, m_sub=m_sub, explicit=True).set_flowing(omega, phi0)
        assert np.all(lanes.run(omega, T, phi0) == Status.OK) and np.all(lanes.stops == 0)
        return np.stack([lanes.v, lanes.phi])

    fine = end_state(1)
    levels = [64, 32, 16, 8]
    errors = [math.sqrt(np.mean(np.sum((end_state(m) - fine) ** 2, axis=0))) for m in levels]
    order = observed_order(h * np.array(levels), errors)
    assert abs(order - EULER_MARUYAMA.order) < 0.2, (order, errors)


def test_the_explicit_step_widens_the_continuous_flow_as_its_lost_damping_says():
    """At omega = 1 the width of explicit Euler-Maruyama at dt = 0.036 over siem's is sqrt(gamma / (gamma - k dt))
    (theory.euler_delta_eff: the step damps at gamma - k dt), within 3 standard errors and 1/Q (the trigger's
    finite-bandwidth correction, which cancels mostly in the ratio)."""
    omega, Delta, seeds = 1.0, 0.05, list(range(6))
    level = float(PAPER.phi_CF(omega))
    widths = []
    for dt, explicit in ((1e-3, False), (0.036, True)):
        lanes = noisy_lanes(omega, Delta, seeds, dt, explicit=explicit).set_flowing(omega, level)
        lanes.run(omega, 100.0, level)
        lanes.reset_statistics()
        assert np.all(lanes.run(omega, 3100.0, level) == Status.OK) and np.all(lanes.stops == 0)
        w = np.array([s["phi_max_mean"] - s["phi_min_mean"] for s in lanes.statistics()])
        widths.append((w.mean(), w.std(ddof=1) / math.sqrt(len(w))))
    (siem, se_siem), (euler, se_euler) = widths
    gamma, k = PAPER.linearised(omega)
    expected = math.sqrt(gamma / (gamma - k * 0.036))
    ratio = euler / siem
    se = ratio * math.hypot(se_siem / siem, se_euler / euler)
    assert abs(ratio - expected) < 3 * se + 0.02, (ratio, expected, se)
    assert ratio > 1.1   # the effect is resolved: not 1 within the errors


def test_delta_eff_is_the_damping_ratio_and_maps_eulers_omega_T_onto_the_exact_one():
    p = PAPER
    assert theory.euler_delta_eff(p, 0.5, 0.0) == p.delta
    omega, dt = 0.35, 0.036
    phi_CF = float(p.phi_CF(omega))
    printed = p.delta * (1 - dt / (2 * p.delta * p.Omega0sq * omega * math.cos(phi_CF) ** 2))   # the form
    assert theory.euler_delta_eff(p, omega, dt) == pytest.approx(printed, rel=1e-12)
    deltas = np.array([0.02, 0.03, 0.04, 0.05, 0.07, 0.1])
    exact = np.array([_omega_T(Params(0.87, 0.77, d), "rk4", 0.005) for d in deltas])
    for dt in (0.01, 0.02, 0.03):
        euler = _omega_T(p, "euler", dt)
        assert theory.euler_omega_T(p, dt, deltas, exact) == pytest.approx(euler, rel=0.03), dt
    assert math.isnan(theory.euler_omega_T(p, 0.1, deltas, exact))   # the root leaves the table: no number


READINGS = """
name = "readings"
study = "readings"
[model]
phi_s = 0.87
phi_d = 0.77
[sweep]
delta = [0.1]
omega = [0.3, 1.0]
Delta = [0.05]
seeds = 3
base_seed = 11
[readings]
scheme = ["siem", "euler_maruyama"]
dt = [2e-3, 0.036]
t_end = 600
transient = 100
criterion = [5, 50]
omega_T_grid = { start = 0.1, stop = 1.0, num = 19 }
"""


@pytest.fixture(scope="module")
def readings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readings")
    spec = write_spec(folder, READINGS, "readings.toml")
    out = folder / "readings.nc"
    assert main(["--results", str(folder / "results"), "run", str(spec), "--out", str(out), "--workers", "2",
                 "--no-cache"]) == 0
    with xr.open_dataset(out) as ds:
        return ds.load()


def test_the_readings_dataset_holds_every_combination_and_each_schemes_omega_T(readings):
    ds = readings
    assert dict(ds.sizes) == {"delta": 1, "scheme": 2, "noise": 2, "omega": 2, "Delta": 1, "seed": 3,
                              "criterion": 2, "f_CF_level": 3}
    assert (ds.status == Status.OK).all()
    omega_T = ds.omega_T.sel(delta=0.1)
    # siem's deterministic part at dt 2e-3 is within O(dt) of the exact 0.2271484; explicit Euler at 0.036 lies
    # between the omega_T_scheme ladder's 0.3221 (dt 0.03) and 0.3666 (dt 0.04)
    assert abs(float(omega_T.sel(scheme="siem")) - 0.2271484) < 0.005
    assert 0.3221 < float(omega_T.sel(scheme="euler_maruyama")) < 0.3666
    np.testing.assert_allclose(ds.Delta_effective.sel(noise="per_step").squeeze(),
                               0.05 * np.sqrt(ds.dt), rtol=1e-15)
    assert (ds.Delta_effective.sel(noise="langevin") == 0.05).all()


def test_a_per_step_cell_is_the_langevin_path_of_strength_Delta_sqrt_dt(readings):
    """The same streams run directly at Delta sqrt(dt) give the per-step cell's numbers exactly (in the phase
    study's segments: the transient, then to 500 and 600, so that the partial sums round alike)."""
    from pipeline.studies.phase import SEGMENT

    p, omega, dt = PAPER, 0.3, 0.036
    cells = readings.sel(delta=0.1, scheme="euler_maruyama", noise="per_step", omega=omega, Delta=0.05)
    lanes = Paths(p, 0.05 * math.sqrt(dt), dt, BAND, TAU_CF, [(11, (omega, 0.05, s)) for s in range(3)], explicit=True)
    lanes.run(omega, 100.0, float(p.phi_CF(omega)))
    lanes.reset_statistics()
    for t in (SEGMENT, 600.0):
        lanes.run(omega, t, float(p.phi_CF(omega)))
    np.testing.assert_array_equal(cells.n_stops.values, lanes.stops)
    np.testing.assert_array_equal(cells.phi_std.values, [s["phi_std"] for s in lanes.statistics()])
    assert effective_Delta(0.05, "per_step", dt) == 0.05 * math.sqrt(dt)


def test_the_langevin_width_at_omega_one_is_the_linearised_oscillators(readings):
    w = readings.sel(delta=0.1, scheme="siem", noise="langevin", Delta=0.05)
    predicted = theory.extremes_width(PAPER, 1.0, 0.05)
    gamma, k = PAPER.linearised(1.0)
    assert abs(float(w.width) / predicted - 1) < 3 * float(w.width_se) / predicted + gamma / math.sqrt(k)


@pytest.mark.parametrize("change, key, message", [
    ('dt = [2e-3, 0.036]', "readings.dt", "must give one step per scheme (2), got 1"),
    ('scheme = ["siem", "euler_maruyama"]', "readings.scheme[1]", "must be one of siem, euler_maruyama, got 'rk4'"),
    ('t_end = 600', "readings.width_omega", "0.5 is not in sweep.omega"),
    ('dt = [2e-3, 0.036]', "readings.dt[1]", "cannot be stable"),
])
def test_a_bad_readings_spec_is_refused_in_one_line_naming_the_key(change, key, message, tmp_path, capsys):
    replacement = {"readings.dt": 'dt = [2e-3]', "readings.scheme[1]": 'scheme = ["siem", "rk4"]',
                   "readings.width_omega": 't_end = 600\nwidth_omega = 0.5', "readings.dt[1]": 'dt = [2e-3, 40.0]'}[key]
    text = READINGS.replace(change, replacement)
    if key == "readings.dt[1]":
        text = text.replace("t_end = 600", "t_end = 6000")
    spec = write_spec(tmp_path, textwrap.dedent(text), "readings.toml")
    assert main(["--results", str(tmp_path / "results"), "run", str(spec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and message in err[0] and "readings.toml" in err[0], err
    assert not (tmp_path / "results" / "readings.nc").exists()
