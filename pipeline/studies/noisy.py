"""Noisy study (Delta >= 0, paper section 4, Fig. 3): time averages over (omega, Delta, seed).

Each cell is one path started at rest at phi_s, run for `transient` and then measured up to
`t_end` in one kernel call; the cells of a task run together, as the lanes of one lockstep ensemble.
Only the averages are stored, and the trajectory of the cells [output] names, sampled during that
same call: asking for a trajectory does not change a cell's numbers.
"""
from __future__ import annotations

from itertools import repeat
from typing import NamedTuple

import numpy as np
import xarray as xr

from .. import theory
from ..model import Params
from ..labels import PARAM_ATTRS, Variable, cf, declare, label_model, over_cells, status_output, status_variable
from .. import budget
from .. import spec as S
from ..errors import SpecError
from . import Plan, Study
from ._lanes import (STAT_ATTRS, Reads, cell_column, cell_identity, integrator_note, lane_plan, stat_outputs, statistics_variables,
                     step_advice)

NUMERICS_VERSION = "noisy-lanes-7"   # 7: bridge_stops_expected (other numbers identical); 6: measured in CV_WINDOWS windows (phi_mean_cv); 5: lockstep lanes, SFC64
STORES_CELLS = True   # its cells go through the cell store
STATS = tuple(STAT_ATTRS)
CV_WINDOWS = 10   # windows of the measured run: phi_mean_cv's standard error is their scatter
CV_ATTRS = {
    "phi_mean_cv": ("rad", "time average of phi with the control variate of theory.control_variate subtracted "
                           "(continuous flow only, else NaN)"),
    "phi_mean_cv_se": ("rad", "standard error of phi_mean_cv from its scatter over the windows of the run"),
}


CELL_DIMS = ("omega", "Delta", "seed")
OUTPUTS = {
    **stat_outputs(STATS, CELL_DIMS),
    **stat_outputs(CV_ATTRS, CELL_DIMS, attrs=CV_ATTRS),
    "status": status_output(CELL_DIMS),
    "phi_CF": Variable(("omega",), "rad", "continuous-flow inclination, Eq. (6)"),
    "phi_shift_theory": Variable(("omega", "Delta"), "rad", "predicted <phi> - phi_CF in continuous flow, "
                                                           "Delta^2 / (4 omega k) (theory.phi_shift)"),
    "width_theory": Variable(("omega", "Delta"), "rad", "predicted <phi_max> - <phi_min> in continuous flow, "
                                                       "Delta sqrt(pi / (gamma k)) (theory.extremes_width)"),
    "gamma": Variable(("omega",), "1", "relaxation rate of the flow linearised about (omega, phi_CF)"),
    "k": Variable(("omega",), "1", "restoring rate of the flow linearised about (omega, phi_CF)"),
    "traj_t": Variable(("trajectory", "sample"), "1", "time of the trajectory sample"),
    "traj_v": Variable(("trajectory", "sample"), "1", "surface velocity v"),
    "traj_phi": Variable(("trajectory", "sample"), "rad", "inclination phi"),
    # coordinates of its own (the cell axes are _lanes.AXIS_ATTRS'; traj_<parameter> is PARAM_ATTRS')
    "traj_omega": Variable(("trajectory",), "1", "omega of the trajectory"),
    "traj_Delta": Variable(("trajectory",), "1", "Delta of the trajectory"),
    "traj_seed": Variable(("trajectory",), "1", "seed of the trajectory"),
}


