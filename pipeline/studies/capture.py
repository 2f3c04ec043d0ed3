"""Capture study (issue 21, item 4): the chance that an avalanche from rest is captured into continuous flow,
at noise so small that brute force never sees it, by adaptive multilevel splitting.

Below omega_T the noiseless avalanche released at (0, phi_s) stops; noise can carry it into the basin of
continuous flow, whose edge is the orbit that grazes the wall at phi_d (theory.basin_edge). Per cell
(omega, Delta, seed), `runs` independent AMS estimates (splitting.py) of

    P(the avalanche reaches depth `depth` inside the basin before it stops),

the depth being 1 - r / r_edge(angle) about the focus: 0 on the edge, 1 at the focus. Inside the basin the
noiseless flow spirals into the focus, so as Delta -> 0 this is the capture probability 1 - p_short, and
ln P ~ -S_cap / Delta^2 with S_cap the Freidlin-Wentzell action of theory.capture_action (kept beside it).

The score (`score`) is what tells the replicas apart:
  instanton  the action from release, to first order about the optimal path (Score.INSTANTON): ln of the
             committor is about (score - S_cap) / Delta^2 near that path, so the levels follow the committor's
             level sets where the paths that matter run, at any Delta;
  depth      the depth itself (Score.BASIN): good to S_cap / Delta^2 ~ 20; beyond, the replicas at one depth
             differ in their chance by decades (near the wall above all), the runs spread over decades and
             their mean falls below the true P.
The escape study's time-survived score serves where capture is common (Delta 0.05); at Delta ~ 1e-3 every
replica stops at about the same time, the time tells them apart no more and AMS goes extinct.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from .. import budget
from .. import spec as S
from .. import theory
from ..errors import SpecError
from ..labels import Variable, declare, label_model, over_cells, status_output, status_variable
from ..model import PHI_BOUND, Params
from ..status import Status
from . import Plan, Study
from ._lanes import PathCell, Reads, cell_per_task_plan, check_splitting, per_cell_headline

# 2: the score is the action along the optimal path by default (1: the basin's depth, whose runs spread over
# decades beyond S_cap / Delta^2 ~ 20, their mean below the new score's by e^11 at 43 and e^46 at 67)
NUMERICS_VERSION = "capture-2"
STORES_CELLS = True
CAPTURE, CHOOSE = 3, 2 ** 32   # the purpose in a stream's key (the escape study's are 0-2)
CAPTURE_SCORES = ("instanton", "depth")
SCORE_NAMES = {"instanton": "the action along the optimal path", "depth": "the basin's depth"}


@dataclass(frozen=True)
class Capture:
    """How captures are estimated by splitting."""

    dt: float = S.key(1e-3, kind=S.POSITIVE, doc="semi-implicit Euler-Maruyama step")
    replicas: int = S.key(200, kind=S.COUNT, doc="N, replicas of an AMS run (>= 2)")
    killed: int = S.key(20, kind=S.COUNT, doc="k, replicas killed per iteration at least (< replicas)")
    runs: int = S.key(16, kind=S.COUNT, doc="K, independent estimates per cell (>= 2): the standard error's")
    levels: int = S.key(100, kind=S.COUNT, doc="the depth's quantisation: levels from the release to B")
    score: str = S.key("instanton", kind=S.Kind("instanton or depth", S.one_of(CAPTURE_SCORES)),
                       doc="instanton: the action from release along the optimal path, to first order across it "
                           "(splitting.instanton_table); depth: the depth in the basin")
    depth: float = S.key(0.5, kind=S.FRACTION, units="1",
                         doc="B: this deep inside the basin (0 on its edge, 1 at the focus)")
    edge_points: int = S.key(720, kind=S.COUNT, doc="angles of the basin edge's table (splitting.basin_depth)")


READS = Reads({"capture": tuple(Capture.__dataclass_fields__)})
CELL_DIMS = ("omega", "Delta", "seed")
RUN_DIMS = (*CELL_DIMS, "run")
PER_CELL = {
    "capture_probability": ("1", "P(an avalanche from rest reaches the depth inside the basin before it stops), "
                                 "mean over the runs"),
    "capture_probability_se": ("1", "its standard error over the runs"),
    "capture_iterations": ("1", "AMS iterations per run, mean"),
    "capture_steps": ("1", "path-steps of the estimates, all runs"),
}
OUTPUTS = {
    "status": status_output(CELL_DIMS),
    **{name: Variable(CELL_DIMS, u, d) for name, (u, d) in PER_CELL.items()},
    "capture_probability_run": Variable(RUN_DIMS, "1", "each run's capture probability"),
    "capture_action": Variable(("omega",), "1", "Freidlin-Wentzell action S_cap from release into the basin: "
                                                "P ~ exp(-S_cap / Delta^2) (theory.capture_action)"),
    "escape_action": Variable(("omega",), "1", "S_esc, the escape's action at the same omega (theory.escape_action)"),
    "run": Variable(("run",), "1", "independent estimate"),
}


def problem(cell, c):
    """The cell's splitting.Problem: from release to depth c.depth in the basin, A a stop."""
    from .. import model
    from ..splitting import Problem, Score

    p = Params(*cell.params)
    gamma, k = p.linearised(cell.omega)
    phi_CF = float(p.phi_CF(cell.omega))
    common = (c.dt, cell.Delta * math.sqrt(c.dt), model.bridge_rate(cell.Delta, c.dt), p.phi_s, p.tan_phi_d, p.dOm,
              cell.omega, phi_CF, k)
    t_max = 2000.0 / gamma   # a guard on a replica that neither stops nor settles: a thousand relaxation times
    edge, *score = _basin_score(tuple(cell.params), cell.omega, c.score, c.edge_points, c.depth)
    if c.score == "depth":
        return Problem(*common, int(Score.BASIN), 0.0, score[0], c.depth, c.levels, t_max, PHI_BOUND, edge)
    table, grid, hi = score
    return Problem(*common, int(Score.INSTANTON), 0.0, 0.0, hi, c.levels, t_max, PHI_BOUND, edge, table, grid)


