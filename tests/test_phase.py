"""The phase study (issue 12, items 4 and 5): the phase log against the kernel's own bookkeeping, the
estimators on processes of known rates, the renewal model, the escape-rate theory, the dataset."""
import itertools
import math
import textwrap

import numpy as np
import pytest

from pipeline import phases as ph
from pipeline import theory
from pipeline.analysis import avalanching_fraction, largest_avalanching_omega

from .helpers import MODEL, PAPER, TAU_CF, noisy_lanes


def test_counts_of_a_hand_made_log():
    """Window [10, 100], cf_duration 20. Phases: (0, 15) short, begun before the window; (16, 50) long, an
    escape after 14 time units beyond 20; (52, 60) and (61, 62) short; (70, -) open at 100, long, exposed
    for its last 10."""
    log = ph.PhaseLog(np.array([0.0, 16.0, 52.0, 61.0]), np.array([15.0, 50.0, 60.0, 62.0]), 70.0, 100.0)
    c = ph.counts(log, 10.0, 100.0, 20.0)
    assert c == {"n_stops": 4, "n_escapes": 1, "cf_exposure": 14.0 + 10.0, "cf_time": 34.0 + 30.0,
                 "n_short": 2, "n_decided": 4, "short_flow_time": 9.0}
    assert ph.longest_streaks(log, 10.0, 100.0, 20.0, 90.0).tolist() == [2]     # 15 | 50 breaks | 60, 62
    assert ph.longest_streaks(log, 10.0, 100.0, 20.0, 45.0).tolist() == [1, 2]  # windows [10, 55], [55, 100]
    assert ph.longest_streaks(log, 10.0, 100.0, 40.0, 90.0).tolist() == [4]     # with cf_duration 40 all are short
    r = ph.rates(c, 90.0)
    assert r["cf_hazard_rate"] == 1 / 24 and r["p_short"] == 0.5 and r["f_CF"] == 64 / 90


def test_a_phase_open_too_short_to_be_classified_is_left_out():
    log = ph.PhaseLog(np.array([0.0]), np.array([5.0]), 95.0, 100.0)   # open for 5 < cf_duration
    c = ph.counts(log, 0.0, 100.0, 20.0)
    assert (c["n_decided"], c["n_short"], c["cf_exposure"], c["cf_time"]) == (1, 1, 0.0, 0.0)


@pytest.fixture(scope="module")
def logged_paths():
    """Lanes of the production kernel with the phase log: stick-slip, intermittent and continuous flow, the
    statistics reset after a transient of 300 as the phase study does, run in segments to t = 2300."""
    cells = [(0.2, 0.05), (0.3, 0.1), (0.35, 0.07), (0.45, 0.1), (0.12, 0.03)]
    paths = [noisy_lanes(w, D, [0, 1], 1e-3).log_phases(256) for w, D in cells]
    logs = [[[], []] for _ in cells]
    for (omega, _), P, L in zip(cells, paths, logs):
        for t in (300.0, 800.0, 1300.0, 1800.0, 2300.0):
            P.run(omega, t, float(PAPER.phi_CF(omega)))
            for i, part in enumerate(P.take_phases()):
                L[i].append(part)
            if t == 300.0:
                P.reset_statistics()
    return paths, logs


def test_the_log_agrees_with_the_kernels_own_bookkeeping(logged_paths):
    """Stops, the longest run of avalanches and the longest phase, as the kernel counts them (accumulators)
    and as phases.py counts them from the log: two independent codes for the same definitions."""
    paths, logs = logged_paths
    seen_streak = seen_long = False
    for P, L in zip(paths, logs):
        for i in range(len(P)):
            log = np.concatenate(L[i])
            st, acc = P.states[i], P.accs[i]
            path_log = ph.PhaseLog(log[:, 0], log[:, 1], st["flow_start"] if st["flowing"] else np.nan, st["t"])
            c = ph.counts(path_log, 300.0, 2300.0, TAU_CF)
            assert c["n_stops"] == acc["stops"]
            assert ph.longest_streaks(path_log, 300.0, 2300.0, TAU_CF, 2000.0)[0] == acc["streak_max"]
            inside = log[log[:, 1] > 300.0]
            durations = list(inside[:, 1] - inside[:, 0])
            if st["flowing"] and st["t"] - st["flow_start"] > TAU_CF:
                durations.append(st["t"] - st["flow_start"])
            assert max(durations, default=0.0) == pytest.approx(acc["flow_max"], abs=1e-9)
            seen_streak |= acc["streak_max"] > 10
            seen_long |= c["n_escapes"] > 0
    assert seen_streak and seen_long   # the cells cover both kinds of phase


