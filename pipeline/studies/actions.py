"""Actions study (issue 21, items 4-5): the Freidlin-Wentzell actions of escape and capture against omega, and
omega*, where they are equal: the limit of the phase boundary f_CF = 1/2 as Delta -> 0.

Both ways out of a phase are activated below omega_T: continuous flow escapes at a rate ~ exp(-S_esc / Delta^2),
an avalanche is captured with a chance ~ exp(-S_cap / Delta^2). As Delta -> 0 the smaller action wins, so the
fraction of time in continuous flow jumps from 0 to 1 at omega*, and at a small Delta the boundary lies off it by
about Delta^2 ln(prefactors) / (d(S_cap - S_esc)/d omega). A cell is one omega: S_esc by shooting on the
focus's unstable manifold, S_cap by shooting into the basin, and phi_g, where the basin's edge meets the wall
(theory.py). No noise is simulated.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import budget
from .. import spec as S
from .. import theory
from ..errors import SpecError
from ..labels import Variable, declare, label_model, status_output, status_variable
from ..model import Params
from ..status import Status
from . import Plan, Study

NUMERICS_VERSION = "actions-1"
STORES_CELLS = False   # a fraction of a second per omega, no store needed
SECONDS_PER_OMEGA = 0.5   # the two shootings (shooting.py), 0.4 s on one AMD EPYC Zen 3 core once compiled

OUTPUTS = {
    "escape_action": Variable(("omega",), "1", "S_esc: the quasi-potential from the continuous-flow focus to the "
                                               "wall v = 0 (theory.escape_action)"),
    "capture_action": Variable(("omega",), "1", "S_cap: the least action from release at (0, phi_s) into the basin "
                                                "of continuous flow; 0 from omega_T on (theory.capture_action)"),
    "graze_angle": Variable(("omega",), "rad", "phi_g, where the basin's edge leaves the wall; omega_T is where "
                                               "it equals phi_s (theory.basin_edge)"),
    "omega_star": Variable((), "1", "omega where S_cap = S_esc (theory.boundary_omega, bracketed by the grid)"),
    "action_at_omega_star": Variable((), "1", "S_cap = S_esc at omega*"),
    "status": status_output(("omega",)),
}


def action_cell(cell) -> dict:
    p, omega = Params(*cell[0]), cell[1]
    _, _, phi_g = theory.basin_edge(p, omega)
    return {"status": int(Status.OK), "escape_action": theory.escape_action(p, omega),
            "capture_action": theory.capture_action(p, omega), "graze_angle": phi_g}


def _params(spec) -> Params:
    return spec.param_grid()[0][1]


def plan(spec) -> Plan:
    p = _params(spec)
    fields = (p.phi_s, p.phi_d, p.delta, p.Omega0sq)
    cells = [(fields, float(w)) for w in spec.sweep.omega]
    return Plan(cells, [None] * len(cells), [f"omega={w:g}" for _, w in cells], action_cell, (), "omegas")


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    omega = np.asarray(spec.sweep.omega, float)
    ds = xr.Dataset({name: ("omega", np.array([r[name] for r in results], float))
                     for name in ("escape_action", "capture_action", "graze_angle")}, coords={"omega": omega})
    ds["status"] = ("omega", status_variable(results).values)
    gap = ds.capture_action.values - ds.escape_action.values
    change = np.nonzero((gap[:-1] > 0) & (gap[1:] <= 0))[0]
    i = change[0] if change.size else None
    star = theory.boundary_omega(_params(spec), omega[i], omega[i + 1], gaps=(gap[i], gap[i + 1])) \
        if i is not None else (np.nan, np.nan)
    ds["omega_star"], ds["action_at_omega_star"] = ((), star[0]), ((), star[1])
    label_model(ds, spec)
    ds.attrs["integrator"] = "shooting (RK4) on zero-energy paths of the Freidlin-Wentzell Hamiltonian (theory.py)"
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    n = len(spec.sweep.omega)
    return budget.Estimate(n, 0.0, (n + 6) * SECONDS_PER_OMEGA, n * budget.BYTES_PER_CELL)


def check(spec) -> None:
    if len(spec.param_grid()) != 1:
        raise SpecError(spec.path, "model", "the actions study takes one model (no parameter swept)")
    if len(spec.sweep.omega) < 2:
        raise SpecError(spec.path, "sweep.omega", "needs two or more rotation rates to bracket omega*")
    p = _params(spec)
    for w in spec.sweep.omega:
        if float(p.phi_CF(float(w))) >= p.phi_s:
            raise SpecError(spec.path, "sweep.omega", f"at omega = {float(w):g} phi_CF is above phi_s: the flow "
                                                      "cannot stop, there is no escape")
        try:
            theory.basin_edge(p, float(w))
        except ValueError:
            raise SpecError(spec.path, "sweep.omega", f"at omega = {float(w):g} continuous flow has no basin bounded "
                                                      "by the wall: no capture into it")


def headline(ds) -> dict:
    return {"omega_star": float(ds.omega_star)}


STUDY = Study(
    name="actions", doc="Freidlin-Wentzell actions of escape and capture, and omega* where they are equal",
    sections={"model": (S.Model, False), "sweep": (S.DeterministicSweep, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("actions",), outputs=OUTPUTS)
