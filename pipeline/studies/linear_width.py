"""Linear-width study (issue 20, item 4): is the width's Delta dependence the linearised flow's fixed trigger band?

The continuous-flow width <phi_max> - <phi_min> over its leading order Delta sqrt(pi / (gamma k)) falls a
little from Delta = 0.05 to 0.1 (docs/results.md, width). Linearised about (omega, phi_CF) the flow is an
oscillator whose extremes scale exactly with Delta, except through the Schmitt trigger's fixed band:
band / sigma_y halves when Delta doubles. Each cell runs that linearised flow (kernels.linearised_extremes)
with the full model's step, band and run length, per (omega, Delta, seed), on the cell's own stream, so
that the report can set its Delta dependence beside the full model's.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import budget
from .. import spec as S
from .. import theory
from ..errors import SpecError
from ..labels import COUNT_ENCODING, Variable, declare, label_model, over_cells, status_output, status_variable
from ..model import Params
from ..status import Status
from . import Plan, Study, noisy
from ._lanes import PathCell, Reads, lane_plan, path_cells, statistics_variables

NUMERICS_VERSION = "linear-width-1"
STORES_CELLS = True

CELL_DIMS = ("omega", "Delta", "seed")
OUTPUTS = {
    "status": status_output(CELL_DIMS),
    "phi_max_mean": Variable(CELL_DIMS, "rad", "mean maximum of y = phi - phi_CF between crossings of +- extrema_band"),
    "phi_min_mean": Variable(CELL_DIMS, "rad", "mean minimum of y between crossings of +- extrema_band"),
    "n_phi_max": Variable(CELL_DIMS, "1", "maxima behind phi_max_mean", encoding=COUNT_ENCODING),
    "phi_std": Variable(CELL_DIMS, "rad", "standard deviation of y in time"),
    "width": Variable(CELL_DIMS, "rad", "phi_max_mean - phi_min_mean"),
    "width_theory": Variable(("omega", "Delta"), "rad", "Delta sqrt(pi / (gamma k)) (theory.extremes_width)"),
    "sigma_theory": Variable(("omega", "Delta"), "rad", "stationary deviation of y, Delta / sqrt(2 gamma k)"),
}

READS = Reads({"integrator": ("dt", "t_end", "transient"), "observables": ("extrema_band",)})


def linear_cells(cells, integrator, observables):
    """Each cell's linearised flow on its Gaussian stream (the normals its lane would draw)."""
    from .. import kernels as K
    from ._paths import lane_words

    n_transient = int(round(integrator.transient / integrator.dt))
    n_measured = int(round((integrator.t_end - integrator.transient) / integrator.dt))
    words = lane_words([c.streams for c in cells])   # the normals are used
    out = []
    for i, c in enumerate(cells):
        gamma, k = Params(*c.params).linearised(c.omega)
        one = np.ascontiguousarray(words[:, i:i + 1])
        r = K.linearised_extremes(gamma, k, c.Delta, integrator.dt, n_transient, n_measured,
                                  observables.extrema_band, one)
        ok = r.n_max > 0 and r.n_min > 0
        out.append({"status": int(Status.OK), "phi_max_mean": r.sum_max / r.n_max if ok else np.nan,
                    "phi_min_mean": r.sum_min / r.n_min if ok else np.nan, "n_phi_max": float(r.n_max),
                    "phi_std": float(np.sqrt(max(r.y_var, 0.0)))})
    return out


def plan(spec) -> Plan:
    sweep = spec.sweep

    def cells(fields, grid):
        return path_cells(PathCell, fields, grid, sweep.base_seed)

    view = READS.view(spec)
    return lane_plan(spec, study="linear_width", numerics=NUMERICS_VERSION, cells=cells, reads=READS, extra={},
                     axes={"omega": sweep.omega, "Delta": sweep.Delta, "seed": np.arange(sweep.seeds)},
                     compute=linear_cells, const=(view["integrator"], view["observables"]))


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    ds = plan.grid.assign(status=status_variable(results))
    ds = ds.assign(statistics_variables(results, ["phi_max_mean", "phi_min_mean", "n_phi_max", "phi_std"]))
    ds = ds.unstack("cell").transpose(*spec.param_dims, *CELL_DIMS)
    label_model(ds, spec)
    ds["width"] = ds.phi_max_mean - ds.phi_min_mean
    axes = {"omega": ds.omega, "Delta": ds.Delta}
    ds["width_theory"] = over_cells(spec, axes, lambda p, c: theory.extremes_width(p, c["omega"], c["Delta"]))
    ds["sigma_theory"] = over_cells(spec, axes, lambda p, c: float(np.sqrt(theory.ou_variances(p, c["omega"],
                                                                                                c["Delta"])[0])))
    ds.attrs.update({"integrator": f"the linearised flow of Eqs. (4)-(5) with siem's step, dt={spec.integrator.dt:g}",
                     "base_seed": spec.sweep.base_seed, "extrema_band": spec.observables.extrema_band,
                     "measured_time": spec.integrator.t_end - spec.integrator.transient})
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    cells = budget.param_sets(spec) * len(spec.sweep.omega) * len(spec.sweep.Delta) * spec.sweep.seeds
    per_cell = spec.integrator.t_end / spec.integrator.dt
    return budget.Estimate(cells, cells * per_cell, cells * per_cell * budget.NS_PER_NOISY_STEP * 1e-9,
                           cells * budget.BYTES_PER_CELL, steps_per_cell=per_cell,
                           kernel_steps=(("few_lanes", cells * per_cell),))   # one path at a time: latency-bound as few lanes are


def check(spec) -> None:
    noisy.check(spec)
    if not np.all(spec.sweep.Delta > 0):
        raise SpecError(spec.path, "sweep.Delta", "must be > 0: the linearised flow at Delta = 0 stays at rest")


STUDY = Study(
    name="linear_width", doc="the linearised flow's extremes with the full model's trigger band",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "integrator": (S.NoisyIntegrator, False),
              "observables": (S.Observables, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, check=check, datasets=("linear_width",), cell=PathCell, outputs=OUTPUTS)
