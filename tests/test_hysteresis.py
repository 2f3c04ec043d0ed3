"""The hysteresis study (issue 22): continuous noisy ramps on the lanes, their windows and loop areas, the
noiseless limit against the scheme's own omega_T, the two-state master equation against a synthetic process
with known rates, and the refusals."""
from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from pipeline import analysis, theory
from pipeline.cli import main
from pipeline.studies.hysteresis import cf_overlap, window_times

from .helpers import MODEL, write_spec

SPEC = """
name = "h"
study = "hysteresis"
""" + MODEL + """[sweep]
Delta = {Delta}
seeds = {seeds}
base_seed = 5
[hysteresis]
epsilon = {epsilon}
omega_low = {omega_low}
omega_high = {omega_high}
windows = 10
"""
RANGE = {"omega_low": 0.1, "omega_high": 0.3}


def _run(tmp_path, capsys, **keys):
    tmp_path.mkdir(parents=True, exist_ok=True)
    spec = write_spec(tmp_path, SPEC.format(**{"Delta": "[0.0]", "seeds": 1, "epsilon": "[1e-3]", **RANGE, **keys}))
    assert main(["run", str(spec), "--results", str(tmp_path / "results"), "--no-cache"]) == 0
    capsys.readouterr()
    return xr.open_dataset(tmp_path / "results" / "h.nc")


def test_windows_tile_the_ramp_up_then_down():
    T, spans = window_times(1e-3, 0.1, 0.3, 10)
    assert T == pytest.approx(200.0) and spans.shape == (20, 2)
    assert spans[0, 0] == 0.0 and spans[-1, 1] == pytest.approx(400.0)
    np.testing.assert_allclose(spans[1:, 0], spans[:-1, 1])   # no gap, no overlap
    np.testing.assert_allclose(spans[:, 1] - spans[:, 0], 20.0)


def test_a_long_phase_counts_whole_in_every_window_it_overlaps_and_a_short_one_not_at_all():
    spans = np.array([[0.0, 10.0], [10.0, 20.0], [20.0, 30.0]])
    phases = np.array([[2.0, 4.0],      # short (2 <= tau): never continuous flow
                       [5.0, 25.0]])    # long (20 > tau): 5 in the first, 10 in the second, 5 in the third
    np.testing.assert_allclose(cf_overlap(phases, spans, 10.0), [5.0, 10.0, 5.0])
    np.testing.assert_allclose(cf_overlap(phases, spans, 30.0), [0.0, 0.0, 0.0])


def test_the_noiseless_up_ramp_switches_below_the_schemes_omega_T_by_about_15_epsilon(tmp_path, capsys):
    """At Delta = 0 the loop is the stick-slip branch: the up ramp stops until just below omega_T and flows
    from there on; the down ramp never stops (continuous flow is a stable focus at every omega > 0). The switch
    lags omega_T of the same scheme and step (semi-implicit Euler at dt = 1e-3: 0.2269782, omega_T_scheme.nc)
    by 12-17 epsilon, as the continuous RK4 ramps lag RK4's by 13-16 (ramp_continuous.nc: the lag is 2.4-3
    stick-slip periods, and where in its cycle the ramp meets omega_T moves it by a period), and the loop area of f_CF
    is minus the stick-slip stretch of the up ramp, to within one window."""
    omega_T = 0.22697823   # results/omega_T_scheme.nc, semi_implicit_euler at dt = 1e-3
    ds = _run(tmp_path, capsys, epsilon="[1e-3, 3e-4]")
    for e in (1e-3, 3e-4):
        d = ds.sel(epsilon=e, Delta=0.0, seed=0)
        switch = float(d.switch_omega.sel(direction="up"))
        assert 12.0 <= (omega_T - switch) / e <= 17.0, (e, switch)
        assert math.isnan(float(d.switch_omega.sel(direction="down")))
        assert np.all(d.f_CF.sel(direction="down") == 1.0) and np.all(d.stop_rate.sel(direction="down") == 0.0)
        up = d.f_CF.sel(direction="up")
        assert np.all(up.where(d.omega_lower + 0.02 <= switch, drop=True) == 0.0)   # windows wholly below the switch
        assert np.all(up.where(d.omega_lower >= switch, drop=True) == 1.0)
        assert abs(float(d.loop_area_f_CF) + (switch - 0.1)) <= 0.02
    assert ds.f_CF.dims == ("direction", "epsilon", "Delta", "seed", "window") and "omega" in ds.f_CF.coords


