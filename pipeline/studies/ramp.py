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
from ..labels import cell_grid, cell_values, cf, label_model, status_variable
from .. import budget
from .. import spec as S
from . import Plan, Study
from ._lanes import integrator_note, statistics_variables

NUMERICS_VERSION = "ramp-lanes-3"   # 3: lockstep lanes, SFC64 streams, polynomial sin/cos
STORES_CELLS = True   # its cells go through the cell store
STATS = ("n_avalanches", "phi_mean", "stuck_fraction", "phi_max_mean", "phi_min_mean", "v_mean",
         "longest_flow")
DIRECTIONS = ("up", "down")


def ramp_cells(cells, dt, observables, omegas):
    """Results of a batch of ramp paths (lanes of one ensemble): each one's status and each statistic
    as an array (direction, omega). A path that fails keeps NaN from its failing step on."""
    from ._paths import Paths

    params = [Params(*c[0]) for c in cells]
    paths = Paths(params, [c[1] for c in cells], dt, observables.extrema_band, observables.cf_duration,
                  [(c[4], (c[1], c[2], c[3])) for c in cells])
    time_per_step = np.array([c[3] for c in cells])
    out = np.full((len(cells), len(STATS), 2, len(omegas)), np.nan)
    t = np.zeros(len(cells))
    for d, order in enumerate((range(len(omegas)), range(len(omegas) - 1, -1, -1))):
        for i in order:
            omega = float(omegas[i])
            paths.reset_statistics()
            t += time_per_step
            status = paths.run(omega, t, [float(p.phi_CF(omega)) for p in params])
            for k, stats in enumerate(paths.statistics()):
                if status[k] == Status.OK:
                    out[k, :, d, i] = [stats[name] for name in STATS]
    return [{"status": int(s), **dict(zip(STATS, o))} for s, o in zip(paths.status, out)]


def _time_per_step(spec):
    tps = np.atleast_1d(spec.ramp.time_per_step).astype(float)
    return tps, np.ndim(spec.ramp.time_per_step) > 0


def plan(spec) -> Plan:
    sweep, obs, omegas = spec.sweep, spec.observables, spec.ramp.omega
    tps, swept_tps = _time_per_step(spec)
    axes = {"time_per_step": cf(tps, ("time_per_step",), "1", "time spent at each ramp step")} if swept_tps else {}
    axes.update({
        "Delta": cf(sweep.Delta, ("Delta",), "1", "strength of the Langevin force"),
        "seed": cf(np.arange(sweep.seeds), ("seed",), "1", "realisation index (stream keyed by cell values)"),
    })
    grid = cell_grid(spec, axes)
    cells, what, labels = [], [], []
    for c in cell_values(grid):
        p = spec.params_at(c)
        fields, D, s, tau = (p.phi_s, p.phi_d, p.delta, p.Omega0sq), float(c["Delta"]), int(c["seed"]), \
            float(c.get("time_per_step", tps[0]))
        cells.append((fields, D, s, tau, sweep.base_seed))
        what.append({"study": "ramp", "numerics": NUMERICS_VERSION, "params": fields, "Delta": D, "seed": s,
                     "time_per_step": tau, "base_seed": sweep.base_seed, "omega": omegas.tolist(),
                     "integrator": {"dt": spec.integrator.dt},
                     "observables": {"extrema_band": obs.extrema_band, "cf_duration": obs.cf_duration}})
        labels.append(", ".join([*(f"{d}={c[d]:g}" for d in spec.param_dims), f"time_per_step={tau:g}",
                                 f"Delta={D:g}", f"seed={s}"]))
    return Plan(cells, what, labels, ramp_cells, (spec.integrator.dt, obs, omegas), "ramp paths", grid,
                batched=True)


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    omegas = spec.ramp.omega
    tps, swept_tps = _time_per_step(spec)
    ds = plan.grid.assign(statistics_variables(results, STATS, ("direction", "omega"), ", per ramp step"))
    ds = ds.assign(status=status_variable(results)).assign_coords({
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
        "base_seed": spec.sweep.base_seed,
        "omega_step": float(omegas[1] - omegas[0]) if len(omegas) > 1 else 0.0,
    })
    return ds


def estimate(spec) -> budget.Estimate:
    tps = np.atleast_1d(spec.ramp.time_per_step)
    cells = budget.param_sets(spec) * len(tps) * len(spec.sweep.Delta) * spec.sweep.seeds
    steps = cells / len(tps) * 2 * len(spec.ramp.omega) * float(np.sum(tps)) / spec.integrator.dt
    per_cell = 2 * len(spec.ramp.omega) * float(np.max(tps)) / spec.integrator.dt
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9,
                           cells * (budget.BYTES_PER_CELL + 2 * len(spec.ramp.omega) * 7 * 8 * 3),
                           steps_per_cell=per_cell, steps_key="ramp.time_per_step")


STUDY = Study(
    name="ramp", doc="Fig. 4: staircase ramps of omega up and down, statistics per step",
    sections={"model": (S.Model, False), "sweep": (S.RampSweep, False), "ramp": (S.Ramp, True),
              "integrator": (S.RampIntegrator, False), "observables": (S.Observables, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, check=S.check_stable, datasets=("ramp", "ramp_rate"))
