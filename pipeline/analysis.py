"""Dataset-level analysis behind the figures and the results: seed statistics, the avalanching
criterion, ramp switch points, and where a curve crosses a level.

Pure xarray/numpy functions of stored datasets (no numba, no simulation), each tested on small
synthetic cases in tests/test_analysis.py.
"""
from __future__ import annotations

import math

import numpy as np
import xarray as xr

from .model import Params
from .observables import crossing, seed_mean


def params_of(ds: xr.Dataset) -> Params:
    """The model parameters a dataset holds as scalar coordinates."""
    return Params(float(ds.phi_s), float(ds.phi_d), float(ds.delta), float(ds.Omega0sq))


def noisy_Deltas(ds: xr.Dataset) -> list[float]:
    """The dataset's noise strengths above zero, in order (Delta = 0 is the deterministic reference)."""
    return [float(D) for D in ds.Delta.values if D > 0]


def first_noisy_Delta(ds: xr.Dataset) -> float:
    """The Delta a single-noise figure or table shows: the first above zero, else the only one there is."""
    positive = noisy_Deltas(ds)
    return positive[0] if positive else float(ds.Delta.values[0])


def avalanching(ds: xr.Dataset, criterion: int) -> xr.DataArray:
    """Per path: at least `criterion` successive avalanches (the paper's classification, section 4)."""
    return ds.longest_streak >= criterion


def transition_by_criterion(ds: xr.Dataset, criterion: int) -> xr.DataArray:
    """The noisy transition: the largest omega at which at least half of the seeds are avalanching."""
    ok = avalanching(ds, criterion).mean("seed") >= 0.5
    return ds.omega.where(ok).max("omega")


def switch_point(ramp: xr.Dataset) -> xr.DataArray:
    """Where a ramp path leaves (up) or enters (down) stick-slip: the largest ramp omega whose step holds
    at least one stop. NaN where no step does (a down ramp that never leaves continuous flow).

    One stop is the least a step can show: a deterministic ramp with short steps holds at most one
    avalanche per step, and a noise-induced escape from continuous flow sets off a burst of stops, so a
    higher threshold would not separate the two either.
    """
    return ramp.omega.where(ramp.n_avalanches >= 1).max("omega")


def hysteresis_width(ramp: xr.Dataset):
    """Switch-point difference up - down per path, its mean and standard error over seeds, per Delta.

    Returns (mean, se, switch points). NaN where the down ramp never enters stick-slip: then the width
    exceeds up - min(omega).
    """
    sw = switch_point(ramp)
    width = sw.sel(direction="up") - sw.sel(direction="down")
    mean, se = seed_mean(width)
    return mean, se, sw


def avalanching_fraction(ds: xr.Dataset) -> xr.DataArray:
    """Phase study: the fraction of windows of each run_length, pooled over seeds, that hold at least
    `criterion` successive avalanches (failed seeds left out)."""
    windows = ds.avalanching_windows
    return windows.sum("seed", min_count=1) / (ds.n_windows * windows.notnull().sum("seed"))


def largest_avalanching_omega(fraction: xr.DataArray) -> xr.DataArray:
    """The transition by a criterion: the largest omega at which at least half the runs are avalanching
    (as transition_by_criterion for the noisy study)."""
    return fraction.omega.where(fraction >= 0.5).max("omega")


CF_DURATION = 50.0   # the phase study's canonical definition of continuous flow, for its figures and tables
MIN_ESCAPES = 5      # a pooled escape rate from fewer escapes is neither drawn nor tabulated


def canonical_cf_duration(ds: xr.Dataset) -> float:
    """The stored cf_duration nearest CF_DURATION: the one the phase figures and tables show."""
    return nearest(ds.cf_duration, CF_DURATION)


def enough_escapes(n_escapes: xr.DataArray) -> xr.DataArray:
    """Where the seeds' pooled escapes are enough to give an escape rate (MIN_ESCAPES)."""
    return n_escapes.sum("seed") >= MIN_ESCAPES


def nearest(values, target: float) -> float:
    """The value of a coordinate nearest to target (the canonical cf_duration, say)."""
    values = np.asarray(values, float)
    return float(values[np.argmin(np.abs(values - target))])


# ------------------------------------------------------------------------ hysteresis (issue 22)

CROSSOVER_FRACTION = 0.5   # epsilon*(Delta): where the loop area of f_CF reaches this fraction of the noiseless one


