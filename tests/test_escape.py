"""Adaptive multilevel splitting (splitting.py) and the escape study (issue 21), checked three ways:

- the estimator on a process with a known answer: a 1-D Ornstein-Uhlenbeck process's chance of reaching b
  before a, exact by quadrature, with fine and with coarse (tie-heavy) scores;
- the model's escape rate and capture probability against brute force, the phase study's counts on the
  same model at a barrier where both resolve;
- two scores giving the same rate at a barrier brute force cannot reach.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
import xarray as xr
from numba import njit
from scipy.integrate import quad

from pipeline import rng
from pipeline import splitting as SP
from pipeline.cli import main
from pipeline.studies._paths import lane_words

from .helpers import write_spec


class OU(NamedTuple):
    dt: float
    sigma: float
    a: float
    b: float
    n_levels: int


@njit
def ou_advance(rows, x, y, t, level, outcome, rec, rec_level, words, pb):
    """dx = -x dt + sigma dW by Euler-Maruyama; A: x < a, B: x >= b; score x on n_levels levels over [a, b)."""
    steps = 0
    L = pb.n_levels
    for i in rows:
        while True:
            x[i] = x[i] - x[i] * pb.dt + pb.sigma * math.sqrt(pb.dt) * rng.normal(words, 0, i)
            t[i] += pb.dt
            steps += 1
            if x[i] < pb.a:
                outcome[i] = SP.Outcome.IN_A
                break
            new = L if x[i] >= pb.b else min(L - 1, int((x[i] - pb.a) / (pb.b - pb.a) * L))
            for m in range(level[i] + 1, new + 1):
                rec[i, m, 0], rec[i, m, 2] = x[i], t[i]
                rec_level[i, m] = new
            level[i] = max(level[i], new)
            if new >= L:
                outcome[i] = SP.Outcome.IN_B
                break
    return steps


def _ou_estimates(n_levels, runs=30, n=100, k=10):
    pb = OU(1e-3, 0.5, 0.0, 1.5, n_levels)
    out = []
    for run in range(runs):
        starts = np.zeros((n, 3))
        starts[:, 0] = 0.1
        streams = (lambda q, rows, run=run: lane_words([(99, (n_levels, run, q, int(r))) for r in rows]))
        out.append(SP.ams(pb, starts, n, k, streams, np.random.default_rng([n_levels, run]), dynamics=ou_advance))
    return out


def _ou_exact(sigma=0.5, a=0.0, b=1.5, x0=0.1):
    f = lambda x: math.exp(x * x / sigma ** 2)   # the scale function's density of dx = -x dt + sigma dW
    return quad(f, a, x0)[0] / quad(f, a, b)[0]


@pytest.mark.parametrize("n_levels", [60, 4])
def test_ams_is_unbiased_on_an_ou_first_passage_with_fine_or_tied_scores(n_levels):
    """P(reach 1.5 before 0 from 0.1) = 1.4e-4: the mean of 30 runs of 100 replicas is within 3 standard errors
    of the exact value, with 60 levels and with 4 (where ties kill many more than k per iteration)."""
    results = _ou_estimates(n_levels)
    p = np.array([r.p for r in results])
    exact = _ou_exact()
    se = p.std(ddof=1) / math.sqrt(len(p))
    assert abs(p.mean() - exact) < 3 * se, (p.mean(), exact, se)
    assert se < (0.1 if n_levels > 10 else 0.3) * exact   # resolved (coarse scores cost variance, not bias)
    if n_levels == 4:
        assert any(r.killed > 10 * r.iterations for r in results)   # ties did happen


def test_ams_gives_zero_on_extinction_and_refuses_too_few_replicas():
    pb = OU(1e-3, 0.5, 0.0, 1.5, 1)    # one level below B: every replica that fails ties at level 0
    starts = np.zeros((10, 3))
    starts[:, 0] = 0.1
    streams = lambda q, rows: lane_words([(3, (q, int(r))) for r in rows])
    r = SP.ams(pb, starts, 10, 1, streams, np.random.default_rng(0), dynamics=ou_advance)
    assert (r.extinct and r.p == 0.0) or (not r.extinct and r.p > 0)
    with pytest.raises(ValueError, match="n >= 2"):
        SP.ams(pb, starts[:1], 1, 1, streams, np.random.default_rng(0), dynamics=ou_advance)


MODEL = """
[model]
phi_s = 0.87
phi_d = 0.77
delta = 0.1
"""


def _run(tmp_path, name, text):
    out = tmp_path / f"{name}.nc"
    assert main(["--results", str(tmp_path / "results"), "run", str(write_spec(tmp_path, text, f"{name}.toml")),
                 "--out", str(out), "--no-cache"]) == 0
    with xr.open_dataset(out) as ds:
        return ds.load()


@pytest.fixture(scope="module")
def brute_and_ams(tmp_path_factory):
    """At omega 0.40, Delta 0.05 (E_b/T = 5.1): the phase study's escapes and short phases by brute force
    (32 paths of 4000), and the escape study (8 runs of 100 replicas)."""
    tmp = tmp_path_factory.mktemp("escape")
    brute = _run(tmp, "brute", 'name = "brute"\nstudy = "phase"\n' + MODEL + """