def test_a_cell_is_the_same_whatever_else_the_spec_ramps(tmp_path, capsys):
    """Streams are keyed by (epsilon, Delta, seed) and each rate's paths share lanes of their own: a cell run
    beside other rates, Deltas and seeds is bit-identical to the cell run alone."""
    both = _run(tmp_path / "a", capsys, Delta="[0.0, 0.05]", seeds=2, epsilon="[3e-3, 1e-3]")
    alone = _run(tmp_path / "b", capsys, Delta="[0.05]", seeds=2, epsilon="[1e-3]")
    for name in ("f_CF", "stop_rate", "phi_mean", "switch_omega", "loop_area_f_CF"):
        a = both[name].sel(epsilon=1e-3, Delta=0.05, seed=1).values
        b = alone[name].sel(epsilon=1e-3, Delta=0.05, seed=1).values
        assert a.tobytes() == b.tobytes(), name


def _synthetic_two_state(k_in, k_out, step, n, rs):
    """n independent two-state chains (0: stick-slip, 1: continuous flow) from 0, with rates constant over each
    step, sampled exactly: a chain's next jump time is exponential, redrawn as the rates change."""
    state = np.zeros(n, bool)
    occupation = np.zeros((n, len(k_in)))
    for j, (a, b) in enumerate(zip(k_in, k_out)):
        left = np.full(n, step)
        while True:
            rate = np.where(state, b, a)
            wait = np.where(rate > 0, rs.exponential(1.0, n) / np.where(rate > 0, rate, 1.0), np.inf)
            jump = wait < left
            occupation[:, j] += np.where(state, np.minimum(wait, left), 0.0)
            left = np.where(jump, left - wait, 0.0)
            state = np.where(jump, ~state, state)
            if not jump.any():
                break
    return occupation / step


def test_the_master_equation_is_the_occupation_of_a_two_state_process_with_those_rates():
    """Rates that sweep through each other (capture rising, escape falling, as along an up ramp): the master
    equation's mean occupation over each step equals that of 20000 exactly sampled chains within 4 standard
    errors, step by step, and its end value relaxes to k_in / (k_in + k_out) where the rates stay put."""
    rs = np.random.default_rng(3)
    steps = 30
    k_in = 0.2 * np.exp(np.linspace(-4.0, 1.0, steps))
    k_out = 0.1 * np.exp(np.linspace(1.0, -4.0, steps))
    end, mean = theory.two_state_ramp(k_in, k_out, 2.0)
    sample = _synthetic_two_state(k_in, k_out, 2.0, 20000, rs)
    z = (sample.mean(axis=0) - mean) / (sample.std(axis=0, ddof=1) / np.sqrt(len(sample)) + 1e-12)
    assert np.max(np.abs(z)) < 4.0, z
    end, _ = theory.two_state_ramp(np.full(200, 0.3), np.full(200, 0.1), 1.0)
    assert end[-1] == pytest.approx(0.75, abs=1e-12)


def test_the_two_state_rates_give_the_renewal_models_stationary_f_CF():
    p, h, tau, short, rest = np.array([0.3, 0.9, 0.99]), np.array([1e-2, 3e-3, 1e-4]), 50.0, 4.0, 6.0
    k_in, k_out = theory.two_state_rates(p, h, tau, short, rest)
    np.testing.assert_allclose(k_in / (k_in + k_out), theory.renewal_f_CF(p, h, tau, short, rest), rtol=1e-13)
    k_in, k_out = theory.two_state_rates(np.array([1.0, 0.5]), np.array([0.1, 0.0]), tau, short, rest)
    assert k_in[0] == 0.0 and k_out[1] == 0.0   # every phase short: no capture; no escape: CF never ends


