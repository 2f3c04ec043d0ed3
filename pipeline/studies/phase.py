"""Phase study (issue 12, items 4 and 5): how noise turns avalanching into continuous flow, over (omega, Delta).

Each cell is one noisy path started at rest at phi_s, on the noisy study's kernel (lockstep lanes, streams
keyed by the cell's values), run for `transient` and then measured up to `t_end`. The kernel logs the start
and end of every flowing phase; phases.py turns the log into counts for each cf_duration (escapes from
continuous flow and their exposure, short and decided phases, time in continuous flow) and the longest
run of avalanches in windows of each run_length. A cell stores those counts, so seeds pool exactly and the
rates, the renewal model's predictions and the transitions follow from the dataset alone.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import phases as ph
from .. import theory
from ..model import Params
from ..labels import Variable, declare, label_model, over_cells, status_output, status_variable
from .. import budget
from .. import spec as S
from ..errors import SpecError
from . import Plan, Study, noisy
from ._lanes import PathCell, Reads, integrator_note, lane_plan, path_cells, statistics_variables, step_advice

NUMERICS_VERSION = "phase-1"
STORES_CELLS = True
SEGMENT = 500.0       # the path runs in segments this long; the phase log is emptied after each
LOG_CAPACITY = 4096   # phases a path may end per segment (8 per unit time; a stick-slip period is >= 2)
BAND = 0.01           # Schmitt band: the extremes are used only by the readings study, with the width's band
EXTREMES = ("phi_max_mean", "phi_min_mean", "n_phi_max", "phi_std")   # _paths.statistics, for `extremes`

COUNT_ATTRS = {   # per cell and cf_duration: additive over seeds
    "n_escapes": ("1", "stops ending a flowing phase longer than cf_duration (escapes from continuous flow)"),
    "cf_exposure": ("1", "time spent flowing beyond cf_duration into a phase (the escapes' exposure)"),
    "cf_time": ("1", "time inside flowing phases longer than cf_duration"),
    "n_short": ("1", "phases started in the window that ended within cf_duration"),
    "n_decided": ("1", "phases started in the window whose class (short or long) is known by its end"),
    "short_flow_time": ("1", "total duration of those short phases"),
}
RATE_ATTRS = {
    "cf_hazard_rate": ("1", "escapes from continuous flow per unit time beyond cf_duration, n_escapes / cf_exposure"),
    "cf_hazard_rate_se": ("1", "Poisson standard error of cf_hazard_rate, sqrt(n_escapes) / cf_exposure"),
    "p_short": ("1", "probability that a flowing phase started from rest ends within cf_duration"),
    "f_CF": ("1", "fraction of time in continuous-flow episodes (flowing phases longer than cf_duration)"),
}
THEORY = {   # name -> (function, long name)
    "escape_barrier": (theory.escape_barrier, "barrier over temperature of the linearised flow, "
                                              "gamma (omega^2 + k d^2) / Delta^2 (theory.escape_barrier)"),
    "rate_kramers": (theory.kramers_low_friction, "Kramers' low-friction escape rate (theory.kramers_low_friction)"),
    "rate_energy_diffusion": (theory.energy_diffusion_rate,
                              "inverse mean first-passage time of energy diffusion (theory.energy_diffusion_rate)"),
    "rate_melnikov_meshkov": (theory.melnikov_meshkov_rate,
                              "Mel'nikov-Meshkov turnover escape rate (theory.melnikov_meshkov_rate)"),
}


CELL_DIMS = ("omega", "Delta", "seed")
PER_TAU = (*CELL_DIMS, "cf_duration")
POOLED = ("omega", "Delta", "cf_duration")
OUTPUTS = {
    "status": status_output(CELL_DIMS),
    "n_stops": Variable(CELL_DIMS, "1", "stops in the measured window"),
    "rest_time": Variable(CELL_DIMS, "1", "time at rest in the measured window"),
    **{name: Variable(PER_TAU, units, long_name) for name, (units, long_name) in COUNT_ATTRS.items()},
    "longest_streak": Variable(PER_TAU, "1", "longest run of successive avalanches (phases within cf_duration)"),
    "avalanching_windows": Variable((*PER_TAU, "criterion", "run_length"), "1",
                                    "windows of run_length with at least `criterion` successive avalanches"),
    "n_windows": Variable(("run_length",), "1", "windows of run_length per path"),
    **{name: Variable(PER_TAU, units, long_name) for name, (units, long_name) in RATE_ATTRS.items()},
    "stop_rate": Variable(CELL_DIMS, "1", "all stops per unit time"),
    **{f"{name}_pooled": Variable(POOLED, units, long_name + ", seeds pooled")
       for name, (units, long_name) in RATE_ATTRS.items()},
    "renewal_f_CF": Variable(POOLED, "1", "f_CF of the two-state renewal model (theory.renewal_f_CF)"),
    "renewal_cycle_time": Variable(POOLED, "1", "mean time per flowing phase and the rest after it, renewal model"),
    "renewal_avalanching": Variable((*POOLED, "criterion", "run_length"), "1", "chance that a run of run_length "
                                    "holds `criterion` successive avalanches, renewal model"),
    **{name: Variable(("omega", "Delta"), "1", long_name) for name, (_, long_name) in THEORY.items()},
    # coordinates of its own (the cell axes are _lanes.AXIS_ATTRS')
    "cf_duration": Variable(("cf_duration",), "1", "a flowing phase longer than this is continuous flow"),
    "criterion": Variable(("criterion",), "1", "N of the N-successive-avalanche criterion"),
    "run_length": Variable(("run_length",), "1", "length of the windows the criterion is applied to"),
}


def run_lengths(spec) -> np.ndarray:
    measured = spec.integrator.t_end - spec.integrator.transient
    return np.asarray(spec.phases.run_length if spec.phases.run_length is not None else [measured], float)


def phase_cells(cells, integrator, taus, criteria, lengths, *, Delta=None, explicit=False, extremes=False):
    """Results of a batch of (params, omega, Delta, seed, base_seed) paths advanced together as lanes:
    status, rest_time, n_stops, and per cf_duration (taus) the counts of phases.counts, the longest streak
    and, per criterion and run length, the number of windows with a run of at least that many avalanches.

    For the readings study: Delta, the noise each path's kernel gets (default: each cell's Delta); explicit,
    explicit Euler-Maruyama instead of siem; extremes, also the Schmitt extremes (about phi_CF +- BAND) of
    the measured window and the standard deviation of phi (EXTREMES)."""
    from ._paths import Paths

    params = [Params(*c.params) for c in cells]
    omega = np.array([c.omega for c in cells])
    paths = Paths(params, [c.Delta for c in cells] if Delta is None else Delta, integrator.dt, BAND, float(taus[0]),
                  [c.streams for c in cells], explicit=explicit).log_phases(LOG_CAPACITY)
    level = np.array([float(p.phi_CF(w)) for p, w in zip(params, omega)])
    a, b = integrator.transient, integrator.t_end
    logs = [[] for _ in cells]
    for t in sorted({*np.arange(SEGMENT, b, SEGMENT).tolist(), a, b} - {0.0}):
        status = paths.run(omega, t, level)
        for i, log in enumerate(paths.take_phases()):
            logs[i].append(log)
        if t == a:
            paths.reset_statistics()
    results = []
    for i, st in enumerate(paths.states):
        log = np.concatenate(logs[i]) if logs[i] else np.zeros((0, 2))
        path_log = ph.PhaseLog(log[:, 0], log[:, 1], st["flow_start"] if st["flowing"] else np.nan, st["t"])
        per_tau = [ph.counts(path_log, a, b, tau) for tau in taus]
        out = {"status": int(status[i]), "rest_time": float(paths.accs[i]["rest"]), "n_stops": per_tau[0]["n_stops"]}
        for name in COUNT_ATTRS:
            out[name] = np.array([c[name] for c in per_tau], float)
        out["longest_streak"] = np.array([ph.longest_streaks(path_log, a, b, tau, b - a)[0] for tau in taus])
        windows = np.zeros((len(taus), len(criteria), len(lengths)))
        for j, tau in enumerate(taus):
            for m, L in enumerate(lengths):
                best = ph.longest_streaks(path_log, a, b, tau, L)
                windows[j, :, m] = [np.sum(best >= N) for N in criteria]
        out["avalanching_windows"] = windows
        if extremes:
            stats = paths.statistics()[i]
            out.update({k: stats[k] for k in EXTREMES})
        results.append(out)
    return results


PhaseCell = PathCell   # one path from rest at phi_s, keyed by (omega, Delta, seed)


READS = Reads({"integrator": ("dt", "t_end", "transient")})


def plan(spec) -> Plan:
    sweep, phases = spec.sweep, spec.phases
    taus, lengths = np.asarray(phases.cf_duration, float), run_lengths(spec)
    extra = {"phases": {"cf_duration": taus.tolist(), "criterion": list(phases.criterion),
                        "run_length": lengths.tolist()}}   # run_length with its default resolved

    def cells(fields, grid):
        return path_cells(PhaseCell, fields, grid, sweep.base_seed)

    return lane_plan(spec, study="phase", numerics=NUMERICS_VERSION, cells=cells, reads=READS, extra=extra,
                     axes={"omega": sweep.omega, "Delta": sweep.Delta, "seed": np.arange(sweep.seeds)},
                     compute=phase_cells, const=(READS.view(spec)["integrator"], taus, phases.criterion, lengths))


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    taus, criteria, lengths = plan.const[1], plan.const[2], plan.const[3]
    measured = spec.integrator.t_end - spec.integrator.transient
    ds = plan.grid.assign(status=status_variable(results))
    for name in ("n_stops", "rest_time", *COUNT_ATTRS, "longest_streak", "avalanching_windows"):
        # over 'cell' and the declared dimensions beyond the cell's, NaN where the cell failed
        ds = ds.assign(statistics_variables(results, [name], OUTPUTS[name].dims[len(CELL_DIMS):]))
    ds = ds.unstack("cell")
    ds.coords["cf_duration"] = ("cf_duration", taus)
    ds.coords["criterion"] = ("criterion", np.asarray(criteria))
    ds.coords["run_length"] = ("run_length", lengths)
    ds["n_windows"] = xr.DataArray(np.floor(measured / lengths + 1e-9), dims=("run_length",))
    ds = ds.transpose(*spec.param_dims, "omega", "Delta", "seed", "cf_duration", "criterion", "run_length")
    label_model(ds, spec)
    # Per path, and pooled over seeds (sums of the counts): the rates and the renewal model built on them.
    for name, da in _rates(ds, measured).items():
        ds[name] = da
    pooled = _rates(ds.sum("seed", min_count=1), measured * ds.sizes["seed"])
    for name in RATE_ATTRS:
        ds[f"{name}_pooled"] = pooled[name]
    _renewal(ds, pooled, measured)
    for name, (fn, _) in THEORY.items():
        ds[name] = over_cells(spec, {"omega": ds.omega, "Delta": ds.Delta},
                              lambda p, c, fn=fn: fn(p, c["omega"], c["Delta"]))
    lo, hi = spec.phases.f_CF_regimes
    ds.attrs.update({"integrator": integrator_note(spec.integrator.dt), "base_seed": spec.sweep.base_seed,
                     "measured_time": measured, "f_CF_low": lo, "f_CF_high": hi})
    return declare(ds, OUTPUTS, spec)


def _rates(ds, measured) -> dict:
    counts = {name: ds[name] for name in (*COUNT_ATTRS, "n_stops")}
    out = ph.rates(counts, measured)
    like = ds["cf_exposure"]
    return {k: (xr.DataArray(v, dims=like.dims, coords=like.coords) if k != "stop_rate" else
                xr.DataArray(v, dims=ds.n_stops.dims, coords=ds.n_stops.coords)) for k, v in out.items()}


def _renewal(ds, pooled, measured):
    """The two-state renewal model from the pooled p_short and cf_hazard_rate, the mean avalanche and the
    mean rest after a stop: its f_CF and its chance that a run of each length holds N successive avalanches."""
    with np.errstate(divide="ignore", invalid="ignore"):
        rest = ds.rest_time.sum("seed", min_count=1) / ds.n_stops.sum("seed", min_count=1)
        short_flow = ds.short_flow_time.sum("seed", min_count=1) / ds.n_short.sum("seed", min_count=1)
    p, h, tau, short_flow, rest = xr.broadcast(pooled["p_short"], pooled["cf_hazard_rate"], ds.cf_duration,
                                              short_flow.fillna(0.0), rest.fillna(0.0))
    args = (p.values, h.values, tau.values, short_flow.values, rest.values)
    f = theory.renewal_f_CF(*args)
    _, cycle = theory.renewal_cycle(*args)
    n_phases = ds.run_length.values / cycle[..., None]   # phases in a run of each length
    known = np.isfinite(p.values) & ~np.isnan(cycle)
    trials = np.where(known[..., None], np.floor(np.clip(np.nan_to_num(n_phases), 0, 1e6)), 0).astype(np.int64)
    p_runs = np.broadcast_to(np.nan_to_num(p.values)[..., None], trials.shape)
    chance = np.stack([1.0 - theory.no_run_probability(p_runs, trials, int(N))
                       for N in ds.criterion.values], axis=-1)
    chance[~known] = np.nan
    ds["renewal_f_CF"] = xr.DataArray(np.where(known, f, np.nan), dims=p.dims)
    ds["renewal_cycle_time"] = xr.DataArray(np.where(known, cycle, np.nan), dims=p.dims)
    ds["renewal_avalanching"] = xr.DataArray(chance, dims=(*p.dims, "run_length", "criterion"))
    ds["renewal_avalanching"] = ds.renewal_avalanching.transpose(*[d for d in ds.avalanching_windows.dims if d != "seed"])


def estimate(spec) -> budget.Estimate:
    cells = budget.param_sets(spec) * len(spec.sweep.omega) * len(spec.sweep.Delta) * spec.sweep.seeds
    per_cell = spec.integrator.t_end / spec.integrator.dt
    return budget.Estimate(cells, cells * per_cell, cells * per_cell * budget.NS_PER_NOISY_STEP * 1e-9,
                           cells * budget.BYTES_PER_CELL, steps_per_cell=per_cell,
                           kernel_steps=((budget.lanes(cells), cells * per_cell),))


def check(spec) -> None:
    noisy.check(spec)
    measured = spec.integrator.t_end - spec.integrator.transient
    if spec.phases.run_length is not None and np.max(spec.phases.run_length) > measured * (1 + 1e-12):
        raise SpecError(spec.path, "phases.run_length", f"must be at most the measured time t_end - transient "
                                                        f"({measured:g}), got {np.max(spec.phases.run_length):g}")
    if not np.all(spec.sweep.Delta > 0):
        raise SpecError(spec.path, "sweep.Delta", "must be > 0: without noise no path changes regime")


def headline(ds) -> dict:
    """Per Delta, the largest omega where continuous flow holds under half the time (f_CF pooled over seeds,
    at the cf_duration nearest 50)."""
    if any(d in ds.dims for d in ("phi_s", "phi_d", "delta", "Omega0sq")):
        return {}
    tau = float(ds.cf_duration.values[abs(ds.cf_duration.values - 50.0).argmin()])
    f = ds.f_CF_pooled.sel(cf_duration=tau)
    return {f"f_CF_half_Delta{float(D):g}": float(ds.omega.where(f.sel(Delta=D) < 0.5).max()) for D in ds.Delta.values}


STUDY = Study(
    name="phase", doc="escapes from continuous flow and the (omega, Delta) phase diagram",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "integrator": (S.NoisyIntegrator, False),
              "phases": (S.Phases, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, advice=step_advice, check=check, datasets=("phase",), cell=PhaseCell, outputs=OUTPUTS)