[sweep]
omega = [0.40]
Delta = [0.05]
seeds = 32
base_seed = 11
[integrator]
t_end = 4200
transient = 200
[phases]
cf_duration = [50]
criterion = [25]
""")
    ams = _run(tmp, "ams", 'name = "ams"\nstudy = "escape"\n' + MODEL + """
[sweep]
omega = [0.40]
Delta = [0.05]
seeds = 1
base_seed = 12
[escape]
replicas = 100
killed = 10
runs = 8
flux_lanes = 16
""")
    return brute, ams


def test_the_escape_rate_is_the_brute_force_hazard(brute_and_ams):
    brute, ams = brute_and_ams
    b = brute.sel(cf_duration=50).squeeze()
    h, n = float(b.cf_hazard_rate_pooled), float(b.n_escapes.sum("seed"))
    a = ams.squeeze()
    assert n > 80                                   # brute force resolves it: about 10 %
    combined = math.hypot(h / math.sqrt(n), float(a.escape_rate_se))
    assert abs(float(a.escape_rate) - h) < 2 * combined, (float(a.escape_rate), h, combined)


def test_the_capture_probability_is_one_minus_the_brute_force_p_short(brute_and_ams):
    brute, ams = brute_and_ams
    b = brute.sel(cf_duration=50).sum("seed").squeeze()
    n = float(b.n_decided)
    q = 1 - float(b.n_short) / n
    a = ams.squeeze()
    combined = math.hypot(math.sqrt(q * (1 - q) / n), float(a.capture_probability_se))
    assert abs(float(a.capture_probability) - q) < 2.5 * combined, (float(a.capture_probability), q, combined)


def test_a_cells_runs_are_its_estimates_and_their_cost_is_counted(brute_and_ams):
    _, ams = brute_and_ams
    a = ams.squeeze()
    runs = a.escape_rate_run.values
    assert float(a.escape_rate) == pytest.approx(runs.mean(), rel=1e-12)
    assert float(a.escape_rate_se) == pytest.approx(runs.std(ddof=1) / math.sqrt(runs.size), rel=1e-12)
    assert float(a.escape_steps) > 16 * 220 / 1e-3 * 8        # the flux lanes at least
    assert float(a.brute_force_steps) > 0 and float(a.escape_iterations) > 5


def test_two_scores_give_the_same_rate_beyond_brute_force(tmp_path):
    """At E_b/T = 9.8 (omega 0.5): the linearised energy and the energy with the nonlinear restoring force,
    within 2.5 combined standard errors."""
    spec = 'study = "escape"\n' + MODEL + """
[sweep]
omega = [0.50]
Delta = [0.05]
seeds = 1
base_seed = 13
[escape]
replicas = 100
killed = 10
runs = 12
flux_lanes = 16
capture = false
"""
    energy = _run(tmp_path, "energy", 'name = "energy"\n' + spec).squeeze()
    velocity = _run(tmp_path, "nonlinear", 'name = "nonlinear"\n' + spec + 'score = "nonlinear_energy"\n').squeeze()
    assert float(energy.escape_barrier) > 9
    combined = math.hypot(float(energy.escape_rate_se), float(velocity.escape_rate_se))
    assert abs(float(energy.escape_rate) - float(velocity.escape_rate)) < 2.5 * combined
    assert combined < 0.35 * float(energy.escape_rate)


def test_the_spec_names_the_scores_the_kernel_has():
    from pipeline.studies.escape import SCORES

    assert list(SCORES) == list(SP.SCORES)


@pytest.mark.parametrize("line, key, message", [
    ("replicas = 1", "escape.replicas", "must be >= 2"),
    ("runs = 1", "escape.runs", "must be >= 2"),
    ("killed = 100", "escape.killed", "must be < replicas (100)"),
    ("exit_level = 6.0", "escape.exit_level", "A and B would overlap"),
    ('score = "distance"', "escape.score", "must be one of energy, velocity, nonlinear_energy"),
])
def test_a_bad_escape_spec_is_refused_in_one_line(line, key, message, tmp_path, capsys):
    text = 'name = "bad"\nstudy = "escape"\n' + MODEL + f"""
