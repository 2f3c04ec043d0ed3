"""theory.py against independent derivations, and the control variate of phi_mean_cv against the kernel."""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline import theory
from pipeline.model import Params
from pipeline.studies import load
from pipeline.studies import noisy

from .helpers import PAPER, linearised, linearised_variances

ROOT = Path(__file__).parents[1]


def eq4(p, v, phi):
    """Eq. (4) as printed, chi = 1, no noise."""
    return math.cos(phi) * (math.tan(phi) - p.tan_phi_d - p.dOm * v * v)


@pytest.mark.parametrize("omega", [0.3, 0.8, 2.0])
@pytest.mark.parametrize("p", [PAPER, Params(0.6, 0.3, 2.0)])   # Eq. (6) is the fixed point: Omega0sq = 1/cos(phi_d)
def test_phi_shift_is_the_second_order_balance_of_the_drift(p, omega):
    """<f> = 0 to second order, k <y> + f_vv Var(u)/2 + f_phiphi Var(y)/2 = 0, with the second derivatives
    by finite differences of Eq. (4) and the variances from a Lyapunov solution: independent of the
    closed form Delta^2 / (4 omega k)."""
    Delta, h = 0.05, 1e-4
    c = float(p.phi_CF(omega))
    f_vv = (eq4(p, omega + h, c) - 2 * eq4(p, omega, c) + eq4(p, omega - h, c)) / h**2
    f_pp = (eq4(p, omega, c + h) - 2 * eq4(p, omega, c) + eq4(p, omega, c - h)) / h**2
    _, k = linearised(omega, p)
    var_phi, var_v = linearised_variances(omega, Delta, p)
    expected = -(f_vv * var_v + f_pp * var_phi) / (2 * k)
    assert theory.phi_shift(p, omega, Delta) == pytest.approx(expected, rel=1e-5)


def test_control_variate_is_the_schemes_own_identity():
    """Without noise and without linearisation error (a linear drift), the window's mean of y equals
    control_variate exactly: one semi-implicit step with f = -gamma u + k y, then the identity."""
    gamma, k, dt, omega, c = 0.3, 1.2, 1e-2, 0.5, 0.7
    v, phi = omega + 0.01, c - 0.02
    v0, phi0, ys, noise_sum = v, phi, [], 0.0
    rng = np.random.default_rng(1)
    for _ in range(1000):
        xi = 0.05 * math.sqrt(dt) * rng.standard_normal()
        ys.append(phi - c)
        v = v + (-gamma * (v - omega) + k * (phi - c)) * dt + xi
        noise_sum += xi
        phi = phi + (omega - v) * dt
    z = theory.control_variate(gamma, k, 1000 * dt, v - v0, phi - phi0, noise_sum, dt)
    assert z == pytest.approx(np.mean(ys), rel=1e-9, abs=1e-15)


@pytest.fixture(scope="module")
def flow_cells():
    """16 canonical Fig. 3 cells in continuous flow (omega = 0.8) and 4 in stick-slip, on the lanes."""
    spec = load(ROOT / "experiments" / "fig3.toml")
    integ = replace(spec.integrator, t_end=1200.0, transient=200.0)
    fields = (PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq)
    cells = [(fields, w, 0.05, s, 7, None) for w, n in ((0.8, 16), (0.1, 4)) for s in range(n)]
    return noisy.noisy_cells([noisy.NoisyCell(*c) for c in cells], integ, spec.observables)


def test_phi_mean_cv_measures_the_predicted_shift(flow_cells):
    """In continuous flow the control variate cuts the seed-to-seed scatter of <phi> at least fivefold,
    keeps its mean (within 3 s.e. of the plain average) and finds Delta^2/(4 omega k) within 3 s.e.
    plus 2 % (the O(Delta^4) terms); its per-path error agrees with the scatter over seeds."""
    flow = flow_cells[:16]
    c = float(PAPER.phi_CF(0.8))
    plain = np.array([r["phi_mean"] for r in flow]) - c
    cv = np.array([r["phi_mean_cv"] for r in flow]) - c
    se_plain, se_cv = plain.std(ddof=1) / 4, cv.std(ddof=1) / 4
    assert se_cv < se_plain / 5, (se_cv, se_plain)
    assert abs(cv.mean() - plain.mean()) < 3 * se_plain
    predicted = theory.phi_shift(PAPER, 0.8, 0.05)
    assert abs(cv.mean() - predicted) < 3 * se_cv + 0.02 * predicted, (cv.mean(), se_cv, predicted)
    per_path = np.mean([r["phi_mean_cv_se"] for r in flow])
    assert 0.5 < per_path / cv.std(ddof=1) < 2.0


