"""The analysis behind the figures and the results, on small synthetic datasets with known answers."""
import math

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis import (avalanching, first_noisy_Delta, hysteresis_width, noisy_Deltas, switch_point,
                               transition_by_criterion)
from pipeline.observables import crossing, seed_mean


def test_seed_mean_leaves_out_missing_seeds():
    da = xr.DataArray([[1.0, 3.0, np.nan], [2.0, 2.0, 2.0]], dims=("omega", "seed"))
    mean, se = seed_mean(da)
    assert mean.values.tolist() == [2.0, 2.0]
    assert se.values[0] == pytest.approx(math.sqrt(2.0) / math.sqrt(2.0))   # std of (1, 3) over sqrt(2 seeds)
    assert se.values[1] == 0.0
    one = seed_mean(xr.DataArray([[1.0, np.nan]], dims=("omega", "seed")))[1]
    assert np.isnan(one.values[0])   # one seed: no standard error


def streaks(values):
    """A noisy-study-like dataset with longest_streak over (omega, seed)."""
    return xr.Dataset({"longest_streak": (("omega", "seed"), np.array(values, float))},
                      coords={"omega": [0.1, 0.2, 0.3, 0.4], "seed": [0, 1, 2, 3]})


def test_transition_is_the_largest_omega_where_half_the_seeds_avalanche():
    ds = streaks([[300, 300, 300, 300],    # all avalanching at N = 200
                  [250, 10, 300, 5],       # half
                  [300, 10, 5, 5],         # a quarter
                  [0, 0, 0, 400]])         # a quarter again, at a larger omega
    assert avalanching(ds, 200).sum().item() == 4 + 2 + 1 + 1
    assert float(transition_by_criterion(ds, 200)) == 0.2
    assert float(transition_by_criterion(ds, 10)) == 0.3   # (300, 10, 5, 5): exactly half reach 10
    assert float(transition_by_criterion(ds, 11)) == 0.2   # ... but only a quarter reach 11
    assert np.isnan(float(transition_by_criterion(ds, 1000)))


def ramp(up, down):
    n = np.array([up, down], float)[:, :, None]   # (direction, omega, seed=1)
    return xr.Dataset({"n_avalanches": (("direction", "omega", "seed"), n)},
                      coords={"direction": ["up", "down"], "omega": [0.1, 0.2, 0.3, 0.4], "seed": [0]})


def test_switch_point_is_the_largest_step_with_a_stop():
    r = ramp(up=[9, 4, 0, 1], down=[7, 0, 0, 0])   # an isolated stop at 0.4 on the way up counts
    sw = switch_point(r).isel(seed=0)
    assert float(sw.sel(direction="up")) == 0.4 and float(sw.sel(direction="down")) == 0.1
    never = switch_point(ramp(up=[3, 0, 0, 0], down=[0, 0, 0, 0])).isel(seed=0)
    assert np.isnan(float(never.sel(direction="down")))


def test_hysteresis_width_per_seed_and_its_mean():
    n = np.zeros((2, 4, 3))
    n[0, :3, 0], n[1, :2, 0] = 1, 1   # seed 0: up 0.3, down 0.2 -> 0.1
    n[0, :2, 1], n[1, :2, 1] = 1, 1   # seed 1: 0.2, 0.2 -> 0
    n[0, :4, 2], n[1, :1, 2] = 1, 1   # seed 2: 0.4, 0.1 -> 0.3
    r = xr.Dataset({"n_avalanches": (("direction", "omega", "seed"), n)},
                   coords={"direction": ["up", "down"], "omega": [0.1, 0.2, 0.3, 0.4], "seed": [0, 1, 2]})
    mean, se, sw = hysteresis_width(r)
    assert float(mean) == pytest.approx(0.4 / 3)
    assert float(se) == pytest.approx(np.std([0.1, 0.0, 0.3], ddof=1) / math.sqrt(3))
    assert sw.dims == ("direction", "seed")


def test_crossing_interpolates_linearly_or_in_log_x():
    x, y = np.array([1.0, 2.0, 4.0]), np.array([3.0, 1.0, -1.0])
    assert crossing(x, y, 2.0) == pytest.approx(1.5)
    assert crossing(x, y, 0.0, log_x=True) == pytest.approx(math.sqrt(8.0))   # halfway in log between 2 and 4
    assert crossing(x, y, 5.0) is None


def test_the_noisy_deltas_leave_out_the_deterministic_reference():
    ds = xr.Dataset(coords={"Delta": [0.0, 0.05, 0.1]})
    assert noisy_Deltas(ds) == [0.05, 0.1] and first_noisy_Delta(ds) == 0.05
    only_zero = xr.Dataset(coords={"Delta": [0.0]})
    assert noisy_Deltas(only_zero) == [] and first_noisy_Delta(only_zero) == 0.0