[sweep]
omega = [0.40]
Delta = [0.05]
seeds = 1
base_seed = 1
[escape]
replicas = 100
{line}
"""
    if line.startswith("replicas"):
        text = text.replace("replicas = 100\n", "")
    spec = write_spec(tmp_path, text, "bad.toml")
    assert main(["--results", str(tmp_path / "results"), "run", str(spec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and message in err[0] and "bad.toml" in err[0], err


def test_the_action_of_the_linearised_flow_is_its_barrier_and_the_models_is_close_to_it():
    """The shooting on the unstable manifold gives gamma omega^2 for the linearised drift (its quasi-potential
    gamma (u^2 + k y^2) at the wall's nearest point, u = -omega); the model's S_esc converges under a finer
    step and scan, and lies within 1 % above it: the friction's odd part averages out over a cycle."""
    from pipeline import theory

    from .helpers import PAPER

    omega = 0.4
    gamma, _ = PAPER.linearised(omega)
    assert theory.escape_action(PAPER, omega, linear=True) == pytest.approx(gamma * omega ** 2, rel=3e-4)
    coarse, fine = theory.escape_action(PAPER, omega), theory.escape_action(PAPER, omega, n_theta=480, h=0.01)
    assert coarse == pytest.approx(fine, rel=2e-4)
    assert 1.0 < fine / (gamma * omega ** 2) < 1.01


def test_a_cell_is_bit_reproducible_on_any_number_of_workers(tmp_path):
    """Every clone draws from a stream keyed by its cell, run, iteration and replica: one worker or two, the
    same numbers to the bit."""
    text = 'name = "tiny"\nstudy = "escape"\n' + MODEL + """
[sweep]
omega = [0.40, 0.45]
Delta = [0.05]
seeds = 1
base_seed = 7
[escape]
replicas = 30
killed = 5
runs = 2
flux_lanes = 4
flux_time = 50
cf_duration = 20
"""
    spec = write_spec(tmp_path, text, "tiny.toml")
    out = {}
    for workers in (1, 2):
        path = tmp_path / f"w{workers}.nc"
        assert main(["--results", str(tmp_path / "results"), "run", str(spec), "--out", str(path), "--workers",
                     str(workers), "--no-cache", "--force"]) == 0
        with xr.open_dataset(path) as ds:
            out[workers] = ds.load()
    for name in out[1].data_vars:
        np.testing.assert_array_equal(out[1][name].values, out[2][name].values, err_msg=name)


def test_the_basin_edge_meets_the_wall_at_phi_s_exactly_at_omega_T():
    """The grazing orbit, followed backward from (0, phi_d), returns to the wall at phi_g; an avalanche from
    rest is captured when phi_s <= phi_g. The deterministic study's omega_T = 0.2271484 (forward RK4
    avalanches, docs/results.md) must be where phi_g = phi_s: an independent route to the same number."""
    from pipeline import theory

    from .helpers import PAPER

    _, _, phi_g = theory.basin_edge(PAPER, 0.2271484)
    assert abs(phi_g - PAPER.phi_s) < 2e-7     # omega_T's last digit moves phi_g by 1.4e-8
    assert theory.basin_edge(PAPER, 0.20)[2] < PAPER.phi_s < theory.basin_edge(PAPER, 0.25)[2]


def test_the_capture_action_vanishes_at_omega_T_and_converges():
    """S_cap is 0 from omega_T on and grows below it; a finer step and scan change it by under 1e-3."""
    from pipeline import theory

    from .helpers import PAPER

    assert theory.capture_action(PAPER, 0.2272) == 0.0 and theory.capture_action(PAPER, 0.3) == 0.0
    s = [theory.capture_action(PAPER, w) for w in (0.225, 0.22, 0.2, 0.15)]
    assert 0.0 < s[0] < s[1] < s[2] < s[3]
    assert theory.capture_action(PAPER, 0.2, h=0.0025, n=400) == pytest.approx(s[2], rel=1e-3)


def test_omega_star_is_converged_in_the_shootings_steps_to_1e_4():
    """omega*'s error from the shootings' own steps (docs/results.md quotes it). S_cap converges at first order
    in the step h (the basin's entry is taken at the step after it: each halving moves it half as far), S_esc
    at second order in the start ellipse's size eps. Extrapolated (Richardson) at omega 0.121, the gap S_cap -
    S_esc moves by about 1e-6, so omega* by under 1e-4 (gap / its slope, 0.017)."""
    from pipeline import theory

    from .helpers import PAPER

    w = 0.121
    cap = [theory.capture_action(PAPER, w, h=h) for h in (0.005, 0.0025, 0.00125)]
    assert 1.7 < (cap[0] - cap[1]) / (cap[1] - cap[2]) < 2.3            # first order
    esc = [theory.escape_action(PAPER, w, eps=e, h=0.01) for e in (1e-3, 5e-4, 2.5e-4)]
    assert 3.0 < (esc[1] - esc[0]) / (esc[2] - esc[1]) < 5.0            # second order
    cap_limit, esc_limit = 2 * cap[2] - cap[1], esc[2] + (esc[2] - esc[1]) / 3
    bias = (cap[0] - theory.escape_action(PAPER, w)) - (cap_limit - esc_limit)   # the default steps' gap, too high
    shift = -bias / 0.017
    assert 1e-5 < abs(shift) < 1e-4, shift   # measurable, and within the 1e-4 quoted


def test_the_capture_action_is_the_minimum_a_direct_optimisation_finds():
    """An independent route to S_cap: minimise (1/2) int u^2 dt over a piecewise-constant noise u(t) on
    30 intervals of [0, T] (scipy's SLSQP), with v >= 0 at every RK4 substep (a path that reaches the wall
    stops) and the end inside the basin. Any such path bounds S_cap from above, and the best over T lies
    within 3 % of the shooting's value (the control's 30 pieces are the gap)."""
    from scipy.optimize import minimize

    from pipeline import theory

    from .helpers import PAPER as p

    omega, n, sub = 0.2, 30, 10
    theta, r, _ = theory._edge_polar(p, omega)   # the basin's edge about the focus, by angle
    c = float(p.phi_CF(omega))

    def margin(x):   # > 0 inside the basin
        return np.interp(np.arctan2(x[0] - omega, x[1] - c), theta, r, period=2 * np.pi) - \
            np.hypot(x[0] - omega, x[1] - c)

    def path(u, T):
        h, x, vs = T / (n * sub), np.array([0.0, p.phi_s]), []
        for uk in u:
            def F(y, uk=uk):
                return np.array([float(p.drift(y[0], y[1])) + uk, omega - y[0]])
            for _ in range(sub):
                k1 = F(x)
                k2 = F(x + 0.5 * h * k1)
                k3 = F(x + 0.5 * h * k2)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + F(x + h * k3))
                vs.append(x[0])
        return x, np.array(vs)

    direct = []
    for T in (5.0, 6.0):
        res = minimize(lambda u: 0.5 * np.sum(u * u) * T / n, np.full(n, 0.01), method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda u: 1e3 * margin(path(u, T)[0])},
                                    {"type": "ineq", "fun": lambda u: 1e3 * path(u, T)[1]}],
                       options={"maxiter": 200, "ftol": 1e-12})
        end, vs = path(res.x, T)
        assert res.success and margin(end) > -1e-9 and vs.min() > -1e-9
        direct.append(res.fun)
    shooting = theory.capture_action(p, omega)
    assert shooting * (1 - 1e-3) < min(direct) < shooting * 1.03


