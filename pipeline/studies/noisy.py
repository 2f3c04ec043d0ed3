"""Noisy study (Delta >= 0, paper section 4, Fig. 3): time averages over (omega, Delta, seed).

Each cell is one path started at rest at phi_s, run for `transient` and then measured up to
`t_end` in one kernel call. Only the averages are stored, and the trajectory of the cells [output]
names, sampled during that same call: asking for a trajectory does not change a cell's numbers.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..model import Params
from ..status import Status
from ..store import PARAM_ATTRS, cell_grid, cell_values, cf, label_model, over_cells, status_variable
from . import Plan
from ._paths import STAT_ATTRS, Path, integrator_note, statistics_variables, streams

NUMERICS_VERSION = "noisy-siem-bridge-4"   # 4: a recorded trajectory no longer splits the measured run
STORES_CELLS = True   # its cells go through the cell store
STATS = tuple(STAT_ATTRS)


def noisy_cell(cell, integrator, observables):
    """Result of one (params, omega, Delta, seed) path: status, statistics, and the trajectory if asked.

    cell = (model fields, omega, Delta, seed, base_seed, record), record None or (trajectory_dt, trajectory_t).
    """
    fields, omega, Delta, seed, base_seed, record = cell
    p = Params(*fields)
    gauss, unif = streams(base_seed, omega, Delta, seed)
    path = Path(p, Delta, integrator.dt, observables.extrema_band, observables.cf_duration, gauss, unif)
    level = float(p.phi_CF(omega))
    transient, t_end = integrator.transient, integrator.t_end
    status = path.run(omega, transient, level)
    path.reset_statistics()
    traj, trajectory_dt = None, 1.0
    if record:
        trajectory_dt, trajectory_t = record
        n = int(trajectory_t / trajectory_dt) + 2
        traj = np.full((2 * n, 3), np.nan)   # room for the rest-phase corners between samples
    if status == Status.OK:
        status = path.run(omega, t_end, level, traj, trajectory_dt)
    result = {"status": int(status), **path.statistics()}
    if record:
        # The window, and the first sample past its end: a rest phase may span the end, with its corner after it.
        inside = int(np.sum(traj[:, 0] <= transient + trajectory_t + 1e-9 * t_end))
        result.update(traj=traj[:inside + 1][np.isfinite(traj[:inside + 1, 0])], traj_dt=trajectory_dt,
                      traj_t=trajectory_t)
    return result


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
    return Plan(cells, what, labels, noisy_cell, (integ, obs), "paths", grid)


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
