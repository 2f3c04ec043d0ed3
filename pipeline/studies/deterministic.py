"""Deterministic study (Delta = 0, paper section 3): Figs. 1 and 2 and omega_T.

Per (model parameters, omega) cell one avalanche from (0, phi_s) is integrated (kernels.avalanche);
the stick-slip cycle is periodic, so one avalanche and the analytic rigid rotation
T_rpr = (phi_s - phi_r)/omega describe it entirely. No seed or Delta dimension: nothing is random.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from ..model import PHI_BOUND
from ..observables import REGIME_FLAGS, rigid_rotation_time, transition_point
from ..schemes import BY_NAME
from ..status import Status
from ..labels import Variable, cell_grid, cell_values, cf, declare, label_model, status_output, status_variable
from .. import budget
from .. import spec as S
from . import Plan, Study

if TYPE_CHECKING:   # the kernels are imported where a cell is computed: declarations stay light
    from .. import kernels as K

NUMERICS_VERSION = "deterministic-rk4-1"
STORES_CELLS = False   # a cell costs less than storing it
FP_TOL = 1e-7           # radius of the fixed-point ball that ends an overdamped approach
OMEGA_T_XTOL = 1e-10    # root-finding tolerance on omega_T (well below its step error)


def rk4_config(dt, t_max, scheme="rk4") -> K.RK4Config:
    """The kernel's configuration for a scheme named in schemes.DETERMINISTIC (default RK4)."""
    from .. import kernels as K
    from ..schemes import SchemeCode

    return K.RK4Config(dt, t_max, FP_TOL, PHI_BOUND, int(SchemeCode[scheme.upper()]))


def avalanche_cell(cell, cfg: K.RK4Config) -> K.Avalanche:
    """One avalanche of a (model.Coefficients, omega) cell."""
    from .. import kernels as K

    coefficients, omega = cell
    return K.avalanche(coefficients, omega, cfg)


def omega_T_cell(cell, cfg: K.RK4Config):
    """omega_T for one parameter set, from the sweep's criterion values (cell = coefficients, omega, v_min)."""
    coefficients, omega, v_min = cell

    def criterion(w):
        out = avalanche_cell((coefficients, w), cfg)
        return out.v_min if out.status == Status.OK else np.nan

    return transition_point(criterion, omega, v_min, xtol=OMEGA_T_XTOL)


def omega_T_of_sweep(coefficients, omega, cfg: K.RK4Config) -> tuple[int, float]:
    """(status, omega_T) for one parameter set: the avalanches of the grid `omega`, then the root of v_min
    from their sign change. A failed avalanche anywhere gives its status and NaN."""
    outs = [avalanche_cell((coefficients, float(w)), cfg) for w in omega]
    bad = [o.status for o in outs if o.status != Status.OK]
    if bad:
        return int(bad[0]), np.nan
    v_min = np.array([o.v_min for o in outs])
    return int(Status.OK), float(omega_T_cell((coefficients, np.asarray(omega, float), v_min), cfg))


def avalanche_result(cell, cfg: K.RK4Config) -> dict:
    """One avalanche as a result dict (the form the orchestration stores and assemble reads)."""
    return avalanche_cell(cell, cfg)._asdict()


OMEGA = ("1", "dimensionless rotation rate of the drum")
OUTPUTS = {
    "T_av": Variable(("omega",), "1", "avalanche duration", {"comment": "time in units of 1/sqrt(g a)"}),
    "T_rpr": Variable(("omega",), "1", "duration of the rigid pile rotation"),
    "T": Variable(("omega",), "1", "period of the stick-slip cycle, T_av + T_rpr"),
    "phi_r": Variable(("omega",), "rad", "minimum angle of repose (angle where the avalanche stops)"),
    "phi_max": Variable(("omega",), "rad", "maximum inclination during an avalanche"),
    "phi_min": Variable(("omega",), "rad", "minimum inclination during an avalanche"),
    "phi_CF": Variable(("omega",), "rad", "continuous-flow inclination, Eq. (6)"),
    "regime": Variable(("omega",), "1", "flow regime from rest at phi_s (continuous where the cell failed)",
                       {"flag_values": np.array(list(REGIME_FLAGS.values()), dtype=np.int8),
                        "flag_meanings": " ".join(REGIME_FLAGS)}),
    "v_min": Variable(("omega",), "1", "first minimum of v with chi = 1 (omega_T criterion: < 0 stops)",
                      {"comment": "velocity in units of sqrt(g/a)"}),
    "phi_peak": Variable(("omega",), "rad", "largest inclination on the path from rest at phi_s",
                         {"comment": "above pi/2 the start-up transient of a fast drum leaves the physical domain; "
                                     "regime, phi_CF and the stick-slip observables are unaffected"}),
    "status": status_output(("omega",)),
    "omega_T": Variable((), "1", "transition rotation rate to continuous flow",
                        {"comment": f"root of v_min(omega), tolerance {OMEGA_T_XTOL:g}; NaN: no transition"}),
}