def loop_area(ds: xr.Dataset, name: str = "f_CF"):
    """(mean, standard error) over seeds of the hysteresis dataset's loop area of `name` (stop_rate or f_CF),
    over (epsilon, Delta); the error is 0 at Delta = 0, where every seed is the same path."""
    area = ds[f"loop_area_{name}"]
    n = area.count("seed")
    return area.mean("seed"), area.std("seed", ddof=1) / np.sqrt(n)


def crossover_epsilon(area: xr.DataArray, fraction: float = CROSSOVER_FRACTION) -> xr.DataArray:
    """Per Delta > 0, the ramp rate above which area / area(Delta = 0) exceeds `fraction`, interpolated in ln
    epsilon between the rates either side of the last crossing from below; NaN where it never crosses, or
    where it is above at every rate (then below the slowest rate measured)."""
    eps = np.sort(area.epsilon.values)
    ratio = (area / area.sel(Delta=0.0)).sel(epsilon=eps)
    out = {}
    for D in noisy_Deltas(area.to_dataset(name="a")):
        r = ratio.sel(Delta=D).values
        above = r >= fraction
        value = np.nan
        if above.any() and not above.all():
            j = np.flatnonzero(~above)[-1]   # the last rate below: the crossing is above it
            if j + 1 < len(r):
                x = np.log(eps[j:j + 2])
                value = float(np.exp(x[0] + (fraction - r[j]) * (x[1] - x[0]) / (r[j + 1] - r[j])))
        out[D] = value
    return xr.DataArray(list(out.values()), dims=("Delta",), coords={"Delta": list(out)})


def two_state_inputs(phase: xr.Dataset, Delta: float, tau: float) -> dict:
    """The phase study's pooled rates at one Delta and cf_duration tau, over its omegas: p_short and h with their
    standard errors, the mean avalanche and the mean rest (as the renewal model reads them). Where no phase
    was decided (the paths never stopped) p_short is NaN, and where none was long, h is NaN."""
    d = phase.sel(Delta=Delta, cf_duration=tau)
    n = d.n_decided.sum("seed").values.astype(float)
    short = d.n_short.sum("seed").values.astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        p_jeffreys = (short + 0.5) / (n + 1.0)
        rest = (d.rest_time.sum("seed") / d.n_stops.sum("seed")).values
        short_flow = (d.short_flow_time.sum("seed") / d.n_short.sum("seed")).values
    return {"omega": d.omega.values, "p_short": d.p_short_pooled.values,
            "p_short_se": np.sqrt(p_jeffreys * (1 - p_jeffreys) / np.where(n > 0, n, np.nan)),
            "h": d.cf_hazard_rate_pooled.values, "h_se": d.cf_hazard_rate_se_pooled.values,
            "short_flow": np.nan_to_num(short_flow), "rest": np.nan_to_num(rest)}


def _log_interp(x, xp, k):
    """k (>= 0) at x, interpolated linearly in ln k (a rate varies exponentially in omega); a zero rate stays
    (nearly) zero."""
    return np.exp(np.interp(x, xp, np.log(np.maximum(k, 1e-300))))


def _ramp_inputs(hysteresis: xr.Dataset, phase: xr.Dataset):
    """(cf_duration, the Deltas both datasets hold (> 0), omega_low, omega_high, windows), or None."""
    tau = float(hysteresis.attrs["cf_duration"])
    Deltas = [D for D in noisy_Deltas(hysteresis)
              if np.isclose(phase.Delta.values, D).any() and np.isclose(phase.cf_duration.values, tau).any()]
    if not Deltas:
        return None
    return tau, Deltas, float(hysteresis.attrs["omega_low"]), float(hysteresis.attrs["omega_high"]), \
        hysteresis.sizes["window"]


def _window_coords(hysteresis: xr.Dataset, Deltas):
    """The dimensions and coordinates of a prediction over (direction, epsilon, Delta, window)."""
    return ("direction", "epsilon", "Delta", "window"), {
        "direction": hysteresis.direction.values, "epsilon": hysteresis.epsilon.values, "Delta": Deltas,
        "window": hysteresis.window.values, "omega": ("window", hysteresis.omega.values)}


def _inputs_at(phase, D, tau):
    return two_state_inputs(phase, float(phase.Delta.sel(Delta=D, method="nearest")),
                            float(phase.cf_duration.sel(cf_duration=tau, method="nearest")))