def test_a_log_that_overflows_is_refused():
    P = noisy_lanes(0.2, 0.05, [0], 1e-3).log_phases(2)
    P.run(0.2, 100.0, 0.8)
    with pytest.raises(RuntimeError, match="more than the log holds"):
        P.take_phases()


def synthetic_log(p_short, h, tau, rest, T, rng):
    """A two-state renewal process of known p_short and escape rate h: short phases uniform in (0, tau),
    long ones tau + Exp(h), each followed by a rest phase of length `rest`."""
    start, end, t = [], [], 0.0
    while True:
        d = rng.uniform(0.0, tau) if rng.random() < p_short else tau + rng.exponential(1.0 / h)
        if t + d >= T:
            return ph.PhaseLog(np.array(start), np.array(end), t, T)
        start.append(t)
        end.append(t + d)
        t += d + rest


@pytest.mark.parametrize("p_short, h", [(0.9, 0.02), (0.5, 0.005)])
def test_estimators_recover_known_rates(p_short, h):
    """cf_hazard_rate and p_short of a renewal process of known rates, within three standard errors
    (Poisson for the escapes, binomial for p_short); the hazard is the same for any cf_duration above the
    short phases, since the tail beyond tau is exponential."""
    tau, rest = 20.0, 3.0
    log = synthetic_log(p_short, h, tau, rest, 4e5, np.random.default_rng(5))
    for t in (tau, 2 * tau):
        c = ph.counts(log, 1000.0, 4e5, t)
        r = ph.rates(c, 4e5 - 1000.0)
        assert abs(r["cf_hazard_rate"] - h) < 3 * h / math.sqrt(c["n_escapes"])
    c = ph.counts(log, 1000.0, 4e5, tau)
    p = ph.rates(c, 1.0)["p_short"]
    assert abs(p - p_short) < 3 * math.sqrt(p_short * (1 - p_short) / c["n_decided"])


def test_renewal_f_CF_is_the_time_fraction_of_the_process():
    """theory.renewal_f_CF from the true rates against the measured fraction of a long synthetic run; its
    standard error from the scatter over 20 windows."""
    p_short, h, tau, rest, T = 0.7, 0.01, 20.0, 3.0, 4e5
    log = synthetic_log(p_short, h, tau, rest, T, np.random.default_rng(6))
    edges = np.linspace(0, T, 21)
    f = [ph.counts(log, a, b, tau)["cf_time"] / (b - a) for a, b in zip(edges[:-1], edges[1:])]
    predicted = theory.renewal_f_CF(p_short, h, tau, tau / 2, rest)
    assert abs(np.mean(f) - predicted) < 3 * np.std(f, ddof=1) / math.sqrt(len(f))


def brute_no_run(p, M, N):
    """P(no run of N successes in M trials), by enumerating all 2^M sequences."""
    total = 0.0
    for seq in itertools.product((0, 1), repeat=M):
        longest = run = 0
        for x in seq:
            run = run + 1 if x else 0
            longest = max(longest, run)
        if longest < N:
            total += math.prod(p if x else 1 - p for x in seq)
    return total


@pytest.mark.parametrize("p, M, N", [(0.5, 3, 2), (0.7, 10, 3), (0.9, 12, 4), (0.3, 5, 5), (0.6, 4, 6), (0.95, 11, 1)])
def test_no_run_probability_by_enumeration(p, M, N):
    assert theory.no_run_probability(np.array([p]), np.array([M]), N)[0] == pytest.approx(brute_no_run(p, M, N),
                                                                                           rel=1e-12)


def test_renewal_avalanching_chance_against_the_synthetic_process():
    """1 - no_run_probability with the renewal model's number of phases in a window, against the fraction of
    windows of a synthetic run that hold N successive short phases (binomial standard error)."""
    p_short, h, tau, rest, L, N = 0.95, 0.01, 20.0, 3.0, 1000.0, 40
    log = synthetic_log(p_short, h, tau, rest, 4e5, np.random.default_rng(7))
    best = ph.longest_streaks(log, 0.0, 4e5, tau, L)
    measured = np.mean(best >= N)
    n = L / theory.renewal_cycle(p_short, h, tau, tau / 2, rest)[1]
    predicted = 1 - theory.no_run_probability(np.array([p_short]), np.array([int(n)]), N)[0]
    # The model counts a whole number of phases per window and ignores the runs cut by window edges.
    assert abs(measured - predicted) < 3 * math.sqrt(predicted * (1 - predicted) / len(best)) + 1 / n


