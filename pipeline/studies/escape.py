"""Escape study (issue 21): escape and capture by adaptive multilevel splitting, beyond what brute force reaches.

Per cell (omega, Delta, seed), `runs` independent estimates (splitting.py):
  escape   the rate of leaving continuous flow, forward-flux form h = Phi_1 P(B before A): Phi_1 from
           `flux_lanes` lanes at the focus for `flux_time` each (after `relax_time`), the first crossings of
           E = exit_level T by paths that came from A = {E < a_level T}, T = Delta^2 / (2 gamma) the
           linearised flow's temperature (so E_b / T = gamma omega^2 / Delta^2, theory.escape_barrier); P from
           AMS over `replicas` replicas started at crossings drawn from the flux run, `killed` per iteration.
  capture  1 - p_short: the chance that an avalanche released at (0, phi_s) still flows at cf_duration, by
           AMS on the time survived.
The estimates' mean and their standard error over the runs are the cell's numbers; the runs themselves are
kept (dimension run), so that a referee can check the spread. Every stream is keyed by the cell, the
problem, the run, the iteration and the replica.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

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

NUMERICS_VERSION = "escape-2"   # 2: a flux lane relaxes uncounted after a stop (1 counted it: 10-13 % low at E_b/T 2-3.4)
STORES_CELLS = True
FLUX, ESCAPE, CAPTURE, CHOOSE = 0, 1, 2, 2 ** 32   # the purposes in a stream's key


SCORES = ("energy", "velocity", "nonlinear_energy")   # splitting.SCORES' names (the spec reads without numba)


@dataclass(frozen=True)
class Escape:
    """How escapes and captures are estimated by splitting."""

    dt: float = S.key(1e-3, kind=S.POSITIVE, doc="semi-implicit Euler-Maruyama step")
    score: str = S.key("energy", kind=S.Kind("energy, nonlinear_energy or velocity", S.one_of(SCORES)),
                       doc="the escape's score: the linearised energy E, u^2/2 + the drift's potential, or "
                           "(omega - v) / omega")
    replicas: int = S.key(200, kind=S.COUNT, doc="N, replicas of an AMS run (>= 2)")
    killed: int = S.key(20, kind=S.COUNT, doc="k, replicas killed per iteration at least (< replicas)")
    runs: int = S.key(8, kind=S.COUNT, doc="K, independent estimates per cell (>= 2): the standard error's")
    levels: int = S.key(100, kind=S.COUNT, doc="the score's quantisation: levels from the start to B")
    a_level: float = S.key(1.0, kind=S.POSITIVE, units="T = Delta^2 / (2 gamma)", doc="A = {E < a_level T}")
    exit_level: float = S.key(2.0, kind=S.POSITIVE, units="T", doc="the flux's interface E = exit_level T, > a_level")
    flux_lanes: int = S.key(32, kind=S.COUNT, doc="lanes of a run's flux measurement")
    flux_time: float = S.key(200.0, kind=S.POSITIVE, doc="time per flux lane, its relaxations after stops included")
    relax_time: float = S.key(20.0, kind=S.NONNEGATIVE,
                              doc="time a flux lane relaxes from the focus, at its start and after each stop, "
                                  "not measured")
    cf_duration: float = S.key(50.0, kind=S.POSITIVE, doc="capture: still flowing after this long")
    capture: bool = S.key(True, kind=S.BOOL, doc="estimate the capture probability too")


READS = Reads({"escape": tuple(Escape.__dataclass_fields__)})
CELL_DIMS = ("omega", "Delta", "seed")
RUN_DIMS = (*CELL_DIMS, "run")
PER_CELL = {
    "escape_rate": ("1", "rate of leaving continuous flow, h = Phi_1 P(B before A), mean over the runs"),
    "escape_rate_se": ("1", "its standard error over the runs"),
    "flux": ("1", "Phi_1: first crossings of E = E_1 from A per unit flowing time, mean over the runs"),
    "escape_probability": ("1", "P(B before A) from the interface, mean over the runs"),
    "escape_iterations": ("1", "AMS iterations per run, mean"),
    "escape_steps": ("1", "path-steps of the escape estimates (flux and AMS), all runs"),
    "capture_probability": ("1", "chance that an avalanche from rest still flows at cf_duration, mean over the runs"),
    "capture_probability_se": ("1", "its standard error over the runs"),
    "capture_iterations": ("1", "AMS iterations per run, mean"),
    "capture_steps": ("1", "path-steps of the capture estimates, all runs"),
}
PER_RUN = {
    "escape_rate_run": ("1", "each run's escape rate"),
    "capture_probability_run": ("1", "each run's capture probability"),
}
OUTPUTS = {
    "status": status_output(CELL_DIMS),
    **{name: Variable(CELL_DIMS, u, d) for name, (u, d) in PER_CELL.items()},
    **{name: Variable(RUN_DIMS, u, d) for name, (u, d) in PER_RUN.items()},
    "escape_barrier": Variable(("omega", "Delta"), "1", "E_b / T = gamma omega^2 / Delta^2 (theory.escape_barrier)"),
    "rate_melnikov_meshkov": Variable(("omega", "Delta"), "1", "Mel'nikov-Meshkov escape rate (theory)"),
    "rate_energy_diffusion": Variable(("omega", "Delta"), "1", "energy-diffusion escape rate (theory)"),
    "escape_action": Variable(("omega",), "1", "Freidlin-Wentzell quasi-potential S_esc from the focus to v = 0: "
                                               "h ~ exp(-S_esc / Delta^2) (theory.escape_action)"),
    "brute_force_steps": Variable(CELL_DIMS, "1", "path-steps brute force needs for escape_rate's relative error, "
                                                  "1 / (relative error^2 escape_rate dt), its escapes alone"),
    "run": Variable(("run",), "1", "independent estimate"),
}
RESULTS = (*PER_CELL, *PER_RUN)


class Setup(NamedTuple):
    """A cell's two splitting problems and the flux interface."""

    escape: object   # splitting.Problem
    E_1: float
    capture: object


