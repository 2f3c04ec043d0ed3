"""Hysteresis ramps (paper section 4, last paragraph): omega raised step by step, then lowered again.

One path per (Delta, seed[, time_per_step]): it starts from rest at phi_s, spends `time_per_step`
at each [ramp].omega going up, then continues from its final state through the same values going
down. Statistics are per step (no transient: the path is continued, which is the point of a ramp).
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..model import Params
from ..status import Status
from ..store import cell_grid, cell_values, cf, label_model
from ._paths import STAT_ATTRS, Path, check_status, integrator_note, streams

NUMERICS_VERSION = "ramp-siem-bridge-2"
STATS = ("n_avalanches", "phi_mean", "stuck_fraction", "phi_max_mean", "phi_min_mean", "v_mean",
         "longest_flow")
DIRECTIONS = ("up", "down")


def ramp_cell(cell, dt, observables, omegas):
    """Per-step statistics of one ramp path: array (direction, omega, stat)."""
    fields, Delta, seed, time_per_step, base_seed = cell
    p = Params(*fields)
    gauss, unif = streams(base_seed, Delta, seed, time_per_step)
    path = Path(p, Delta, dt, observables.extrema_band, observables.cf_duration, gauss, unif)
    out = np.full((2, len(omegas), len(STATS)), np.nan)
    t = 0.0
    for d, order in enumerate((range(len(omegas)), range(len(omegas) - 1, -1, -1))):
        for i in order:
            omega = float(omegas[i])
            path.reset_statistics()
            t += time_per_step
            status = path.run(omega, t, float(p.phi_CF(omega)))
            if status != Status.OK:
                return status, f"at omega={omega:g} ({DIRECTIONS[d]}), Delta={Delta:g}, seed={seed}", out
            stats = path.statistics()
            out[d, i] = [stats[k] for k in STATS]
    return Status.OK, "", out


def build(spec, executor) -> xr.Dataset:
    sweep, omegas = spec.sweep, spec.ramp.omega
    tps = np.atleast_1d(spec.ramp.time_per_step).astype(float)
    swept_tps = np.ndim(spec.ramp.time_per_step) > 0
    axes = {"time_per_step": cf(tps, ("time_per_step",), "1", "time spent at each ramp step")} if swept_tps else {}
    axes.update({
        "Delta": cf(sweep.Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(sweep.seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    grid = cell_grid(spec, axes)
    cells = []
    for c in cell_values(grid):
        p = spec.params_at(c)
        cells.append(((p.phi_s, p.phi_d, p.delta, p.Omega0sq), float(c["Delta"]), int(c["seed"]),
                      float(c.get("time_per_step", tps[0])), sweep.base_seed))
    outs = executor.map(ramp_cell, cells, spec.integrator.dt, spec.observables, omegas, label="ramp paths")
    for status, where, _ in outs:
        if status != Status.OK:
            check_status(spec, status, where)

    arr = np.array([o[2] for o in outs])   # (cell, direction, omega, stat)
    dims = ("cell", "direction", "omega")
    ds = grid.assign({name: cf(arr[..., k], dims, STAT_ATTRS[name][0], f"{STAT_ATTRS[name][1]}, per ramp step")
                      for k, name in enumerate(STATS)})
    ds = ds.assign_coords({
        "direction": xr.DataArray(list(DIRECTIONS), dims=("direction",),
                                  attrs={"units": "1", "long_name": "ramp direction (up first, then down)"}),
        "omega": cf(omegas, ("omega",), "1", "rotation rate of the ramp step"),
    }).unstack("cell")
    lead = (*spec.param_dims, *(("time_per_step",) if swept_tps else ()))
    ds = ds.transpose(*lead, "direction", "omega", "Delta", "seed")
    if not swept_tps:
        ds.coords["time_per_step"] = cf(float(tps[0]), (), "1", "time spent at each ramp step")
    label_model(ds, spec)
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band, "cf_duration": obs.cf_duration,
        "base_seed": sweep.base_seed,
        "omega_step": float(omegas[1] - omegas[0]) if len(omegas) > 1 else 0.0,
    })
    return ds