def noisy_cells(cells, integrator, observables):
    """Results of a batch of (params, omega, Delta, seed) paths, advanced together as lanes of one ensemble:
    status, statistics, and the trajectory where asked. A cell's result does not depend on the batch.

    cells: NoisyCells; integrator, observables: the views of READS.
    """
    from ._paths import Paths

    params = [Params(*c.params) for c in cells]
    omega = np.array([c.omega for c in cells])
    paths = Paths(params, [c.Delta for c in cells], integrator.dt, observables.extrema_band, observables.cf_duration,
                  [c.streams for c in cells])
    level = np.array([float(p.phi_CF(w)) for p, w in zip(params, omega)])
    transient, t_end = integrator.transient, integrator.t_end
    paths.run(omega, transient, level)
    paths.reset_statistics()
    recorded = [i for i, c in enumerate(cells) if c.record is not None]
    traj = None
    if recorded:
        trajectory_dt, trajectory_t = cells[recorded[0]].record
        n = int(trajectory_t / trajectory_dt) + 2
        traj = paths.record(recorded, 2 * n, trajectory_dt)   # room for the rest-phase corners between samples
    windows = [_snapshot(paths)]
    for k in range(1, CV_WINDOWS + 1):   # the measured run in equal windows, for phi_mean_cv's error
        status = paths.run(omega, transient + (t_end - transient) * k / CV_WINDOWS, level)
        windows.append(_snapshot(paths))
    linear = np.array([p.linearised(w) for p, w in zip(params, omega)])
    cv = _phi_mean_cv(windows, linear[:, 0], linear[:, 1], integrator.dt)
    results = [{"status": int(s), **stats, "phi_mean_cv": m, "phi_mean_cv_se": e}
               for s, stats, m, e in zip(status, paths.statistics(), *cv)]
    for row, i in enumerate(recorded):
        trajectory_dt, trajectory_t = cells[i].record
        tr = traj[row]
        # The window, and the first sample past its end: a rest phase may span the end, with its corner after it.
        inside = int(np.sum(tr[:, 0] <= transient + trajectory_t + 1e-9 * t_end))
        results[i].update(traj=tr[:inside + 1][np.isfinite(tr[:inside + 1, 0])], traj_dt=trajectory_dt,
                          traj_t=trajectory_t)
    return results


def _snapshot(paths):
    """What the control variate needs at a window's edge, per path."""
    a, st = paths.accs, paths.states
    return {"time": a["time"].copy(), "phi": a["phi"].copy(), "noise": a["noise"].copy(),
            "stops": a["stops"].copy(), "rest": a["rest"].copy(), "v": st["v"].copy(), "phi_now": st["phi"].copy()}


def _phi_mean_cv(windows, gamma, k, dt):
    """(phi_mean_cv, its standard error) per path: each window's time average of phi minus its control
    variate (theory.control_variate), combined over the windows; NaN for a path that stopped or rested
    (the estimator holds in continuous flow only)."""
    first, last = windows[0], windows[-1]
    estimates, weights = [], []
    with np.errstate(divide="ignore", invalid="ignore"):   # a path that failed early has empty windows: NaN
        for a, b in zip(windows[:-1], windows[1:]):
            T = b["time"] - a["time"]
            z = theory.control_variate(gamma, k, T, b["v"] - a["v"], b["phi_now"] - a["phi_now"],
                                       b["noise"] - a["noise"], dt)
            estimates.append((b["phi"] - a["phi"]) / T - z)
            weights.append(T)
        # Sums over the windows in one fixed order per path: numpy sums a (windows, paths) array row by row
        # for two paths or more, but pairwise for a lone one, which gave a cell computed alone other last
        # bits than the same cell in a batch. These are the row-by-row sums, for any number of paths.
        mean = _ordered_sum(e * w for e, w in zip(estimates, weights)) / _ordered_sum(weights)
        centre = _ordered_sum(estimates) / len(estimates)
        var = _ordered_sum((e - centre) * (e - centre) for e in estimates) / (len(estimates) - 1)
        se = np.sqrt(var) / np.sqrt(len(estimates))
    flowed = (last["stops"] == first["stops"]) & (last["rest"] == first["rest"])
    return np.where(flowed, mean, np.nan), np.where(flowed, se, np.nan)


def _ordered_sum(rows):
    """Rows (one value per path each) added first to last, elementwise."""
    total = 0.0
    for row in rows:
        total = total + row
    return total