def test_the_prediction_propagates_the_rates_errors_and_is_exact_for_constant_rates():
    """A synthetic phase dataset whose rates do not depend on omega: every window's predicted f_CF relaxes from 0
    towards the renewal model's f_CF at the rate k_in + k_out, exactly as the closed form says, and the
    propagated error grows with the rates' errors."""
    omegas = np.array([0.05, 0.2, 0.45])
    def phase(h_se, n):
        n = np.full((3, 1, 2, 1), n)
        coords = {"omega": omegas, "Delta": [0.05], "seed": [0, 1], "cf_duration": [50.0]}
        dims = ("omega", "Delta", "seed")
        return xr.Dataset({
            "n_decided": (("omega", "Delta", "seed", "cf_duration"), n),
            "n_short": (("omega", "Delta", "seed", "cf_duration"), n // 2),
            "rest_time": (dims, np.full((3, 1, 2), 6.0 * 250)), "n_stops": (dims, np.full((3, 1, 2), 250)),
            "short_flow_time": (("omega", "Delta", "seed", "cf_duration"), 4.0 * (n // 2)),   # 4 per short phase
            "p_short_pooled": (("omega", "Delta", "cf_duration"), np.full((3, 1, 1), 0.5)),
            "cf_hazard_rate_pooled": (("omega", "Delta", "cf_duration"), np.full((3, 1, 1), 0.01)),
            "cf_hazard_rate_se_pooled": (("omega", "Delta", "cf_duration"), np.full((3, 1, 1), h_se)),
        }, coords=coords)

    hy = xr.Dataset({"loop_area_f_CF": (("epsilon", "Delta", "seed"), np.zeros((1, 2, 1)))},
                    coords={"epsilon": [1e-3], "Delta": [0.0, 0.05], "seed": [0], "direction": ["up", "down"],
                            "window": np.arange(4), "omega": ("window", 0.1 + 0.1 * np.arange(4) + 0.05)},
                    attrs={"cf_duration": 50.0, "omega_low": 0.1, "omega_high": 0.5})
    exact, noisy = analysis.ramp_prediction(hy, phase(0.0, 10 ** 10)), analysis.ramp_prediction(hy, phase(0.004, 500))
    k_in, k_out = theory.two_state_rates(0.5, 0.01, 50.0, 4.0, 6.0)
    k, f = k_in + k_out, k_in / (k_in + k_out)
    T = 0.1 / 1e-3   # each window's time
    up_end = f * (1 - np.exp(-k * T * np.arange(1, 5)))
    up_mean = f + (np.concatenate([[0.0], up_end[:-1]]) - f) * (1 - np.exp(-k * T)) / (k * T)
    np.testing.assert_allclose(exact.f_CF_predicted.sel(direction="up", Delta=0.05, epsilon=1e-3), up_mean,
                               rtol=1e-9)
    # p_short from 1e10 phases and h without error: the spread is p's 5e-6; with h at 40 % and p from 1000 phases,
    # the error is that of the rates
    assert float(exact.loop_area_f_CF_predicted_se.max()) < 1e-5
    assert float(noisy.loop_area_f_CF_predicted_se.max()) > 100 * float(exact.loop_area_f_CF_predicted_se.max())
    # The renewal picture along the same ramp: once the first phases are forgotten, every window holds the renewal
    # model's stationary f_CF, within 4 of its Monte Carlo standard errors.
    renewal = analysis.renewal_ramp(hy, phase(0.0, 10 ** 10), realisations=2000)
    late = renewal.sel(Delta=0.05, epsilon=1e-3).isel(window=slice(2, None))
    z = (late.f_CF_renewal - f) / late.f_CF_renewal_se
    assert float(np.abs(z).max()) < 4.0, z.values


def test_at_delta_0_05_and_the_staircases_rate_the_loop_is_zero_within_its_error(tmp_path, capsys):
    """The slow limit (issue 22, item 2): at Delta 0.05 and the staircase's rate 2.5e-5 (0.005 per 200 time units),
    over the intermittent band 0.15-0.40, the loop areas of f_CF and of the stop rate are zero within 3 standard
    errors over 16 seeds, while f_CF itself crosses from below 0.1 to above 0.9 on both branches."""
    ds = _run(tmp_path, capsys, Delta="[0.05]", seeds=16, epsilon="[2.5e-5]", omega_low=0.15, omega_high=0.4)
    area = ds.loop_area_f_CF.sel(Delta=0.05, epsilon=2.5e-5)
    rate = ds.loop_area_stop_rate.sel(Delta=0.05, epsilon=2.5e-5)
    for a in (area, rate):
        assert abs(float(a.mean())) < 3 * float(a.std(ddof=1)) / 4.0, a.values
    f = ds.f_CF.sel(Delta=0.05, epsilon=2.5e-5).mean("seed")
    assert float(f.isel(window=0).max()) < 0.1 and float(f.isel(window=-1).min()) > 0.9


@pytest.mark.parametrize("epsilon, says", [("[5.0]", "under 10 steps"), ("[-1e-3]", "> 0")])
def test_a_ramp_too_fast_for_its_windows_or_backwards_is_refused_in_one_line(tmp_path, capsys, epsilon, says):
    spec = write_spec(tmp_path, SPEC.format(Delta="[0.0]", seeds=1, epsilon=epsilon, **RANGE))
    assert main(["run", str(spec), "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "hysteresis.epsilon" in err and says in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not list(tmp_path.glob("r/*.nc"))


@pytest.mark.parametrize("edit, key, says", [
    (("omega_high = 0.3", "omega_high = 0.1"), "hysteresis.omega_high", "must be > omega_low"),
    (("windows = 10", "windows = 1"), "hysteresis.windows", ">= 2"),
    (("windows = 10", "windows = 10\n[integrator]\ndt = 2.0"), "integrator.dt", "cannot be stable"),
    (("windows = 10", "windows = 10\nwindow = 3"), "hysteresis.window", ""),
])
def test_an_impossible_ramp_is_refused_before_anything_runs(tmp_path, capsys, edit, key, says):
    text = SPEC.format(Delta="[0.0]", seeds=1, epsilon="[1e-5]", **RANGE).replace(*edit)
    spec = write_spec(tmp_path, text)
    assert main(["run", str(spec), "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert key in err and says in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