# ------------------------------------------------------------------ escape-rate theory

def test_ein_is_the_entire_exponential_integral():
    from scipy.special import expi

    for z in (0.1, 1.0, 5.0, 30.0):
        assert theory.ein(z) == pytest.approx(expi(z) - math.log(z) - np.euler_gamma, rel=1e-13)


@pytest.mark.parametrize("d", [1e-4, 1e-3, 1e-2])
def test_melnikov_meshkov_factor_small_loss(d):
    """A(d) = d (1 + zeta(1/2)/sqrt(pi) sqrt(d) + O(d)) for small energy loss: the low-friction limit."""
    zeta_half = -1.4603545088095868
    assert theory.melnikov_depopulation(d) / d == pytest.approx(1 + zeta_half / math.sqrt(math.pi) * math.sqrt(d),
                                                                abs=2 * d)


def test_melnikov_meshkov_factor_large_loss_and_monotone():
    values = [theory.melnikov_depopulation(d) for d in (0.1, 0.5, 1, 2, 5, 20, 80)]
    assert all(a < b for a, b in zip(values, values[1:])) and 1 - values[-1] < 1e-6


def test_energy_diffusion_tends_to_kramers_at_high_barriers():
    """Ein(z) = e^z / z (1 + 1/z + 2/z^2 + ...): the two rates differ by that series."""
    for omega, Delta in ((0.5, 0.02), (0.6, 0.02), (0.8, 0.02)):
        z = theory.escape_barrier(PAPER, omega, Delta)
        ratio = theory.kramers_low_friction(PAPER, omega, Delta) / theory.energy_diffusion_rate(PAPER, omega, Delta)
        assert z > 50 and ratio == pytest.approx(1 + 1 / z + 2 / z**2, rel=10 / z**3)


def test_barrier_is_the_energy_to_reach_v_zero():
    """E_b / T = gamma omega^2 / Delta^2 while phi_CF < phi_s (the canonical model up to omega = 1)."""
    gamma, _ = PAPER.linearised(0.6)
    assert theory.escape_barrier(PAPER, 0.6, 0.05) == pytest.approx(gamma * 0.36 / 0.0025, rel=1e-14)


def test_energy_diffusion_first_passage_against_simulation():
    """Ein(z)/gamma is the mean first-passage time of dE = (D - gamma E) dt + sqrt(2 D E) dW from 0 to z T.
    That E is |X|^2/2 of the 2-D Ornstein-Uhlenbeck process dX = -(gamma/2) X dt + sqrt(D) dW, sampled here
    with its exact transition; the discrete monitoring of the circle delays the passage as if its radius were
    0.5826 sqrt(D dt) larger (Broadie-Glasserman-Kou), so the prediction uses that radius. Tolerance: three
    standard errors of the sample mean."""
    from numba import njit

    @njit
    def passage_times(gamma, D, radius, dt, n, seed):
        np.random.seed(seed)
        decay = math.exp(-0.5 * gamma * dt)
        spread = math.sqrt(D / gamma * (1.0 - decay * decay))
        out = np.empty(n)
        for i in range(n):
            x = y = t = 0.0
            while x * x + y * y < radius * radius:
                x = decay * x + spread * np.random.randn()
                y = decay * y + spread * np.random.randn()
                t += dt
            out[i] = t
        return out

    gamma, T, z, dt = 1.0, 1.0, 3.0, 1e-4
    D = gamma * T
    radius = math.sqrt(2 * z * T)
    times = passage_times(gamma, D, radius, dt, 2000, 11)
    shifted = (radius + 0.5826 * math.sqrt(D * dt)) ** 2 / (2 * T)
    assert abs(times.mean() - theory.ein(shifted) / gamma) < 3 * times.std() / math.sqrt(len(times))