class NoisyCell(NamedTuple):
    """One noisy path: its model fields, the values that key it and its streams, and its trajectory request."""

    params: tuple            # (phi_s, phi_d, delta, Omega0sq)
    omega: float
    Delta: float
    seed: int
    base_seed: int
    record: tuple | None     # (trajectory_dt, trajectory_t) when [output] asks for its trajectory

    IDENTITY = ("omega", "Delta", "seed")   # the values that key the cell and its streams (cell_identity)
    identity = cell_identity

    @property
    def streams(self):
        return self.base_seed, (self.omega, self.Delta, self.seed)


# What noisy_cells reads of the spec: the cells' store keys hash exactly these.
READS = Reads({"integrator": ("dt", "t_end", "transient"), "observables": ("extrema_band", "cf_duration")})


def plan(spec) -> Plan:
    sweep, out = spec.sweep, spec.output
    wanted = set(out.trajectories)

    def cells(fields, grid):
        omega, Delta, seed = list(map(float, grid["omega"])), list(map(float, grid["Delta"])), list(map(int, grid["seed"]))
        traj = (out.trajectory_dt, out.trajectory_t)
        records = [traj if _wanted(wanted, *c) else None for c in zip(omega, Delta, seed)] if wanted else repeat(None)
        return cell_column(NoisyCell, fields, omega, Delta, seed, repeat(sweep.base_seed), records)

    view = READS.view(spec)
    return lane_plan(spec, study="noisy", numerics=NUMERICS_VERSION, cells=cells, reads=READS, extra={},
                     axes={"omega": sweep.omega, "Delta": sweep.Delta, "seed": np.arange(sweep.seeds)},
                     compute=noisy_cells, const=(view["integrator"], view["observables"]))


def usable(result, cell) -> bool:
    """A stored cell serves a request for its trajectory only if it was recorded with the same sampling."""
    record = cell.record
    return record is None or ("traj" in result and (result["traj_dt"], result["traj_t"]) == record)


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    ds = plan.grid.assign(statistics_variables(results, STATS)).assign(status=status_variable(results))
    ds = ds.assign(statistics_variables(results, CV_ATTRS))
    ds = ds.unstack("cell")
    label_model(ds, spec)
    ds["phi_CF"] = over_cells(spec, {"omega": ds.omega}, lambda p, c: p.phi_CF(c["omega"]))
    ds["phi_shift_theory"] = over_cells(spec, {"omega": ds.omega, "Delta": ds.Delta},
                                        lambda p, c: theory.phi_shift(p, c["omega"], c["Delta"]))
    ds["width_theory"] = over_cells(spec, {"omega": ds.omega, "Delta": ds.Delta},
                                    lambda p, c: theory.extremes_width(p, c["omega"], c["Delta"]))
    for name, col in (("gamma", 0), ("k", 1)):
        ds[name] = over_cells(spec, {"omega": ds.omega}, lambda p, c, col=col: p.linearised(c["omega"])[col])
    recorded = [(cell, r) for cell, r in zip(plan.cells, results) if cell.record is not None and "traj" in r]
    if recorded:
        n = max(len(r["traj"]) for _, r in recorded)
        arr = np.full((len(recorded), n, 3), np.nan)
        for k, (_, r) in enumerate(recorded):
            arr[k, :len(r["traj"])] = r["traj"]
        tdims = ("trajectory", "sample")
        for k, name in enumerate(("traj_t", "traj_v", "traj_phi")):
            ds[name] = xr.DataArray(arr[..., k], dims=tdims)
        ds.coords["traj_omega"] = ("trajectory", [c.omega for c, _ in recorded])
        ds.coords["traj_Delta"] = ("trajectory", [c.Delta for c, _ in recorded])
        ds.coords["traj_seed"] = ("trajectory", [c.seed for c, _ in recorded])
        for d in spec.param_dims:   # with a swept model parameter, a recorded cell is named by it too
            i = ("phi_s", "phi_d", "delta", "Omega0sq").index(d)
            ds.coords[f"traj_{d}"] = cf([c.params[i] for c, _ in recorded], ("trajectory",), *PARAM_ATTRS[d])
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band,
        "cf_duration": obs.cf_duration,
        "avalanche_criterion": obs.avalanche_criterion,
        "base_seed": spec.sweep.base_seed,
        "measured_time": spec.integrator.t_end - spec.integrator.transient,
    })
    return declare(ds, OUTPUTS, spec)


