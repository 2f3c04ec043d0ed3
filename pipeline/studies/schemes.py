"""Schemes study: omega_T against the step for each deterministic integrator (paper section 3, Fig. 2).

Where does the paper's omega_T ~ 0.35 come from? The printed model gives 0.2271 with RK4, converged.
A paper of its era may have integrated with explicit Euler at a coarse step; this study puts every
scheme on a step ladder. Each cell is one (scheme, dt): the omega sweep of the deterministic study at
that step, and the root of v_min(omega) found from its sign change (observables.transition_point).
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..schemes import BY_NAME
from ..labels import Variable, declare, label_model, status_output, status_variable
from .. import budget
from .. import spec as S
from . import Plan, Study
from .deterministic import OMEGA_T_XTOL, omega_T_of_sweep, rk4_config

NUMERICS_VERSION = "schemes-2"   # 2: range axes at their decimal values (spec FORMAT_VERSION 4): the omega grid
# that brackets each root moved by an ulp here and there; the kernels did not change
STORES_CELLS = False   # a cell is a few deterministic sweeps, cheaper than a run's bookkeeping


OUTPUTS = {
    "omega_T": Variable(("scheme", "dt"), "1", "transition rotation rate to continuous flow",
                        {"comment": f"root of v_min(omega), tolerance {OMEGA_T_XTOL:g}; NaN: none, or a failed run"}),
    "status": status_output(("scheme", "dt")),
    "scheme": Variable(("scheme",), "1", "deterministic integrator"),   # its coordinates
    "dt": Variable(("dt",), "1", "time step"),
}


def scheme_cell(cell, omega, t_max) -> dict:
    """omega_T of one (coefficients, scheme, dt), or a failure status."""
    coefficients, scheme, dt = cell
    status, omega_T = omega_T_of_sweep(coefficients, omega, rk4_config(dt, t_max, scheme))
    return {"status": status, "omega_T": omega_T}


def plan(spec) -> Plan:
    p = spec.param_grid()[0][1]
    integ = spec.integrator
    cells = [(p.coefficients(), s, float(dt)) for s in integ.schemes for dt in integ.dt]
    labels = [f"scheme={s}, dt={dt:g}" for _, s, dt in cells]
    return Plan(cells, [None] * len(cells), labels, scheme_cell, (spec.sweep.omega, integ.t_max), "schemes x dt")


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    integ = spec.integrator
    shape = (len(integ.schemes), len(integ.dt))
    ds = xr.Dataset(
        {"omega_T": (("scheme", "dt"), np.array([r["omega_T"] for r in results]).reshape(shape))},
        coords={"scheme": ("scheme", list(integ.schemes)), "dt": ("dt", np.asarray(integ.dt, float))})
    ds["status"] = (("scheme", "dt"), status_variable(results).values.reshape(shape))
    label_model(ds, spec)
    ds.attrs["integrator"] = "; ".join(f"{s}: {BY_NAME[s].summary} (order {BY_NAME[s].order:g})" for s in integ.schemes)
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    """A sweep over omega, then ~40 root iterations, per (scheme, dt)."""
    params, integ = budget.param_sets(spec), spec.integrator
    cells = params * len(integ.schemes) * len(integ.dt)
    steps = params * len(integ.schemes) * (len(spec.sweep.omega) + 40) * float(np.sum(min(integ.t_max, 100.0) / integ.dt))
    return budget.Estimate(cells, steps, steps * budget.NS_PER_RK4_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           kernel_steps=(("rk4", steps),))


def check(spec) -> None:
    for name in spec.integrator.schemes:
        S.check_deterministic_step(spec, name, float(np.max(spec.integrator.dt)), "integrator.dt")


def headline(ds) -> dict:
    """omega_T of each scheme at its smallest step."""
    if ds.omega_T.ndim != 2:
        return {}
    smallest = ds.omega_T.sel(dt=ds.dt.min())
    return {f"omega_T_{s}_dt{float(ds.dt.min()):g}": float(smallest.sel(scheme=s)) for s in ds.scheme.values}


STUDY = Study(
    name="schemes", doc="omega_T against the step of each deterministic integrator",
    sections={"model": (S.Model, False), "sweep": (S.DeterministicSweep, False),
              "integrator": (S.SchemesIntegrator, True)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("omega_T_scheme",), outputs=OUTPUTS)