def setup(cell, es) -> Setup:
    from .. import model
    from ..splitting import SCORES, Problem, Score

    p = Params(*cell.params)
    gamma, k = p.linearised(cell.omega)
    T = theory.ou_variances(p, cell.omega, cell.Delta)[1]   # Var(v) = Delta^2 / (2 gamma): the temperature
    phi_CF = float(p.phi_CF(cell.omega))
    score = SCORES[es.score]
    E_1 = es.exit_level * T
    lo, hi = (0.0, 1.0) if score == Score.VELOCITY else (E_1, 0.5 * cell.omega ** 2)   # energies: to the wall's minimum
    common = (es.dt, cell.Delta * math.sqrt(es.dt), model.bridge_rate(cell.Delta, es.dt), p.phi_s, p.tan_phi_d, p.dOm,
              cell.omega, phi_CF, k)
    # t_max guards a replica that neither returns nor stops: a thousand relaxation times
    escape = Problem(*common, int(score), es.a_level * T, lo, hi, es.levels, 2000.0 / gamma, PHI_BOUND)
    capture = Problem(*common, int(Score.TIME), 0.0, 0.0, es.cf_duration, es.levels, 2.0 * es.cf_duration, PHI_BOUND)
    return Setup(escape, E_1, capture)


def escape_cell(cell, es) -> dict:
    """The cell's `runs` escape (and capture) estimates; their mean, standard error and cost."""
    from .. import splitting as SP
    from ._paths import lane_words, stream_seeds

    base, values = cell.streams
    pb = setup(cell, es)

    def streams(purpose, run):
        return lambda q, rows: lane_words([(base, (*values, purpose, run, q, int(r))) for r in rows])

    def chooser(purpose, run):
        return np.random.Generator(np.random.SFC64(stream_seeds(base, *values, purpose, run, CHOOSE)[0]))

    out = {name: np.nan for name in RESULTS}
    rates, fluxes, probs, iters, captures, cap_iters = [], [], [], [], [], []
    esc_steps = cap_steps = 0
    for run in range(es.runs):
        n_lanes = es.flux_lanes
        v, phi = np.full(n_lanes, cell.omega), np.full(n_lanes, pb.escape.phi_CF)
        words = streams(FLUX, run)(0, np.arange(n_lanes))
        crossings_at = np.zeros((max(4 * es.replicas, 1), 2))
        n_relax, n_steps = int(round(es.relax_time / es.dt)), int(round(es.flux_time / es.dt))
        SP.flux(v, phi, words, pb.escape, pb.E_1, n_relax, 0, crossings_at)
        crossings, time, _, failed = SP.flux(v, phi, words, pb.escape, pb.E_1, n_steps, n_relax, crossings_at)
        esc_steps += n_lanes * (n_steps + n_relax)
        if failed or crossings == 0:
            return {**out, "status": int(Status.UNSTABLE if failed else Status.TIME_LIMIT)}
        choose = chooser(ESCAPE, run)
        kept = min(crossings, crossings_at.shape[0])
        pick = choose.choice(kept, es.replicas, replace=kept < es.replicas)
        starts = np.zeros((es.replicas, 3))
        starts[:, :2] = crossings_at[pick]
        r = SP.ams(pb.escape, starts, es.replicas, es.killed, streams(ESCAPE, run), choose)
        if r.status != Status.OK:
            return {**out, "status": r.status}
        esc_steps += r.steps
        fluxes.append(crossings / time)
        probs.append(r.p)
        rates.append(crossings / time * r.p)
        iters.append(r.iterations)
        if es.capture:
            starts = np.zeros((es.replicas, 3))
            starts[:, 0], starts[:, 1] = 0.0, pb.capture.phi_s
            rc = SP.ams(pb.capture, starts, es.replicas, es.killed, streams(CAPTURE, run), chooser(CAPTURE, run))
            if rc.status != Status.OK:
                return {**out, "status": rc.status}
            captures.append(rc.p)
            cap_iters.append(rc.iterations)
            cap_steps += rc.steps
    K = es.runs
    out.update({"status": int(Status.OK), "escape_rate": float(np.mean(rates)),
                "escape_rate_se": float(np.std(rates, ddof=1) / math.sqrt(K)), "flux": float(np.mean(fluxes)),
                "escape_probability": float(np.mean(probs)), "escape_iterations": float(np.mean(iters)),
                "escape_steps": float(esc_steps), "escape_rate_run": np.array(rates)})
    if es.capture:
        out.update({"capture_probability": float(np.mean(captures)),
                    "capture_probability_se": float(np.std(captures, ddof=1) / math.sqrt(K)),
                    "capture_iterations": float(np.mean(cap_iters)), "capture_steps": float(cap_steps),
                    "capture_probability_run": np.array(captures)})
    else:
        out.update({"capture_steps": 0.0, "capture_probability_run": np.full(K, np.nan)})
    return out