def test_phi_mean_cv_is_nan_where_the_path_stops(flow_cells):
    stick = flow_cells[16:]
    assert all(r["n_avalanches"] > 0 for r in stick)
    assert all(math.isnan(r["phi_mean_cv"]) and math.isnan(r["phi_mean_cv_se"]) for r in stick)
    assert all(math.isfinite(r["phi_mean"]) for r in stick)


@pytest.fixture(scope="module")
def width_cells():
    """16 canonical cells in continuous flow at omega = 0.6 and at 1.0, 1000 time units measured."""
    spec = load(ROOT / "experiments" / "fig3.toml")
    integ = replace(spec.integrator, t_end=1200.0, transient=200.0)
    fields = (PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq)
    cells = [(fields, w, 0.05, s, 9, None) for w in (0.6, 1.0) for s in range(16)]
    return noisy.noisy_cells([noisy.NoisyCell(*c) for c in cells], integ, spec.observables)


def test_the_extremes_width_shrinks_as_one_over_sqrt_gamma_k(width_cells):
    """<phi_max> - <phi_min> from omega = 0.6 to 1.0: the measured ratio is the predicted
    sqrt(gamma k) ratio within 3 standard errors (the finite-bandwidth correction, which cancels to
    about 0.6 % in the ratio, is below one); a constant width, the paper's reading, is excluded."""
    widths = []
    for cells in (width_cells[:16], width_cells[16:]):
        w = np.array([r["phi_max_mean"] - r["phi_min_mean"] for r in cells])
        assert all(r["n_avalanches"] == 0 for r in cells)
        widths.append((w.mean(), w.std(ddof=1) / 4))
    (w1, s1), (w2, s2) = widths
    ratio, se = w2 / w1, (w2 / w1) * math.hypot(s1 / w1, s2 / w2)
    predicted = theory.extremes_width(PAPER, 1.0, 0.05) / theory.extremes_width(PAPER, 0.6, 0.05)
    assert abs(ratio - predicted) < 3 * se, (ratio, predicted, se)
    assert abs(ratio - 1.0) > 6 * se
    for (w, s), omega in zip(widths, (0.6, 1.0)):   # and the level itself, leading order: within 3 s.e. + O(1/Q)
        gamma, k = PAPER.linearised(omega)
        assert abs(w / theory.extremes_width(PAPER, omega, 0.05) - 1) < 3 * s / w + gamma / math.sqrt(k)


def test_the_avalanche_minimum_sinks_by_c_delta_squared():
    """Stick-slip at omega = 0.05: <phi_min> sinks below its Delta = 0 value by c_min Delta^2 and <phi_max>
    rises by the much smaller c_max Delta^2 (theory.avalanche_extremes_offset), each within 3 standard
    errors over 8 seeds of 1000 time units at Delta = 0.05."""
    spec = load(ROOT / "experiments" / "fig3.toml")
    integ = replace(spec.integrator, t_end=1200.0, transient=200.0)
    fields = (PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq)
    cells = [(fields, 0.05, 0.0, 0, 3, None)] + [(fields, 0.05, 0.05, s, 3, None) for s in range(8)]
    base, *noisy_ = noisy.noisy_cells([noisy.NoisyCell(*c) for c in cells], integ, spec.observables)
    c_max, c_min = theory.avalanche_extremes_offset(PAPER, 0.05)
    assert c_min < -3 * abs(c_max)   # the asymmetry: the minimum comes after the noise has built up
    for name, c in (("phi_min_mean", c_min), ("phi_max_mean", c_max)):
        offsets = (np.array([r[name] for r in noisy_]) - base[name]) / 0.05**2
        se = offsets.std(ddof=1) / math.sqrt(len(offsets))
        assert abs(offsets.mean() - c) < 3 * se, (name, offsets.mean(), se, c)


def test_no_shift_figure_for_a_dataset_where_every_path_stops():
    """A stick-slip dataset has no phi_mean_cv anywhere: the figure stage draws nothing rather than
    theory curves with no measurement beside them."""
    import xarray as xr

    from pipeline import figures

    nan = np.full((2, 1, 3), np.nan)
    ds = xr.Dataset({"phi_mean_cv": (("omega", "Delta", "seed"), nan)}, coords={"omega": [0.05, 0.1], "Delta": [0.05]})
    draw = figures.registered()["phi_shift"][2]
    assert draw({"phi_shift": ds}) is None
