"""Noisy study (Delta >= 0, paper section 4, Fig. 3): time averages over (omega, Delta, seed).

Each cell is one path started at rest at phi_s, run for `transient` and then measured up to
`t_end` in one kernel call; the cells of a task run together, as the lanes of one lockstep ensemble.
Only the averages are stored, and the trajectory of the cells [output] names, sampled during that
same call: asking for a trajectory does not change a cell's numbers.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..model import Params
from ..store import PARAM_ATTRS, cell_grid, cell_values, cf, label_model, over_cells, status_variable
from . import Plan
from ._paths import STAT_ATTRS, Paths, integrator_note, statistics_variables

NUMERICS_VERSION = "noisy-lanes-5"   # 5: lockstep lanes, SFC64 streams, polynomial sin/cos (4: one trajectory run)
STORES_CELLS = True   # its cells go through the cell store
STATS = tuple(STAT_ATTRS)


def noisy_cells(cells, integrator, observables):
    """Results of a batch of (params, omega, Delta, seed) paths, advanced together as lanes of one ensemble:
    status, statistics, and the trajectory where asked. A cell's result does not depend on the batch.

    cell = (model fields, omega, Delta, seed, base_seed, record), record None or (trajectory_dt, trajectory_t).
    """
    params = [Params(*c[0]) for c in cells]
    omega = np.array([c[1] for c in cells])
    paths = Paths(params, [c[2] for c in cells], integrator.dt, observables.extrema_band, observables.cf_duration,
                  [(c[4], (c[1], c[2], c[3])) for c in cells])
    level = np.array([float(p.phi_CF(w)) for p, w in zip(params, omega)])
    transient, t_end = integrator.transient, integrator.t_end
    paths.run(omega, transient, level)
    paths.reset_statistics()
    recorded = [i for i, c in enumerate(cells) if c[5] is not None]
    traj = None
    if recorded:
        trajectory_dt, trajectory_t = cells[recorded[0]][5]
        n = int(trajectory_t / trajectory_dt) + 2
        traj = paths.record(recorded, 2 * n, trajectory_dt)   # room for the rest-phase corners between samples
    status = paths.run(omega, t_end, level)
    results = [{"status": int(s), **stats} for s, stats in zip(status, paths.statistics())]
    for row, i in enumerate(recorded):
        trajectory_dt, trajectory_t = cells[i][5]
        tr = traj[row]
        # The window, and the first sample past its end: a rest phase may span the end, with its corner after it.
        inside = int(np.sum(tr[:, 0] <= transient + trajectory_t + 1e-9 * t_end))
        results[i].update(traj=tr[:inside + 1][np.isfinite(tr[:inside + 1, 0])], traj_dt=trajectory_dt,
                          traj_t=trajectory_t)
    return results


def plan(spec) -> Plan:
    sweep, integ, obs, out = spec.sweep, spec.integrator, spec.observables, spec.output
    grid = cell_grid(spec, {
        "omega": cf(sweep.omega, ("omega",), "1", "dimensionless rotation rate of the drum"),
        "Delta": cf(sweep.Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(sweep.seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    wanted = set(out.trajectories)
    cells, what, labels = [], [], []
    for c in cell_values(grid):
        p, w, D, s = spec.params_at(c), float(c["omega"]), float(c["Delta"]), int(c["seed"])
        fields = (p.phi_s, p.phi_d, p.delta, p.Omega0sq)
        record = (out.trajectory_dt, out.trajectory_t) if _wanted(wanted, w, D, s) else None
        cells.append((fields, w, D, s, sweep.base_seed, record))
        what.append({"study": "noisy", "numerics": NUMERICS_VERSION, "params": fields, "omega": w, "Delta": D,
                     "seed": s, "base_seed": sweep.base_seed,
                     "integrator": {"dt": integ.dt, "t_end": integ.t_end, "transient": integ.transient},
                     "observables": {"extrema_band": obs.extrema_band, "cf_duration": obs.cf_duration}})
        labels.append(", ".join([*(f"{d}={c[d]:g}" for d in spec.param_dims), f"omega={w:g}", f"Delta={D:g}",
                                 f"seed={s}"]))
    return Plan(cells, what, labels, noisy_cells, (integ, obs), "paths", grid, batched=True)


def usable(result, cell) -> bool:
    """A stored cell serves a request for its trajectory only if it was recorded with the same sampling."""
    record = cell[-1]
    return record is None or ("traj" in result and (result["traj_dt"], result["traj_t"]) == record)


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    ds = plan.grid.assign(statistics_variables(results, STATS)).assign(status=status_variable(results))
    ds = ds.unstack("cell")
    label_model(ds, spec)
    ds["phi_CF"] = over_cells(spec, {"omega": ds.omega}, lambda p, c: p.phi_CF(c["omega"]))
    ds["phi_CF"].attrs.update(units="rad", long_name="continuous-flow inclination, Eq. (6)")
    recorded = [(cell, r) for cell, r in zip(plan.cells, results) if cell[-1] is not None and "traj" in r]
    if recorded:
        n = max(len(r["traj"]) for _, r in recorded)
        arr = np.full((len(recorded), n, 3), np.nan)
        for k, (_, r) in enumerate(recorded):
            arr[k, :len(r["traj"])] = r["traj"]
        tdims = ("trajectory", "sample")
        ds["traj_t"] = cf(arr[..., 0], tdims, "1", "time of the trajectory sample")
        ds["traj_v"] = cf(arr[..., 1], tdims, "1", "surface velocity v")
        ds["traj_phi"] = cf(arr[..., 2], tdims, "rad", "inclination phi")
        ds.coords["traj_omega"] = cf([c[1] for c, _ in recorded], ("trajectory",), "1", "omega of the trajectory")
        ds.coords["traj_Delta"] = cf([c[2] for c, _ in recorded], ("trajectory",), "1", "Delta of the trajectory")
        ds.coords["traj_seed"] = cf([c[3] for c, _ in recorded], ("trajectory",), "1", "seed of the trajectory")
        for d in spec.param_dims:   # with a swept model parameter, a recorded cell is named by it too
            i = ("phi_s", "phi_d", "delta", "Omega0sq").index(d)
            ds.coords[f"traj_{d}"] = cf([c[0][i] for c, _ in recorded], ("trajectory",), *PARAM_ATTRS[d])
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band,
        "cf_duration": obs.cf_duration,
        "avalanche_criterion": obs.avalanche_criterion,
        "base_seed": spec.sweep.base_seed,
        "measured_time": spec.integrator.t_end - spec.integrator.transient,
    })
    return ds


def _wanted(wanted, w, D, s):
    return any(abs(w - a) < 1e-12 and abs(D - b) < 1e-12 and s == c for a, b, c in wanted)