@functools.lru_cache(maxsize=64)
def _basin_score(params: tuple, omega: float, score: str, edge_points: int, depth: float) -> tuple:
    """What a cell's score needs of its omega, the same for every Delta and seed (half a second of shooting and
    tabulating, once per omega and worker process): the basin edge's radii, then the release's depth (depth),
    or the table, its grid and B's level (instanton)."""
    from ..splitting import basin_depth, instanton_table

    p = Params(*params)
    phi_CF = float(p.phi_CF(omega))
    edge = theory.basin_radii(p, omega, edge_points)
    if score == "depth":
        return edge, float(basin_depth(0.0, p.phi_s, omega, phi_CF, edge))
    return (edge, *instanton_table(_optimal_path(params, omega), omega, phi_CF, edge, depth))


@functools.lru_cache(maxsize=64)
def _optimal_path(params: tuple, omega: float):
    """theory.capture_instanton at these model fields, once per omega (check() and the cells share it)."""
    return theory.capture_instanton(Params(*params), omega)


def capture_cell(cell, c) -> dict:
    """The cell's `runs` AMS estimates; their mean, standard error and cost."""
    from .. import splitting as SP
    from ._paths import lane_words, stream_seeds

    base, values = cell.streams
    pb = problem(cell, c)
    probs, iters, steps = [], [], 0
    for run in range(c.runs):
        starts = np.zeros((c.replicas, 3))
        starts[:, 1] = pb.phi_s
        choose = np.random.Generator(np.random.SFC64(stream_seeds(base, *values, CAPTURE, run, CHOOSE)[0]))
        r = SP.ams(pb, starts, c.replicas, c.killed,
                   lambda q, rows, run=run: lane_words([(base, (*values, CAPTURE, run, q, int(i))) for i in rows]),
                   choose)
        if r.status != Status.OK:
            return {"status": int(r.status), **{name: math.nan for name in PER_CELL},
                    "capture_probability_run": np.full(c.runs, math.nan)}
        probs.append(r.p)
        iters.append(r.iterations)
        steps += r.steps
    return {"status": int(Status.OK), "capture_probability": float(np.mean(probs)),
            "capture_probability_se": float(np.std(probs, ddof=1) / math.sqrt(c.runs)),
            "capture_iterations": float(np.mean(iters)), "capture_steps": float(steps),
            "capture_probability_run": np.array(probs)}