def _rk4_numpy(F, x, h, inputs):
    k1 = F(*x[:inputs])
    k2 = F(*[a + 0.5 * h * b for a, b in zip(x[:inputs], k1)])
    k3 = F(*[a + 0.5 * h * b for a, b in zip(x[:inputs], k2)])
    k4 = F(*[a + h * b for a, b in zip(x[:inputs], k3)])
    return [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def test_the_numba_shootings_are_the_numpy_expressions_bit_for_bit():
    """shooting.py writes theory's numpy shootings out as loops, in the same order of operations: the same
    actions, bit for bit, on families that hit, miss and are cut off by the family's best (a coarse step)."""
    from pipeline import shooting, theory
    from pipeline.model import Params

    p, omega, h, steps = Params(0.87, 0.77, 0.1), 0.45, 0.1, 4500   # t_max = 40 / gamma
    gamma, k = p.linearised(omega)
    phi_CF, eps = float(p.phi_CF(omega)), 1e-3

    def escape_rhs(v, phi, pv, pphi):
        s, c = np.sin(phi), np.cos(phi)
        f = s - c * (p.tan_phi_d + p.dOm * v * v)
        f_v, f_phi = -2.0 * p.dOm * v * c, c + s * (p.tan_phi_d + p.dOm * v * v)
        dv, dphi = f + pv, omega - v
        return dv, dphi, -(f_v * pv - pphi), -f_phi * pv, pv * dv + pphi * dphi

    theta = np.linspace(0.0, 2 * math.pi, 60, endpoint=False)
    u0, y0 = eps * np.cos(theta) / math.sqrt(gamma), eps * np.sin(theta) / math.sqrt(gamma * k)
    state = [omega + u0, phi_CF + y0, 2 * gamma * u0, 2 * gamma * k * y0, np.full(theta.shape, eps * eps)]
    best, alive = np.full(theta.shape, np.inf), np.ones(theta.shape, bool)
    with np.errstate(all="ignore"):
        for _ in range(steps):
            new = _rk4_numpy(escape_rhs, state, h, 4)
            hit = alive & (new[0] <= 0.0)
            w = state[0][hit] / (state[0][hit] - new[0][hit])
            best[hit] = state[4][hit] + w * (new[4][hit] - state[4][hit])
            alive &= ~hit
            state = new
            alive &= np.isfinite(state[0]) & (state[4] < 4.0 * np.nanmin(np.append(best, gamma * omega * omega)))
            if not alive.any():
                break
    got = shooting.escape_shots(theta, omega, gamma, k, phi_CF, p.tan_phi_d, p.dOm, False, eps, h, steps)
    assert np.isfinite(best).all() and np.ptp(best) > 0.1 * best.min()   # every angle escapes, at its own cost
    np.testing.assert_array_equal(got, best)

    omega, h = 0.14, 0.05   # below omega_T: an avalanche stops unless noise carries it into the basin
    phi_CF = float(p.phi_CF(omega))
    theta_edge, r_edge, _ = theory._edge_polar(p, omega)
    f0 = float(p.drift(0.0, p.phi_s))

    def capture_rhs(v, phi, pv, pphi):
        s, c = np.sin(phi), np.cos(phi)
        f = s - c * (p.tan_phi_d + p.dOm * v * v)
        f_v, f_phi = -2.0 * p.dOm * v * c, c + s * (p.tan_phi_d + p.dOm * v * v)
        return f + pv, omega - v, -(f_v * pv - pphi), -f_phi * pv, 0.5 * pv * pv

    pv0 = np.concatenate([-np.geomspace(0.3, 1e-7, 30), np.geomspace(1e-7, 0.3, 30)])
    state = [np.zeros_like(pv0), np.full_like(pv0, p.phi_s), pv0, -pv0 * (f0 + 0.5 * pv0) / omega, np.zeros_like(pv0)]
    S, alive = np.full(pv0.shape, np.inf), f0 + pv0 > 0.0
    with np.errstate(all="ignore"):   # members that reached the wall overflow, harmlessly
        for _ in range(1200):
            new = _rk4_numpy(capture_rhs, state, h, 4)
            alive &= new[0] > 0.0
            angle = np.arctan2(new[0] - omega, new[1] - phi_CF)
            hit = alive & (np.hypot(new[0] - omega, new[1] - phi_CF)
                           < np.interp(angle, theta_edge, r_edge, period=2 * math.pi))
            S[hit] = new[4][hit]
            alive &= ~hit
            state = new
    xp, fp = theory._periodic(theta_edge, r_edge, 2 * math.pi)
    got = shooting.capture_shots(pv0, omega, p.phi_s, f0, p.tan_phi_d, p.dOm, phi_CF, xp, fp, h, 1200)
    assert np.isfinite(S).sum() >= 3 and np.isinf(S).sum() >= 3
    np.testing.assert_array_equal(got, S)
