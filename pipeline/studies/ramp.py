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
from ..store import cf, label_params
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
    Delta = spec.sweep.Delta
    seeds, base_seed = spec.sweep.seeds, spec.sweep.base_seed
    omegas = spec.ramp.omega
    tps = np.atleast_1d(spec.ramp.time_per_step).astype(float)
    swept_tps = np.ndim(spec.ramp.time_per_step) > 0
    grid = spec.param_grid()
    cells = [((p.phi_s, p.phi_d, p.delta, p.Omega0sq), float(D), s, float(tau), base_seed)
             for _, p in grid for tau in tps for D in Delta for s in range(seeds)]
    outs = executor.map(ramp_cell, cells, spec.integrator.dt, spec.observables, omegas,
                        label="ramp paths")
    for status, where, _ in outs:
        if status != Status.OK:
            check_status(spec, status, where)

    lead = tuple(spec.param_dims) + (("time_per_step",) if swept_tps else ())
    lead_shape = tuple(len(getattr(spec.sweep, d)) for d in spec.param_dims) + ((len(tps),) if swept_tps else ())
    arr = np.array([o[2] for o in outs]).reshape(lead_shape + (len(Delta), seeds, 2, len(omegas), len(STATS)))
    # to (lead..., direction, omega, Delta, seed, stat)
    n = len(lead_shape)
    arr = np.moveaxis(arr, (n + 2, n + 3), (n, n + 1))
    dims = (*lead, "direction", "omega", "Delta", "seed")
    data = {}
    for k, name in enumerate(STATS):
        units, long_name = STAT_ATTRS[name]
        data[name] = cf(arr[..., k], dims, units, f"{long_name}, per ramp step")
    ds = xr.Dataset(data, coords={
        "direction": xr.DataArray(list(DIRECTIONS), dims=("direction",),
                                  attrs={"units": "1", "long_name": "ramp direction (up first, then down)"}),
        "omega": cf(omegas, ("omega",), "1", "rotation rate of the ramp step"),
        "Delta": cf(Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    if swept_tps:
        ds.coords["time_per_step"] = cf(tps, ("time_per_step",), "1", "time spent at each ramp step")
    label_params(ds, spec)
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band, "cf_duration": obs.cf_duration,
        "base_seed": base_seed,
        "time_per_step": float(tps[0]) if not swept_tps else "see coordinate",
        "omega_step": float(omegas[1] - omegas[0]) if len(omegas) > 1 else 0.0,
    })
    return ds