def plan(spec) -> Plan:
    return cell_per_task_plan(spec, study="capture", numerics=NUMERICS_VERSION, reads=READS, section="capture",
                              compute=capture_cell)


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    c = spec.capture
    ds = plan.grid.assign(status=status_variable(results))
    for name in PER_CELL:
        ds[name] = ("cell", np.array([r[name] for r in results], float))
    ds["capture_probability_run"] = (("cell", "run"), np.array([r["capture_probability_run"] for r in results], float))
    ds = ds.unstack("cell").transpose(*spec.param_dims, *CELL_DIMS, "run")
    ds.coords["run"] = ("run", np.arange(c.runs))
    label_model(ds, spec)
    ds["capture_action"] = over_cells(spec, {"omega": ds.omega}, lambda p, w: theory.capture_action(p, w["omega"]))
    ds["escape_action"] = over_cells(spec, {"omega": ds.omega}, lambda p, w: theory.escape_action(p, w["omega"]))
    ds.attrs.update({"integrator": f"semi-implicit Euler-Maruyama, dt={c.dt:g}, adaptive multilevel splitting "
                                   f"(N={c.replicas}, k={c.killed}, {c.runs} runs, score: {SCORE_NAMES[c.score]}, "
                                   f"B at depth {c.depth:g})",
                     "base_seed": spec.sweep.base_seed})
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    """Per run, about replicas x (1 + S_cap / Delta^2) avalanches of 5 time units (the noiseless one's length)."""
    c, sweep = spec.capture, spec.sweep
    cells = budget.param_sets(spec) * len(sweep.omega) * len(sweep.Delta) * sweep.seeds
    steps = 0.0
    for _, p in spec.param_grid():
        for w in sweep.omega:
            S_cap = theory.capture_action(p, float(w))
            for D in sweep.Delta:
                steps += c.runs * sweep.seeds * c.replicas * (1 + S_cap / float(D) ** 2) * 5.0 / c.dt
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           steps_per_cell=steps / max(cells, 1), kernel_steps=(("few_lanes", steps),))


def check(spec) -> None:
    c = spec.capture
    check_splitting(spec, "capture")
    if not np.all(spec.sweep.Delta > 0):
        raise SpecError(spec.path, "sweep.Delta", "must be > 0: without noise no avalanche below omega_T is captured")
    S.check_stable(spec, c.dt, "capture.dt")
    for _, p in spec.param_grid():
        for w in spec.sweep.omega:
            try:
                _, _, phi_g = theory.basin_edge(p, float(w))
            except ValueError:
                raise SpecError(spec.path, "sweep.omega", f"at omega = {float(w):g} continuous flow has no basin "
                                                          "bounded by the wall: there is nothing to be captured into")
            if phi_g >= p.phi_s:
                raise SpecError(spec.path, "sweep.omega", f"at omega = {float(w):g} (omega_T or above) the noiseless "
                                                          "avalanche is captured: no rare event to split")
            if c.score == "instanton":
                try:
                    _optimal_path((p.phi_s, p.phi_d, p.delta, p.Omega0sq), float(w))
                except ValueError as e:
                    raise SpecError(spec.path, "capture.score", f"instanton: {e}; score = \"depth\" needs no "
                                                                "optimal path")


headline = per_cell_headline("capture_probability")


STUDY = Study(
    name="capture", doc="capture of an avalanche into continuous flow by splitting on the optimal path's action",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "capture": (Capture, True)},
    numerics_version=NUMERICS_VERSION, layout="1", stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("capture_delta",), cell=PathCell, outputs=OUTPUTS)