def plan(spec) -> Plan:
    cells = cell_per_task_plan(spec, study="escape", numerics=NUMERICS_VERSION, reads=READS, section="escape",
                               compute=escape_cell)
    return cells._replace(cost=[_cell_steps(Params(*c.params), c.omega, c.Delta, spec.escape) for c in cells.cells])


def _cell_steps(p, omega, Delta, es) -> float:
    """A cell's expected path-steps, per run: the flux lanes; an escape AMS of about replicas x (1 + ln(1/P)) paths
    of a relaxation time 2/gamma, ln(1/P) ~ E_b/T - exit_level; a capture AMS of about 5 x replicas paths of half
    the cf_duration."""
    gamma, _ = p.linearised(float(omega))
    log_p = max(theory.escape_barrier(p, float(omega), float(Delta)) - es.exit_level, 1.0)
    flux = es.flux_lanes * (es.flux_time + es.relax_time) / es.dt
    ams = es.replicas * (1 + log_p) * (2.0 / gamma) / es.dt
    capture = 5 * es.replicas * 0.5 * es.cf_duration / es.dt if es.capture else 0.0
    return es.runs * (flux + ams + capture)


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    es = spec.escape
    failed = np.array([r["status"] != Status.OK for r in results])
    ds = plan.grid.assign(status=status_variable(results))
    for name in PER_CELL:
        values = np.array([r[name] for r in results], float)
        values[failed] = np.nan
        ds[name] = ("cell", values)
    for name in PER_RUN:
        values = np.array([r[name] if not f else np.full(es.runs, np.nan) for r, f in zip(results, failed)], float)
        ds[name] = (("cell", "run"), values.reshape(len(results), es.runs))
    ds = ds.unstack("cell").transpose(*spec.param_dims, *CELL_DIMS, "run")
    ds.coords["run"] = ("run", np.arange(es.runs))
    label_model(ds, spec)
    axes = {"omega": ds.omega, "Delta": ds.Delta}
    ds["escape_barrier"] = over_cells(spec, axes, lambda p, c: theory.escape_barrier(p, c["omega"], c["Delta"]))
    ds["rate_melnikov_meshkov"] = over_cells(spec, axes, lambda p, c: theory.melnikov_meshkov_rate(p, c["omega"], c["Delta"]))
    ds["rate_energy_diffusion"] = over_cells(spec, axes, lambda p, c: theory.energy_diffusion_rate(p, c["omega"], c["Delta"]))
    ds["escape_action"] = over_cells(spec, {"omega": ds.omega}, lambda p, c: theory.escape_action(p, c["omega"]))
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = ds.escape_rate_se / ds.escape_rate
        ds["brute_force_steps"] = 1.0 / (relative ** 2 * ds.escape_rate * es.dt)
    ds.attrs.update({"integrator": f"semi-implicit Euler-Maruyama, dt={es.dt:g}, adaptive multilevel splitting "
                                   f"(N={es.replicas}, k={es.killed}, {es.runs} runs, score {es.score})",
                     "base_seed": spec.sweep.base_seed})
    return declare(ds, OUTPUTS, spec)