@pytest.fixture(scope="module")
def small_phase(tmp_path_factory):
    """A small phase study: intermittent and continuous flow at Delta = 0.05 and 0.07, 8 seeds of 4000."""
    from pipeline import api

    text = 'name = "phase_small"\nstudy = "phase"\n' + MODEL + textwrap.dedent("""
        [sweep]
        omega = [0.2, 0.3, 0.4]
        Delta = [0.05, 0.07]
        seeds = 8
        base_seed = 3
        [integrator]
        t_end = 4200
        transient = 200
        [phases]
        cf_duration = [30, 100]
        run_length = [1000, 4000]
    """)
    folder = tmp_path_factory.mktemp("phase")
    path = folder / "phase_small.toml"
    path.write_text(text)
    return api.run(path, workers=1, results=folder)


def test_the_measured_hazard_lies_between_melnikov_meshkov_and_energy_diffusion(small_phase):
    """The model's escape rate, seeds pooled, against the bracket the canonical dataset shows at every
    resolved point (docs/results.md): above the turnover formula, below the energy-diffusion rate, each
    within three Poisson standard errors."""
    ds = small_phase.sel(cf_duration=30.0)
    checked = 0
    for omega, Delta in ((0.4, 0.05), (0.3, 0.05), (0.4, 0.07)):
        c = ds.sel(omega=omega, Delta=Delta)
        n = float(c.n_escapes.sum())
        if n < 30:
            continue
        h, se = float(c.cf_hazard_rate_pooled), float(c.cf_hazard_rate_se_pooled)
        assert float(c.rate_melnikov_meshkov) < h + 3 * se and h - 3 * se < float(c.rate_energy_diffusion)
        checked += 1
    assert checked >= 2


def test_the_escape_is_memoryless(small_phase):
    """The hazard beyond cf_duration = 100 equals that beyond 30 within three standard errors of their
    difference (the later one is a subset of the earlier's exposure: conservative)."""
    for omega, Delta in ((0.3, 0.05), (0.4, 0.07)):
        c = small_phase.sel(omega=omega, Delta=Delta)
        h, se = c.cf_hazard_rate_pooled, c.cf_hazard_rate_se_pooled
        assert float(c.n_escapes.sel(cf_duration=100.0).sum()) >= 30
        diff = float(h.sel(cf_duration=100.0) - h.sel(cf_duration=30.0))
        assert abs(diff) < 3 * math.hypot(float(se.sel(cf_duration=100.0)), float(se.sel(cf_duration=30.0)))


def test_renewal_f_CF_against_the_model(small_phase):
    """The renewal model's f_CF, from the pooled p_short and hazard, against the measured f_CF within three
    standard errors of its seed mean, where the model is intermittent."""
    checked = 0
    for omega in small_phase.omega.values:
        for Delta in small_phase.Delta.values:
            c = small_phase.sel(omega=omega, Delta=Delta, cf_duration=30.0)
            if not 0.05 < float(c.f_CF_pooled) < 0.95:
                continue
            se = float(c.f_CF.std("seed", ddof=1)) / math.sqrt(c.sizes["seed"])
            assert abs(float(c.f_CF_pooled) - float(c.renewal_f_CF)) < 3 * se
            checked += 1
    assert checked >= 2


def test_phase_dataset_layout_and_the_transition(small_phase):
    ds = small_phase
    assert ds.f_CF.dims == ("omega", "Delta", "seed", "cf_duration")
    assert ds.avalanching_windows.dims == ("omega", "Delta", "seed", "cf_duration", "criterion", "run_length")
    assert ds.n_windows.values.tolist() == [4, 1]
    frac = avalanching_fraction(ds)
    assert float(frac.min()) >= 0 and float(frac.max()) <= 1
    # More noise moves the transition up; a longer run or a stricter criterion moves it down.
    w = largest_avalanching_omega(frac.sel(cf_duration=30.0, criterion=25, run_length=4000.0))
    assert float(w.sel(Delta=0.07)) >= float(w.sel(Delta=0.05))
    assert (ds.status == 0).all()


class _Linear:
    """The linearised flow's (gamma, k) as a Params stand-in for theory's rates (phi_CF far below phi_s)."""

    phi_s = math.inf

    def __init__(self, gamma, k):
        self.gamma, self.k = gamma, k

    def linearised(self, omega):
        return self.gamma, self.k

    def phi_CF(self, omega):
        return 0.0


