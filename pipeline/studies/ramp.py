"""Hysteresis ramps (paper section 4, last paragraph): omega raised step by step, then lowered again.

One path per (Delta, seed[, time_per_step]): it starts from rest at phi_s, spends `time_per_step`
at each [ramp].omega going up, then continues from its final state through the same values going
down. Statistics are per step (no transient: the path is continued, which is the point of a ramp).
"""
from __future__ import annotations

from itertools import repeat
from typing import NamedTuple

import numpy as np
import xarray as xr

from ..model import Params
from ..status import Status
from ..labels import Variable, declare, label_model, status_output, status_variable
from .. import budget
from .. import spec as S
from . import Plan, Study
from ._lanes import Reads, cell_column, cell_identity, integrator_note, lane_plan, stat_outputs, statistics_variables, step_advice

NUMERICS_VERSION = "ramp-lanes-4"   # 4: range axes at their decimal values (spec FORMAT_VERSION 4): a range's
# omegas, and with them the streams, changed; the kernel did not. 3: lockstep lanes, SFC64 streams, polynomial sin/cos
STORES_CELLS = True   # its cells go through the cell store
STATS = ("n_avalanches", "phi_mean", "stuck_fraction", "phi_max_mean", "phi_min_mean", "v_mean",
         "longest_flow")
DIRECTIONS = ("up", "down")
OUTPUTS = {**stat_outputs(STATS, ("(time_per_step)", "direction", "omega", "Delta", "seed"), ", per ramp step"),
           "status": status_output(("(time_per_step)", "Delta", "seed")),
           # coordinates of its own (the cell axes are _lanes.AXIS_ATTRS')
           "direction": Variable(("direction",), "1", "ramp direction (up first, then down)"),
           "omega": Variable(("omega",), "1", "rotation rate of the ramp step"),
           "time_per_step": Variable(("(time_per_step)",), "1", "time spent at each ramp step")}


def ramp_cells(cells, dt, observables, omegas):
    """Results of a batch of ramp paths (lanes of one ensemble): each one's status and each statistic
    as an array (direction, omega). A path that fails keeps NaN from its failing step on."""
    from ._paths import Paths

    params = [Params(*c.params) for c in cells]
    paths = Paths(params, [c.Delta for c in cells], dt, observables.extrema_band, observables.cf_duration,
                  [c.streams for c in cells])
    time_per_step = np.array([c.time_per_step for c in cells])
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


class RampCell(NamedTuple):
    """One ramp path: its model fields and the values that key it and its streams."""

    params: tuple            # (phi_s, phi_d, delta, Omega0sq)
    Delta: float
    seed: int
    time_per_step: float
    base_seed: int

    IDENTITY = ("Delta", "seed", "time_per_step")   # the values that key the cell and its streams (cell_identity)
    identity = cell_identity

    @property
    def streams(self):
        return self.base_seed, (self.Delta, self.seed, self.time_per_step)


READS = Reads({"integrator": ("dt",), "observables": ("extrema_band", "cf_duration")})


def plan(spec) -> Plan:
    sweep, omegas = spec.sweep, spec.ramp.omega
    tps, swept_tps = _time_per_step(spec)
    axes = {"time_per_step": xr.DataArray(tps, dims=("time_per_step",))} if swept_tps else {}
    axes.update({"Delta": sweep.Delta, "seed": np.arange(sweep.seeds)})

    def cells(fields, grid):
        return cell_column(RampCell, fields, map(float, grid["Delta"]), map(int, grid["seed"]),
                           map(float, grid.get("time_per_step", repeat(tps[0], len(fields)))), repeat(sweep.base_seed))

    view = READS.view(spec)
    return lane_plan(spec, study="ramp", numerics=NUMERICS_VERSION, cells=cells, reads=READS,
                     extra={"omega": omegas.tolist()}, axes=axes, compute=ramp_cells,
                     const=(view["integrator"].dt, view["observables"], omegas), label="ramp paths")


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    omegas = spec.ramp.omega
    tps, swept_tps = _time_per_step(spec)
    ds = plan.grid.assign(statistics_variables(results, STATS, ("direction", "omega")))
    ds = ds.assign(status=status_variable(results)).assign_coords({
        "direction": xr.DataArray(list(DIRECTIONS), dims=("direction",)),
        "omega": xr.DataArray(omegas, dims=("omega",)),
    }).unstack("cell")
    lead = (*spec.param_dims, *(("time_per_step",) if swept_tps else ()))
    ds = ds.transpose(*lead, "direction", "omega", "Delta", "seed")
    if not swept_tps:
        ds.coords["time_per_step"] = float(tps[0])
    label_model(ds, spec)
    obs = spec.observables
    ds.attrs.update({
        "integrator": integrator_note(spec.integrator.dt),
        "extrema_band": obs.extrema_band, "cf_duration": obs.cf_duration,
        "base_seed": spec.sweep.base_seed,
        "omega_step": float(omegas[1] - omegas[0]) if len(omegas) > 1 else 0.0,
    })
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    tps = np.atleast_1d(spec.ramp.time_per_step)
    cells = budget.param_sets(spec) * len(tps) * len(spec.sweep.Delta) * spec.sweep.seeds
    steps = cells / len(tps) * 2 * len(spec.ramp.omega) * float(np.sum(tps)) / spec.integrator.dt
    per_cell = 2 * len(spec.ramp.omega) * float(np.max(tps)) / spec.integrator.dt
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9,
                           cells * (budget.BYTES_PER_CELL + 2 * len(spec.ramp.omega) * 7 * 8 * 3),
                           steps_per_cell=per_cell, steps_key="ramp.time_per_step",
                           # Lockstep lanes run until their task's longest path ends: price every lane as the
                           # longest (ramp_rate: time_per_step from 1 to 200 in one task).
                           kernel_steps=((budget.lanes(cells), cells * per_cell),))


def headline(ds) -> dict:
    """The up-ramp switch point, mean over seeds, per Delta: the largest ramp omega whose step holds a stop."""
    if any(d in ds.dims for d in ("phi_s", "phi_d", "delta", "Omega0sq", "time_per_step")):
        return {}
    up = ds.omega.where(ds.n_avalanches.sel(direction="up") >= 1).max("omega").mean("seed")
    return {f"switch_up_Delta{float(D):g}": float(up.sel(Delta=D)) for D in ds.Delta.values}


STUDY = Study(
    name="ramp", doc="Fig. 4: staircase ramps of omega up and down, statistics per step",
    sections={"model": (S.Model, False), "sweep": (S.RampSweep, False), "ramp": (S.Ramp, True),
              "integrator": (S.RampIntegrator, False), "observables": (S.Observables, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, advice=step_advice, check=S.check_stable, datasets=("ramp", "ramp_rate"), cell=RampCell,
    outputs=OUTPUTS)