def ramp_prediction(hysteresis: xr.Dataset, phase: xr.Dataset, draws: int = 200, substeps: int = 10,
                    seed: int = 0) -> xr.Dataset | None:
    """The two-state master equation (theory.two_state_ramp) along each ramp of the hysteresis dataset, with the
    phase study's rates (theory.two_state_rates) at the ramp's cf_duration, for every Delta > 0 both hold.

    Returns f_CF_predicted (direction, epsilon, Delta, window) and loop_area_f_CF_predicted (epsilon, Delta),
    each with a standard error (_se) propagated from the rates' errors by `draws` draws (h log-normal, p_short
    normal, clipped to [0, 1]; the mean avalanche and rest are taken as exact). Every window is `substeps`
    steps of constant rates. A phase never decided (the paths flowed throughout) counts as continuous flow
    that never ends, captured within cf_duration; no long phase at all (h NaN) as one that ends at once.
    None if they share no Delta or cf_duration."""
    from . import theory

    shared = _ramp_inputs(hysteresis, phase)
    if shared is None:
        return None
    tau, Deltas, lo, hi, W = shared
    width = (hi - lo) / W
    centres = lo + width * (np.arange(W * substeps) + 0.5) / substeps   # steps' omegas, up
    omegas = np.concatenate([centres, centres[::-1]])                   # then down
    rs = np.random.default_rng(seed)
    eps = hysteresis.epsilon.values
    f_pred = np.full((2, len(eps), len(Deltas), W, draws), np.nan)
    for b, D in enumerate(Deltas):
        x = _inputs_at(phase, D, tau)
        z_h, z_p = rs.standard_normal((draws, len(x["h"]))), rs.standard_normal((draws, len(x["h"])))
        z_h[0], z_p[0] = 0.0, 0.0   # draw 0: the central rates
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.where(x["h"] > 0, x["h"] * np.exp(z_h * x["h_se"] / x["h"]), x["h"])
        p = np.clip(x["p_short"] + z_p * np.nan_to_num(x["p_short_se"]), 0.0, 1.0)
        k_in, k_out = theory.two_state_rates(p, h, tau, x["short_flow"], x["rest"])
        never_decided = np.isnan(x["p_short"])
        k_in = np.where(never_decided, 1.0 / tau, k_in)
        k_out = np.where(never_decided, 0.0, np.where(np.isnan(x["h"]), 1.0 / tau, k_out))
        k_in_t = np.stack([_log_interp(omegas, x["omega"], k) for k in k_in])
        k_out_t = np.stack([_log_interp(omegas, x["omega"], k) for k in k_out])
        for a, e in enumerate(eps):
            _, mean = theory.two_state_ramp(k_in_t, k_out_t, width / substeps / e)
            windows = mean.reshape(draws, 2, W, substeps).mean(axis=-1)
            f_pred[0, a, b] = windows[:, 0].T
            f_pred[1, a, b] = windows[:, 1, ::-1].T
    dims, coords = _window_coords(hysteresis, Deltas)
    area = ((f_pred[0] - f_pred[1]) * width).sum(axis=-2)   # (epsilon, Delta, draws)
    return xr.Dataset({
        "f_CF_predicted": (dims, f_pred[..., 0]), "f_CF_predicted_se": (dims, f_pred[..., 1:].std(axis=-1, ddof=1)),
        "loop_area_f_CF_predicted": (("epsilon", "Delta"), area[..., 0]),
        "loop_area_f_CF_predicted_se": (("epsilon", "Delta"), area[..., 1:].std(axis=-1, ddof=1)),
    }, coords=coords)