def _boundary_inputs(omega, h, q, rel=0.05, runs=16, spread=None):
    """Synthetic escape, capture and deterministic datasets on one (omega, Delta = 0.005) grid: the runs scattered
    by `rel` about h and q (or, where `spread` is True, over decades, as a score far from the committor gives)."""
    rs = np.random.default_rng(1)
    dims = ("omega", "Delta", "seed", "run")
    n = len(omega)

    def runs_about(x):
        r = x[:, None] * (1 + rel * rs.standard_normal((n, runs)))
        if spread is not None:
            r[spread] = x[spread, None] * 10 ** rs.uniform(-3, 1, (int(np.sum(spread)), runs))
        return r[:, None, None, :]

    coords = {"omega": omega, "Delta": [0.005], "seed": [0], "run": np.arange(runs)}
    h_runs, q_runs = runs_about(h), runs_about(q)
    esc = xr.Dataset({"escape_rate_run": (dims, h_runs), "escape_rate": (dims[:3], h_runs.mean(-1)),
                      "escape_rate_se": (dims[:3], h_runs.std(-1, ddof=1) / np.sqrt(runs))}, coords=coords)
    cap = xr.Dataset({"capture_probability_run": (dims, q_runs), "capture_probability": (dims[:3], q_runs.mean(-1)),
                      "capture_probability_se": (dims[:3], q_runs.std(-1, ddof=1) / np.sqrt(runs))}, coords=coords)
    det = xr.Dataset({"T_av": ("omega", np.full(n, 4.0)), "T_rpr": ("omega", np.full(n, 1.5))}, coords={"omega": omega})
    return esc, cap, det


def test_the_splitting_boundary_is_where_the_renewal_f_CF_of_the_rates_is_one_half():
    """Rates log-linear in omega, escape falling and capture rising: the boundary equals the root of the renewal
    model's f_CF - 1/2 (brentq on the same rates) to 1e-4 on a 0.005 grid, its error follows the runs' spread,
    and a crossing next to a cell whose runs spread over decades is refused (NaN)."""
    from scipy.optimize import brentq

    from pipeline import analysis, theory

    omega = np.linspace(0.10, 0.16, 13)
    h_of = lambda w: 1e-4 * np.exp(-80.0 * (w - 0.10))
    q_of = lambda w: 1e-4 * np.exp(60.0 * (w - 0.10))
    esc, cap, det = _boundary_inputs(omega, h_of(omega), q_of(omega), rel=1e-9)
    out = analysis.ams_boundary(esc, cap, det, tau=50.0)
    root = brentq(lambda w: float(theory.renewal_f_CF(1 - q_of(w), h_of(w), 50.0, 4.0, 1.5)) - 0.5, 0.10, 0.16)
    assert abs(float(out.omega_boundary.sel(Delta=0.005)) - root) < 1e-4
    assert float(out.omega_boundary_se.sel(Delta=0.005)) < 1e-6
    noisy = analysis.ams_boundary(*_boundary_inputs(omega, h_of(omega), q_of(omega), rel=0.2), tau=50.0)
    assert 1e-4 < float(noisy.omega_boundary_se.sel(Delta=0.005)) < 1e-2
    near = np.abs(omega - root) < 0.006
    spread = analysis.ams_boundary(*_boundary_inputs(omega, h_of(omega), q_of(omega), rel=0.05, spread=near), tau=50.0)
    assert np.isnan(float(spread.omega_boundary.sel(Delta=0.005)))
    # ... and given beside it, from the spread cells' means and from their medians, for the reader to weigh
    assert np.isfinite(float(spread.omega_boundary_spread.sel(Delta=0.005)))
    assert np.isfinite(float(spread.omega_boundary_median.sel(Delta=0.005)))
    assert np.isnan(float(out.omega_boundary_spread.sel(Delta=0.005)))   # nothing spread: nothing given twice


def test_the_splitting_boundary_holds_where_the_capture_chance_is_below_doubles_resolution_next_to_1():
    """q ~ 1e-40 (Delta 0.002): 1 - q is 1 to the last bit, so renewal_f_CF(1 - q, ...) would see no capture and
    put f_CF at 0 everywhere. From q itself the boundary is where q / h = T_av + T_rpr, to 1e-4."""
    from pipeline import analysis, theory

    omega = np.linspace(0.10, 0.16, 13)
    h_of = lambda w: 1e-40 * np.exp(-80.0 * (w - 0.10))
    q_of = lambda w: 1e-40 * np.exp(60.0 * (w - 0.10))
    assert float(theory.renewal_f_CF(1 - q_of(0.15), h_of(0.15), 50.0, 4.0, 1.5)) == 0.0   # what went wrong
    out = analysis.ams_boundary(*_boundary_inputs(omega, h_of(omega), q_of(omega), rel=1e-9), tau=50.0)
    assert abs(float(out.omega_boundary.sel(Delta=0.005)) - (0.10 + math.log(4.0 + 1.5) / 140.0)) < 1e-4
    q, h = np.array([1e-3, 0.3]), np.array([1e-4, 2e-2])
    f = theory.renewal_f_CF(1 - q, h, 50.0, 4.0, 1.5)
    np.testing.assert_allclose(theory.renewal_logit(q, h, 50.0, 4.0, 1.5), np.log(f / (1 - f)), rtol=1e-9)