def estimate(spec) -> budget.Estimate:
    """The sum of the cells' _cell_steps."""
    es, sweep = spec.escape, spec.sweep
    cells = budget.param_sets(spec) * len(sweep.omega) * len(sweep.Delta) * sweep.seeds
    steps = sum(sweep.seeds * _cell_steps(p, w, D, es) for _, p in spec.param_grid() for w in sweep.omega
                for D in sweep.Delta)
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           steps_per_cell=steps / max(cells, 1), kernel_steps=(("few_lanes", steps),))


def check(spec) -> None:
    es = spec.escape
    check_splitting(spec, "escape")
    if not es.a_level < es.exit_level:
        raise SpecError(spec.path, "escape.exit_level", f"must be above a_level ({es.a_level:g}), got {es.exit_level:g}")
    if not np.all(spec.sweep.Delta > 0):
        raise SpecError(spec.path, "sweep.Delta", "must be > 0: without noise nothing escapes")
    S.check_stable(spec, es.dt, "escape.dt")
    for _, p in spec.param_grid():
        for w in spec.sweep.omega:
            if float(p.phi_CF(float(w))) >= p.phi_s:
                raise SpecError(spec.path, "sweep.omega", f"at omega = {float(w):g} phi_CF is above phi_s: the flow "
                                                          "cannot stop, there is no escape to estimate")
            for D in spec.sweep.Delta:
                barrier = theory.escape_barrier(p, float(w), float(D))
                if es.exit_level >= barrier:
                    raise SpecError(spec.path, "escape.exit_level",
                                    f"{es.exit_level:g} T reaches the wall at omega = {float(w):g}, Delta = "
                                    f"{float(D):g} (E_b / T = {barrier:.3g}): A and B would overlap")


headline = per_cell_headline("escape_rate")


STUDY = Study(
    name="escape", doc="escape and capture rates by adaptive multilevel splitting",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "escape": (Escape, True)},
    numerics_version=NUMERICS_VERSION, layout="2", stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("escape", "escape_nonlinear", "escape_delta"), cell=PathCell, outputs=OUTPUTS)
