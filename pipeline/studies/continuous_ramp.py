"""Continuous ramp: the deterministic up-ramp omega(t) = omega0 + epsilon t, integrated with RK4.

Issue 12's loose end: the stepped ramps (the ramp study) switch below omega_T. Here the switching
point is the omega of the last stop, as a function of the ramp rate epsilon; its gap to omega_T is
fitted as a power of epsilon.
"""
from __future__ import annotations

import math

import numpy as np
import xarray as xr

from ..observables import observed_order
from ..status import Status
from ..labels import COUNT_ENCODING, Variable, declare, label_model, status_output, status_variable
from .. import budget
from .. import spec as S
from ..errors import SpecError
from . import Plan, Study
from .deterministic import omega_T_of_sweep, rk4_config

NUMERICS_VERSION = "continuous-ramp-rk4-1"
STORES_CELLS = False   # a few cells, each a single deterministic path


OUTPUTS = {
    "switch_omega": Variable(("epsilon",), "1", "up-ramp switching point: omega at the last stop"),
    "gap": Variable(("epsilon",), "1", "omega_T minus the switching point"),
    "avalanches": Variable(("epsilon",), "1", "stops on the ramp", encoding=COUNT_ENCODING),
    "omega_T": Variable((), "1", "transition rotation rate (RK4, the same step)"),
    "status": status_output(("epsilon",)),
    "epsilon": Variable(("epsilon",), "1", "ramp rate d(omega)/dt"),   # its coordinate
}


def ramp_cell(cell, omega0, omega_max, dt, t_max) -> dict:
    from .. import kernels as K

    coefficients, eps = cell
    out = K.ramp_switch(coefficients, omega0, eps, rk4_config(dt, t_max), omega_max)
    return {"status": int(out.status), "switch_omega": out.switch_omega, "avalanches": float(out.avalanches)}


def plan(spec) -> Plan:
    p, ramp = spec.param_grid()[0][1], spec.ramp
    cells = [(p.coefficients(), float(e)) for e in ramp.epsilon]
    labels = [f"epsilon={e:g}" for _, e in cells]
    return Plan(cells, [None] * len(cells), labels, ramp_cell,
                (ramp.omega0, ramp.omega_max, spec.integrator.dt, spec.integrator.t_max), "ramps")


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    p, dt = spec.param_grid()[0][1], spec.integrator.dt
    grid = np.linspace(spec.ramp.omega0, spec.ramp.omega_max, 20)
    _, omega_T = omega_T_of_sweep(p.coefficients(), grid, rk4_config(dt, spec.integrator.t_max))
    ok = np.array([r["status"] == Status.OK for r in results])
    switch = np.where(ok, [r["switch_omega"] for r in results], np.nan)
    eps = np.asarray(spec.ramp.epsilon, float)
    gap = omega_T - switch
    power = observed_order(eps, gap)
    ds = xr.Dataset({
        "switch_omega": ("epsilon", switch),
        "gap": ("epsilon", gap),
        "avalanches": ("epsilon", np.where(ok, [r["avalanches"] for r in results], np.nan)),
        "omega_T": ((), omega_T),
        "status": status_variable(results).rename({"cell": "epsilon"}),
    }, coords={"epsilon": ("epsilon", eps)})
    label_model(ds, spec)
    ds.attrs.update({"integrator": f"RK4, dt={dt:g}, stops located on the step length",
                     "omega0": spec.ramp.omega0, "omega_max": spec.ramp.omega_max})
    declare(ds, OUTPUTS, spec)
    if math.isfinite(power):
        ds["gap"].attrs["fitted_power"] = power
    return ds


def estimate(spec) -> budget.Estimate:
    """The ramp runs up to omega_T, (omega_T - omega0) / epsilon in time."""
    cells = len(spec.ramp.epsilon)
    steps = float(np.sum(np.minimum(spec.integrator.t_max, spec.ramp.omega_max / spec.ramp.epsilon))) \
        / spec.integrator.dt
    # The slowest ramp runs alone at the end (rates span decades): its steps are priced as on one worker.
    longest = float(np.max(np.minimum(spec.integrator.t_max, spec.ramp.omega_max / spec.ramp.epsilon))) \
        / spec.integrator.dt
    return budget.Estimate(cells, steps, steps * budget.NS_PER_RK4_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           kernel_steps=(("ramp", steps - longest), ("ramp", longest, "serial")))


def check(spec) -> None:
    if spec.param_dims:
        raise SpecError(spec.path, f"sweep.{spec.param_dims[0]}", "the continuous ramp takes one parameter set")
    if spec.ramp.omega0 >= spec.ramp.omega_max:
        raise SpecError(spec.path, "ramp.omega0", f"must be below omega_max ({spec.ramp.omega_max:g})")
    stable = S.rk4_stable_dt(spec.param_grid()[0][1], spec.ramp.omega_max)
    if spec.integrator.dt > stable:
        raise SpecError(spec.path, "integrator.dt", f"dt={spec.integrator.dt:g} cannot be stable: the largest stable "
                                                    f"step is {S.round_down(stable):g} here")


def headline(ds) -> dict:
    """The fitted power of omega_T - switch point against the ramp rate."""
    power = ds.gap.attrs.get("fitted_power")
    return {"gap_power": float(power)} if power is not None else {}


STUDY = Study(
    name="continuous_ramp", doc="a deterministic up-ramp omega(t) = omega0 + epsilon t, and its switch point",
    sections={"model": (S.Model, False), "sweep": (S.ModelAxes, False), "ramp": (S.ContinuousRamp, True),
              "integrator": (S.ContinuousRampIntegrator, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("ramp_continuous",), outputs=OUTPUTS)