def renewal_ramp(hysteresis: xr.Dataset, phase: xr.Dataset, realisations: int = 256, seed: int = 0,
                 grid: int = 50) -> xr.Dataset | None:
    """The renewal picture (theory.renewal_f_CF) run along each ramp of the hysteresis dataset by Monte Carlo,
    with the phase study's central rates at the omega of the moment: it keeps the phases' structure, which the
    master equation (ramp_prediction) averages out. From a release at omega_low, each release at omega is
    long with chance 1 - p_short(omega); a long phase lasts cf_duration, then ends at the hazard
    h(omega(t)) of the moment (sampled exactly, on the cumulative hazard over `grid` points per window); a
    short one lasts the mean avalanche; a rest the mean rest, both at the omega where they start. A long phase
    counts whole in f_CF, as in the study. Returns f_CF_renewal (direction, epsilon, Delta, window) and
    loop_area_f_CF_renewal (epsilon, Delta) with their standard errors over the realisations; None where
    ramp_prediction is."""
    shared = _ramp_inputs(hysteresis, phase)
    if shared is None:
        return None
    tau, Deltas, lo, hi, W = shared
    width = (hi - lo) / W
    eps = hysteresis.epsilon.values
    rs = np.random.default_rng(seed)
    f = np.full((2, len(eps), len(Deltas), W), np.nan)
    f_se, area, area_se = np.full_like(f, np.nan), np.full((len(eps), len(Deltas)), np.nan), \
        np.full((len(eps), len(Deltas)), np.nan)
    for b, D in enumerate(Deltas):
        x = _inputs_at(phase, D, tau)
        q = 1.0 - np.where(np.isnan(x["p_short"]), 0.0, x["p_short"])   # never decided: every release is long
        h = np.where(np.isnan(x["h"]), 1e3, x["h"])                     # no long phase at all: one ends at once
        for a, e in enumerate(eps):
            T = (hi - lo) / e
            t_grid = np.linspace(0.0, 2.0 * T, 2 * W * grid + 1)
            omega_grid = np.where(t_grid <= T, lo + e * t_grid, hi - e * (t_grid - T))
            rate = _log_interp(omega_grid, x["omega"], h)
            H = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t_grid))])
            spans = np.stack([t_grid[:-1:grid], t_grid[grid::grid]], axis=-1)
            occupied = np.zeros((realisations, len(spans)))
            t = np.zeros(realisations)
            alive = np.ones(realisations, bool)
            while alive.any():
                w = np.interp(t, t_grid, omega_grid)
                long_ = alive & (rs.random(realisations) < np.interp(w, x["omega"], q))
                target = np.interp(t + tau, t_grid, H) + rs.exponential(1.0, realisations)
                end = np.where(target < H[-1], np.interp(target, H, t_grid), 2.0 * T)
                end = np.where(long_, np.maximum(end, t + tau), t)
                lo_t, hi_t = np.maximum(t[:, None], spans[None, :, 0]), np.minimum(end[:, None], spans[None, :, 1])
                occupied += np.where(long_[:, None], np.clip(hi_t - lo_t, 0.0, None), 0.0)
                w_end = np.interp(end, t_grid, omega_grid)
                t = np.where(long_, end + np.interp(w_end, x["omega"], x["rest"]),
                             t + np.interp(w, x["omega"], x["short_flow"]) + np.interp(w, x["omega"], x["rest"]))
                alive = t < 2.0 * T
            occ = occupied / (spans[:, 1] - spans[:, 0])
            up, down = occ[:, :W], occ[:, W:][:, ::-1]
            n = np.sqrt(realisations)
            f[0, a, b], f[1, a, b] = up.mean(axis=0), down.mean(axis=0)
            f_se[0, a, b], f_se[1, a, b] = up.std(axis=0, ddof=1) / n, down.std(axis=0, ddof=1) / n
            loop = ((up - down) * width).sum(axis=1)
            area[a, b], area_se[a, b] = loop.mean(), loop.std(ddof=1) / n
    dims, coords = _window_coords(hysteresis, Deltas)
    return xr.Dataset({"f_CF_renewal": (dims, f), "f_CF_renewal_se": (dims, f_se),
                       "loop_area_f_CF_renewal": (("epsilon", "Delta"), area),
                       "loop_area_f_CF_renewal_se": (("epsilon", "Delta"), area_se)}, coords=coords)


# ------------------------------------------------------------------------ the phase boundary (issue 21, item 5)

RELIABLE_MEDIAN_OVER_MEAN = 0.5   # an AMS cell whose runs' median is below this share of their mean is left out


def boundary_with_error(phase, D, tau, level):
    """omega where the seeds' mean f_CF crosses `level` at one Delta, and its jackknife error over the seeds
    (NaN where a leave-one-out mean does not cross)."""
    f = phase.f_CF.sel(Delta=D, cf_duration=tau).transpose("seed", "omega").values
    at = crossing(phase.omega, f.mean(axis=0), level)
    n = f.shape[0]
    out = [crossing(phase.omega, np.delete(f, i, axis=0).mean(axis=0), level) for i in range(n)]
    if at is None or any(o is None for o in out):
        return math.nan, math.nan
    return at, math.sqrt((n - 1) / n * np.sum((np.array(out) - np.mean(out)) ** 2))


def reliable(runs: xr.DataArray) -> xr.DataArray:
    """AMS cells whose runs agree in scale: median over mean of the runs at least RELIABLE_MEDIAN_OVER_MEAN (a
    score far from the committor gives runs spread over decades, whose mean is then no estimate)."""
    return (runs.median("run") / runs.mean("run")) >= RELIABLE_MEDIAN_OVER_MEAN


