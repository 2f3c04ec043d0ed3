"""Noisy study (Delta >= 0, paper section 4, Fig. 3): time averages over (omega, Delta, seed).

Each cell is one path started at rest at phi_s, run for `transient` and then measured up to
`t_end`. Only the averages are stored; trajectories only for the cells [output] names.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..model import Params
from ..status import Status
from ..store import cf, label_params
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
    omega, Delta = spec.sweep.omega, spec.sweep.Delta
    seeds, base_seed = spec.sweep.seeds, spec.sweep.base_seed
    grid = spec.param_grid()
    wanted = set(spec.output.trajectories)
    cells = [((p.phi_s, p.phi_d, p.delta, p.Omega0sq), float(w), float(D), s, base_seed,
              _wanted(wanted, w, D, s))
             for _, p in grid for w in omega for D in Delta for s in range(seeds)]
    outs = executor.map(noisy_cell, cells, spec.integrator, spec.observables, spec.output, label="paths")
    for status, where, _, _ in outs:
        if status != Status.OK:
            check_status(spec, status, where)

    dims = (*spec.param_dims, "omega", "Delta", "seed")
    shape = tuple(len(getattr(spec.sweep, d)) for d in spec.param_dims) + (len(omega), len(Delta), seeds)
    data = {}
    for name in STATS:
        units, long_name = STAT_ATTRS[name]
        values = np.array([o[2][name] for o in outs]).reshape(shape)
        data[name] = cf(values, dims, units, long_name)
    ds = xr.Dataset(data, coords={
        "omega": cf(omega, ("omega",), "1", "dimensionless rotation rate of the drum"),
        "Delta": cf(Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    label_params(ds, spec)
    ds["phi_CF"] = cf(np.array([p.phi_CF(omega) for _, p in grid]).reshape(shape[:-2]),
                      (*spec.param_dims, "omega"), "rad", "continuous-flow inclination, Eq. (6)")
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
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band,
        "cf_duration": obs.cf_duration,
        "avalanche_criterion": obs.avalanche_criterion,
        "base_seed": base_seed,
        "measured_time": spec.integrator.t_end - spec.integrator.transient,
    })
    return ds


def _wanted(wanted, w, D, s):
    return any(abs(w - a) < 1e-12 and abs(D - b) < 1e-12 and s == c for a, b, c in wanted)