def plan(spec) -> Plan:
    grid = cell_grid(spec, {"omega": cf(spec.sweep.omega, ("omega",), *OMEGA)})
    cells = [(spec.params_at(c).coefficients(), float(c["omega"])) for c in cell_values(grid)]
    labels = [", ".join([*(f"{d}={c[d]:g}" for d in spec.param_dims), f"omega={c['omega']:g}"])
              for c in cell_values(grid)]
    # Not stored: computing a cell costs about as much as storing it (120 vs 123 us, docs/benchmarks.md).
    cfg = rk4_config(spec.integrator.dt, spec.integrator.t_max, spec.integrator.scheme)
    return Plan(cells, [None] * len(cells), labels, avalanche_result, (cfg,), "avalanches", grid)


def assemble(spec, plan: Plan, results, executor) -> xr.Dataset:
    grid, (cfg,) = plan.grid, plan.const
    ok = xr.DataArray([r["status"] == Status.OK for r in results], dims="cell")

    def field(name):
        return xr.DataArray(np.array([r[name] for r in results], dtype=float), dims="cell").where(ok)

    stopped = field("stopped") == 1.0
    stick_slip = {name: field(name).where(stopped) for name in ("T_av", "phi_r", "phi_max", "phi_min")}
    level = lambda name: xr.DataArray(grid[name].values, dims="cell")  # noqa: E731  (a value per cell, unlabelled)
    phi_s = level("phi_s") if "phi_s" in spec.param_dims else spec.model.phi_s
    T_rpr = rigid_rotation_time(phi_s, stick_slip["phi_r"], level("omega"))
    phi_cf = xr.DataArray([spec.params_at(c).phi_CF(c["omega"]) for c in cell_values(grid)], dims="cell")
    regime = xr.where(stopped, REGIME_FLAGS["avalanching"], REGIME_FLAGS["continuous"]).astype(np.int8)
    ds = grid.assign({
        "T_av": stick_slip["T_av"], "T_rpr": T_rpr, "T": stick_slip["T_av"] + T_rpr, "phi_r": stick_slip["phi_r"],
        "phi_max": stick_slip["phi_max"], "phi_min": stick_slip["phi_min"], "phi_CF": phi_cf, "regime": regime,
        "v_min": field("v_min"), "phi_peak": field("phi_peak"), "status": status_variable(results),
    }).unstack("cell")
    ds["omega"].attrs.update(zip(("units", "long_name"), OMEGA))
    label_model(ds, spec)

    # omega_T per parameter set, from the root of v_min(omega) (a variable over the swept parameters).
    v_min = ds.v_min.transpose(..., "omega")
    sets = [{d: v_min[d].values[i] for d, i in zip(spec.param_dims, idx)}
            for idx in np.ndindex(*v_min.shape[:-1])]
    omega_T = executor.map(omega_T_cell, [(spec.params_at(s).coefficients(), spec.sweep.omega,
                                           v_min.sel(s).values) for s in sets], cfg, label="omega_T roots")
    ds["omega_T"] = xr.DataArray(np.reshape(omega_T, v_min.shape[:-1]), dims=tuple(spec.param_dims))
    scheme = BY_NAME[spec.integrator.scheme]
    ds.attrs["integrator"] = f"{scheme.summary} (order {scheme.order:g}), dt={spec.integrator.dt:g}"
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    cells = budget.param_sets(spec) * len(spec.sweep.omega)
    steps = cells * min(spec.integrator.t_max, 100.0) / spec.integrator.dt   # an avalanche ends within ~100
    return budget.Estimate(cells, steps, steps * budget.NS_PER_RK4_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           kernel_steps=(("rk4", steps),))


def check(spec) -> None:
    S.check_deterministic_step(spec, spec.integrator.scheme, spec.integrator.dt, "integrator.dt")


def headline(ds) -> dict:
    """omega_T, where the model's parameters are not swept."""
    return {"omega_T": float(ds.omega_T)} if ds.omega_T.ndim == 0 else {}


STUDY = Study(
    name="deterministic", doc="Figs. 1 and 2 and omega_T: one avalanche per (parameters, omega)",
    sections={"model": (S.Model, False), "sweep": (S.DeterministicSweep, False),
              "integrator": (S.DeterministicIntegrator, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("deterministic", "omega_T_delta"), outputs=OUTPUTS)