def ams_boundary(escape: xr.Dataset, capture: xr.Dataset, deterministic: xr.Dataset, tau: float = 50.0,
                 draws: int = 400, seed: int = 0) -> xr.Dataset:
    """The phase boundary f_CF = 1/2 per Delta from the splitting rates through the renewal model: the escape
    rate h (escape study) and the capture chance q (capture study) on one (omega, Delta) grid, the mean
    avalanche T_av and rest T_rpr of the noiseless cycle (deterministic study; the Delta -> 0 limit of the
    measured ones), tau the cf_duration (which hardly matters here: 1/h >> tau). The crossing is found by
    linear interpolation of ln(f / (1 - f)) in omega between the grid points either side, its error by
    `draws` draws of ln h and ln q (normal, with the runs' relative errors).

    Cells whose runs spread over decades (reliable) are left out: a Delta whose crossing lies next to such a
    cell gets NaN in omega_boundary. For those Deltas omega_boundary_spread is the crossing with the spread
    cells' means all the same, and omega_boundary_median with their runs' median in place of the mean (a
    typical run, below the mean): how much the spread can move the boundary.
    Returns those over Delta (with omega_boundary_se, omega_boundary_spread_se), and f_CF_renewal over
    (omega, Delta), NaN at the spread cells."""
    from . import theory

    e, c = escape.isel(seed=0), capture.isel(seed=0)
    omega = e.omega.values
    s = deterministic.T_av.interp(omega=omega).values
    r = deterministic.T_rpr.interp(omega=omega).values
    ok = (reliable(c.capture_probability_run) & reliable(e.escape_rate_run)).transpose("omega", "Delta").values
    h, q = e.escape_rate.values, c.capture_probability.transpose("omega", "Delta").values
    rel_h = (e.escape_rate_se / e.escape_rate).values
    rel_q = (c.capture_probability_se / c.capture_probability).transpose("omega", "Delta").values
    rs = np.random.default_rng(seed)
    z_h, z_q = rs.standard_normal((draws, *h.shape)), rs.standard_normal((draws, *h.shape))
    z_h[0] = z_q[0] = 0.0   # draw 0: the central values

    def logits(h, q):   # (draws, omega, Delta), from q itself (theory.renewal_logit): q reaches 1e-42 here
        return theory.renewal_logit(q[None] * np.exp(z_q * rel_q), h[None] * np.exp(z_h * rel_h), tau, s[:, None],
                                    r[:, None])

    def crossings(g):   # per Delta: (the central crossing, its s.e. over the other draws of g if it has any,
        out = []        # whether it is next to a spread cell)
        for j in range(len(e.Delta)):
            at = np.array([np.nan if (x := crossing(omega, g[k, :, j], 0.0)) is None else x for k in range(len(g))])
            i = np.searchsorted(omega, at[0]) if np.isfinite(at[0]) else 0
            spread = not (ok[max(i - 1, 0), j] and ok[min(i, len(omega) - 1), j])
            out.append((at[0], np.nanstd(at[1:], ddof=1) if np.isfinite(at[0]) and len(at) > 1 else np.nan, spread))
        return out

    g = logits(h, q)
    mean = crossings(g)
    median_h = np.where(ok, h, e.escape_rate_run.median("run").values)
    median_q = np.where(ok, q, c.capture_probability_run.median("run").transpose("omega", "Delta").values)
    median = crossings(logits(median_h, median_q)[:1])   # the central values only: no error is quoted for it
    strict = [(x, se) if not spread else (np.nan, np.nan) for x, se, spread in mean]
    loose = [(x, se) if spread else (np.nan, np.nan) for x, se, spread in mean]
    f = 1.0 / (1.0 + np.exp(-g[0]))
    by_delta = lambda values: ("Delta", np.array(values, float))
    return xr.Dataset({"omega_boundary": by_delta([x for x, _ in strict]),
                       "omega_boundary_se": by_delta([se for _, se in strict]),
                       "omega_boundary_spread": by_delta([x for x, _ in loose]),
                       "omega_boundary_spread_se": by_delta([se for _, se in loose]),
                       "omega_boundary_median": by_delta([x if spread else np.nan for x, _, spread in median]),
                       "f_CF_renewal": (("omega", "Delta"), np.where(ok, f, np.nan))},
                      coords={"omega": omega, "Delta": e.Delta.values})