def _wanted(wanted, w, D, s):
    return any(abs(w - a) < 1e-12 and abs(D - b) < 1e-12 and s == c for a, b, c in wanted)


def estimate(spec) -> budget.Estimate:
    cells = budget.param_sets(spec) * len(spec.sweep.omega) * len(spec.sweep.Delta) * spec.sweep.seeds
    per_cell = spec.integrator.t_end / spec.integrator.dt
    samples = spec.output.trajectory_t / spec.output.trajectory_dt
    memory = cells * budget.BYTES_PER_CELL + len(spec.output.trajectories) * 2 * samples * 3 * 8 * 3
    return budget.Estimate(cells, cells * per_cell, cells * per_cell * budget.NS_PER_NOISY_STEP * 1e-9, memory,
                           steps_per_cell=per_cell, kernel_steps=((budget.lanes(cells), cells * per_cell),))


def check(spec) -> None:
    integ = spec.integrator
    if integ.transient >= integ.t_end:
        raise SpecError(spec.path, "integrator.transient",
                        f"must be < t_end ({integ.t_end:g}), got {integ.transient:g}")
    if integ.dt >= integ.t_end - integ.transient:
        raise SpecError(spec.path, "integrator.dt", "must be smaller than the measured time t_end - transient")
    S.check_stable(spec)
    samples = spec.output.trajectory_t / spec.output.trajectory_dt if spec.output is not None else 0
    if samples and spec.output.trajectories and samples > budget.MAX_SAMPLES:
        raise SpecError(spec.path, "output.trajectory_dt", f"trajectory_t / trajectory_dt = {samples:.3g} samples "
                                                           f"per trajectory; at most {budget.MAX_SAMPLES:.0e}")
    for i, cell in enumerate(spec.output.trajectories if spec.output is not None else ()):
        for k in ("omega", "Delta"):
            if not np.any(np.isclose(getattr(spec.sweep, k), getattr(cell, k), rtol=0, atol=1e-12)):
                raise SpecError(spec.path, f"output.trajectories[{i}].{k}", f"{getattr(cell, k):g} is not in sweep.{k}")
        if cell.seed >= spec.sweep.seeds:
            raise SpecError(spec.path, f"output.trajectories[{i}].seed", f"must be < seeds ({spec.sweep.seeds})")


def headline(ds) -> dict:
    """The transition by the spec's avalanching criterion N, per Delta > 0: the largest omega at which at least
    half the seeds hold N successive avalanches (analysis.transition_by_criterion)."""
    if any(d in ds.dims for d in ("phi_s", "phi_d", "delta", "Omega0sq")):
        return {}
    N = int(ds.attrs["avalanche_criterion"])
    half = (ds.longest_streak >= N).mean("seed") >= 0.5
    return {f"transition_N{N}_Delta{float(D):g}": float(ds.omega.where(half.sel(Delta=D)).max())
            for D in ds.Delta.values if D > 0}


STUDY = Study(
    name="noisy", doc="Fig. 3: noisy paths over (omega, Delta, seed), their time averages and extremes",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "integrator": (S.NoisyIntegrator, False),
              "observables": (S.Observables, False), "output": (S.Output, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, advice=step_advice, check=check, usable=usable, datasets=("fig3", "phi_shift", "shift_order"),
    cell=NoisyCell, outputs=OUTPUTS)
