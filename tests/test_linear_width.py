"""The linearised flow (kernels.linearised_extremes, the linear_width study, issue 20 item 4): its stationary
variance is the OU one, it is scale-free in Delta when the trigger band scales along, and a spec is refused
where it cannot mean anything."""
from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from pipeline import kernels as K
from pipeline import theory
from pipeline.cli import main
from pipeline.report import _weighted_fit
from pipeline.studies._paths import lane_words

from .helpers import PAPER, write_spec


def _words(seed):
    return lane_words([(7, (1.0, 0.05, seed))])


def test_the_linearised_flow_is_scale_free_when_the_band_scales_with_Delta():
    """y is linear in the noise, and so is the Schmitt trigger when its band scales: the same stream at twice
    the Delta and twice the band gives exactly twice the extremes, the same count, four times the variance."""
    gamma, k = PAPER.linearised(0.8)
    a = K.linearised_extremes(gamma, k, 0.05, 1e-3, 1000, 200_000, 0.01, _words(0))
    b = K.linearised_extremes(gamma, k, 0.1, 1e-3, 1000, 200_000, 0.02, _words(0))
    assert a.n_max == b.n_max > 20 and a.n_min == b.n_min
    assert b.sum_max == pytest.approx(2 * a.sum_max, rel=1e-12)
    assert b.y_var == pytest.approx(4 * a.y_var, rel=1e-11)
    c = K.linearised_extremes(gamma, k, 0.1, 1e-3, 1000, 200_000, 0.01, _words(0))   # band fixed: not scale-free
    assert c.n_max > b.n_max


def test_its_stationary_variance_is_the_ornstein_uhlenbeck_one():
    """Var(y) = Delta^2 / (2 gamma k) (theory.ou_variances), over 8 paths of 2000 time units, within 4 standard
    errors of the mean over paths."""
    gamma, k = PAPER.linearised(1.0)
    var = [K.linearised_extremes(gamma, k, 0.05, 1e-3, 50_000, 2_000_000, 0.01, _words(s)).y_var for s in range(8)]
    expected = theory.ou_variances(PAPER, 1.0, 0.05)[0]
    assert abs(np.mean(var) - expected) < 4 * np.std(var, ddof=1) / math.sqrt(len(var)), (np.mean(var), expected)


SPEC = """
name = "lw"
study = "linear_width"
[model]
phi_s = 0.87
phi_d = 0.77
delta = 0.1
[sweep]
omega = [0.8]
Delta = [0.05, 0.1]
seeds = 4
base_seed = 3
[integrator]
t_end = 1200
transient = 200
"""


def test_the_study_gives_the_width_over_its_leading_order_near_one(tmp_path):
    out = tmp_path / "lw.nc"
    assert main(["--results", str(tmp_path / "results"), "run", str(write_spec(tmp_path, SPEC, "lw.toml")),
                 "--out", str(out), "--no-cache"]) == 0
    with xr.open_dataset(out) as ds:
        ratio = (ds.width / ds.width_theory).mean("seed")
        gamma, k = PAPER.linearised(0.8)
        assert np.all(np.abs(ratio - 1) < 0.08 + 1 / (math.sqrt(k) / gamma)), ratio.values   # 1/Q, and 4 short seeds
        assert float((ds.sigma_theory.sel(Delta=0.1) / ds.sigma_theory.sel(Delta=0.05)).squeeze()) == pytest.approx(2)


def test_a_linear_width_spec_without_noise_is_refused(tmp_path, capsys):
    spec = write_spec(tmp_path, SPEC.replace("Delta = [0.05, 0.1]", "Delta = [0.0, 0.1]"), "lw.toml")
    assert main(["--results", str(tmp_path / "results"), "run", str(spec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sweep.Delta" in err[0] and "must be > 0" in err[0], err


def test_the_weighted_fit_recovers_a_known_line_and_its_errors():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    se = np.array([0.1, 0.2, 0.1, 0.3])
    (a, c), (a_se, c_se), chi2 = _weighted_fit(x, 0.5 + 2.0 * x, se, intercept=True)
    assert (a, c) == pytest.approx((0.5, 2.0), abs=1e-12) and chi2 == pytest.approx(0, abs=1e-20)
    (c0,), (c0_se,), _ = _weighted_fit(x, 2.0 * x, se)
    assert c0 == pytest.approx(2.0) and c0_se == pytest.approx(1 / math.sqrt(np.sum(x ** 2 / se ** 2)))
