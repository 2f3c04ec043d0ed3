"""Noisy study (Delta >= 0, paper section 4, Fig. 3): time averages over (omega, Delta, seed).

Each cell is one path started at rest at phi_s, run for `transient` and then measured up to
`t_end`. Only the averages are stored; trajectories only for the cells [output] names.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..model import Params
from ..status import Status
from ..store import PARAM_ATTRS, cell_grid, cell_values, cf, label_model, over_cells
from ._paths import STAT_ATTRS, Path, check_status, integrator_note, streams

NUMERICS_VERSION = "noisy-siem-bridge-3"
STATS = tuple(STAT_ATTRS)


def noisy_cell(cell, integrator, observables, output):
    """Statistics (and, if asked, a trajectory) of one (params, omega, Delta, seed) path."""
    fields, omega, Delta, seed, base_seed, record = cell
    p = Params(*fields)
    gauss, unif = streams(base_seed, omega, Delta, seed)
    path = Path(p, Delta, integrator.dt, observables.extrema_band, observables.cf_duration, gauss, unif)
    level = float(p.phi_CF(omega))
    transient, t_end = integrator.transient, integrator.t_end
    where = f"at omega={omega:g}, Delta={Delta:g}, seed={seed}"
    status = path.run(omega, transient, level)
    path.reset_statistics()
    traj = None
    if record and status == Status.OK:
        n = int(output.trajectory_t / output.trajectory_dt) + 2
        traj = np.full((2 * n, 3), np.nan)   # room for the rest-phase corners between samples
        status = path.run(omega, min(t_end, transient + output.trajectory_t), level, traj, output.trajectory_dt)
    if status == Status.OK:
        status = path.run(omega, t_end, level)
    return status, where, path.statistics(), traj


def build(spec, executor) -> xr.Dataset:
    sweep = spec.sweep
    grid = cell_grid(spec, {
        "omega": cf(sweep.omega, ("omega",), "1", "dimensionless rotation rate of the drum"),
        "Delta": cf(sweep.Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(sweep.seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    wanted = set(spec.output.trajectories)
    cells = []
    for c in cell_values(grid):
        p, w, D, s = spec.params_at(c), float(c["omega"]), float(c["Delta"]), int(c["seed"])
        cells.append(((p.phi_s, p.phi_d, p.delta, p.Omega0sq), w, D, s, sweep.base_seed, _wanted(wanted, w, D, s)))
    outs = executor.map(noisy_cell, cells, spec.integrator, spec.observables, spec.output, label="paths")
    for status, where, _, _ in outs:
        if status != Status.OK:
            check_status(spec, status, where)

    ds = grid.assign({name: cf([o[2][name] for o in outs], "cell", *STAT_ATTRS[name]) for name in STATS})
    ds = ds.unstack("cell")
    label_model(ds, spec)
    ds["phi_CF"] = over_cells(spec, {"omega": ds.omega}, lambda p, c: p.phi_CF(c["omega"]))
    ds["phi_CF"].attrs.update(units="rad", long_name="continuous-flow inclination, Eq. (6)")
    recorded = [(c, o[3]) for c, o in zip(cells, outs) if o[3] is not None]
    if recorded:
        n = max(int(np.sum(np.isfinite(t[:, 0]))) for _, t in recorded)
        arr = np.stack([t[:n] for _, t in recorded])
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
        "base_seed": sweep.base_seed,
        "measured_time": spec.integrator.t_end - spec.integrator.transient,
    })
    return ds


def _wanted(wanted, w, D, s):
    return any(abs(w - a) < 1e-12 and abs(D - b) < 1e-12 and s == c for a, b, c in wanted)