def test_linear_oscillator_escape_lies_between_the_theories():
    """The linearised flow itself, u' = -gamma u + k y + Delta xi, y' = -u, absorbed at u = -omega and
    re-injected from its Boltzmann distribution: at moderate energy loss (delta_e = 1.26, E_b/T = 4) its
    rate lies above Mel'nikov-Meshkov and below energy diffusion, by more than three Poisson standard
    errors each: the bracket the model's own hazards show (docs/results.md), without the nonlinearity."""
    from numba import njit

    @njit
    def escapes(gamma, k, Delta, omega, dt, T, n, seed):
        np.random.seed(seed)
        sd_u = Delta / math.sqrt(2 * gamma)
        sd_y, kick, count = sd_u / math.sqrt(k), Delta * math.sqrt(dt), 0
        for _ in range(n):
            u, y, t = -2 * omega, sd_y * np.random.randn(), 0.0
            while u <= -omega:
                u = sd_u * np.random.randn()
            while t < T:
                u = u + (-gamma * u + k * y) * dt + kick * np.random.randn()
                y = y - u * dt
                t += dt
                if u <= -omega:
                    count += 1
                    u, y = -2 * omega, sd_y * np.random.randn()
                    while u <= -omega:
                        u = sd_u * np.random.randn()
        return count

    gamma, k, omega, z = 0.05, 1.0, 1.0, 4.0
    Delta = math.sqrt(gamma * omega**2 / z)
    n, T = 200, 4000.0
    count = escapes(gamma, k, Delta, omega, 0.01, T, n, 1)
    rate, se = count / (n * T), math.sqrt(count) / (n * T)
    p = _Linear(gamma, k)
    assert theory.escape_barrier(p, omega, Delta) == pytest.approx(z)
    assert theory.melnikov_meshkov_rate(p, omega, Delta) < rate - 3 * se
    assert rate + 3 * se < theory.energy_diffusion_rate(p, omega, Delta)


def test_renewal_avalanching_against_the_model(small_phase):
    """The renewal model's chance that a run of 4000 holds N successive avalanches against the fraction of the
    model's runs that do (8 seeds), as z-scores with the binomial standard error of the prediction, wherever
    the prediction is neither near 0 nor near 1: their RMS within three standard errors of 1 (the RMS of n
    unit normals scatters by 1/sqrt(2n)). Shorter runs are left out: there the fixed number of phases per
    run that the model assumes is too coarse (RMS 1.5 at runs of 1000 in the canonical dataset)."""
    ds = small_phase.sel(run_length=4000.0)
    predicted = ds.renewal_avalanching
    measured = avalanching_fraction(ds).transpose(*predicted.dims)
    runs = ds.sizes["seed"] * float(ds.n_windows)
    z = ((measured - predicted) / np.sqrt(predicted * (1 - predicted) / runs)).where((predicted > 0.05)
                                                                                     & (predicted < 0.95))
    n = int(z.notnull().sum())
    assert n >= 4
    assert float(np.sqrt((z**2).mean())) < 1 + 3 / math.sqrt(2 * n)


PHASE_SPEC = 'name = "p"\nstudy = "phase"\n' + MODEL + """
[sweep]
omega = [0.3]
Delta = [0.05]
seeds = 2
base_seed = 1
[integrator]
t_end = 1200
transient = 200
[phases]
"""


@pytest.mark.parametrize("extra, key, constraint", [
    ("run_length = [500, 2000]", "phases.run_length", "at most the measured time"),
    ("criterion = [25, 2.5]", "phases.criterion[1]", "must be an integer"),
    ("f_CF_regimes = [0.9, 0.1]", "phases.f_CF_regimes", "0 < low < high < 1"),
    ("f_CF_regimes = [0.1, 0.5, 0.9]", "phases.f_CF_regimes", "two numbers"),
    ("cf_duration = [0, 50]", "phases.cf_duration[0]", "> 0"),
    ("cf_durations = [50]", "phases.cf_durations", "unknown key"),
])
def test_bad_phase_spec_is_refused_naming_the_key(extra, key, constraint):
    from pipeline.errors import SpecError
    from pipeline.studies import parse

    with pytest.raises(SpecError) as e:
        parse(PHASE_SPEC + extra + "\n", "p.toml")
    assert e.value.key == key and constraint in str(e.value)


def test_a_phase_study_without_noise_is_refused():
    from pipeline.errors import SpecError
    from pipeline.studies import parse

    with pytest.raises(SpecError, match="must be > 0: without noise"):
        parse(PHASE_SPEC.replace("Delta = [0.05]", "Delta = [0.0, 0.05]"), "p.toml")
