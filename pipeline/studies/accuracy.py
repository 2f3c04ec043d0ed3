"""Accuracy study: error against run time for every integrator the pipeline uses (a work-precision diagram).

Methods (the `scheme` dimension; `method` until layout 2, renamed: it is a keyword of Dataset.sel):
  rk4            the deterministic kernel (kernels.avalanche) on a dt ladder; error of T_av, phi_r,
                 phi_max, phi_min against the same kernel at reference_dt (its error there is below
                 1e-12, and tests check it against scipy's DOP853).
  siem           the noisy kernel (ensemble.evolve_lanes: semi-implicit Euler-Maruyama, Brownian-bridge stops)
                 on a ladder of steps level * fine_dt that share one Brownian path per seed (each coarse
                 increment is the sum of `level` fine ones); the reference is level 1 (fine_dt).
  siem_nobridge  the same kernel with the bridge test left out: what the bridge buys. Only its stop
                 statistics are computed; without stops the two methods are the same numbers.

Noisy observables:
  phi_strong, v_strong  RMS over seeds of phi(flow_t) - phi_ref(flow_t) in continuous flow (strong error)
  stop_time             weak error of E[min(tau, stop_t)], tau the first stop of a pile flowing from
                        (v, phi) = (stop_v0, phi_d) in a slow drum (stop_omega): noise-induced and
                        deterministic stops mixed, the statistic the bridge is for
  stop_probability      weak error of P(tau < stop_t)
  stop_rate             weak error of the stop rate P(tau < stop_t) / E[min(tau, stop_t)], stops per unit of
                        flowing time (the ensemble's maximum-likelihood hazard)
  phi_mean              weak error of the time average of phi over [0, stop_t] on the same paths (in
                        continuous flow its bias is far below the statistical error, so it is measured
                        where the stops make it)
  phi_var               relative error of the time variance of phi against the Ornstein-Uhlenbeck
                        prediction at small noise (variance_Delta); not coupled to a reference
Weak errors come with a standard error (stderr_<observable>); the observed order is fitted only over
levels where the error exceeds twice its standard error.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import math
import time

import numpy as np
import xarray as xr

from .. import theory
from ..errors import SpecError
from ..model import Params
from ..observables import observed_order
from ..schemes import RK4, SIEM, SIEM_NOBRIDGE
from ..status import Status, message
from ..labels import Variable, declare
from .. import budget
from .. import spec as S
from . import Plan, Study

if TYPE_CHECKING:   # the kernels are imported where a cell is computed: declarations stay light
    from .. import kernels as K
from .deterministic import avalanche_cell, rk4_config

NUMERICS_VERSION = "accuracy-3"   # 3: the lockstep ensemble kernel, a stream per stop trial
STORES_CELLS = False   # its point is to time every run afresh
LADDERS = (RK4, SIEM, SIEM_NOBRIDGE)   # the `scheme` dimension, one work-precision ladder each
METHODS = tuple(s.name for s in LADDERS)
RK4_OBS = ("T_av", "phi_r", "phi_max", "phi_min")
OBS_ATTRS = {
    "T_av": ("1", "error of the avalanche duration T_av"),
    "phi_r": ("rad", "error of the angle of repose phi_r"),
    "phi_max": ("rad", "error of phi_max"),
    "phi_min": ("rad", "error of phi_min"),
    "phi_strong": ("rad", "strong (RMS pathwise) error of phi at flow_t"),
    "v_strong": ("1", "strong (RMS pathwise) error of v at flow_t"),
    "phi_mean": ("rad", "weak error of the time average of phi over [0, stop_t], stops included"),
    "phi_var": ("1", "relative error of the variance of phi against the Ornstein-Uhlenbeck prediction"),
    "stop_time": ("1", "weak error of E[min(tau, stop_t)], tau the first stop"),
    "stop_probability": ("1", "weak error of P(tau < stop_t)"),
    "stop_rate": ("1", "weak error of the stop rate P(tau < stop_t) / E[min(tau, stop_t)] (per unit flowing time)"),
}
WEAK = ("phi_mean", "phi_var", "stop_time", "stop_probability", "stop_rate")
DIMS = ("scheme", "level")
OUTPUTS = {
    "dt": Variable(DIMS, "1", "time step"),
    "wall_time": Variable(DIMS, "s", "wall-clock time in the kernel for one avalanche (rk4) or the stop ensemble "
                                     "(siem, siem_nobridge)",
                          {"comment": "siem: production runs at that step (one normal per step), stream set-up "
                                      "excluded; the same work for both siem methods"}),
    "wall_time_flow": Variable(DIMS, "s", "wall-clock time in the kernel for the continuous-flow ensemble (behind "
                                          "the strong errors)"),
    **{f"error_{name}": Variable(DIMS, units, long_name) for name, (units, long_name) in OBS_ATTRS.items()},
    **{f"stderr_{name}": Variable(DIMS, OBS_ATTRS[name][0], f"standard error of error_{name}") for name in WEAK},
    "scheme": Variable(("scheme",), "1", "integrator (schemes.BY_NAME)"),   # its coordinates
    "level": Variable(("level",), "1", "position on the step ladder, coarsest first"),
}
ROUND_OFF = 1e-13   # rk4 errors below this are round-off, not step error
BAND, TAU_CF = 0.01, math.inf   # Schmitt band and streak definition: unused by these observables
FLOW, STOP, VARIANCE = 1, 2, 3   # stream tags: each ensemble draws from its own streams
FIRST_STOP = np.dtype([("stopped", "f8"), ("flow_time", "f8"), ("phi_mean", "f8")])
RK4_T_MAX = 1e4     # an avalanche at omega < omega_T ends long before
TIMING_ROUNDS = 3   # a timing is the best of this many rounds (the least disturbed by the machine)


def _avalanche(p, rk4, dt) -> K.Avalanche:
    """The deterministic study's own call: the same kernel with the same tolerances."""
    return avalanche_cell((p.coefficients(), rk4.omega), rk4_config(dt, RK4_T_MAX))


def rk4_cell(dt, p: Params, rk4) -> K.Avalanche:
    """One avalanche from rest at phi_s at step dt."""
    return _avalanche(p, rk4, dt)


def rk4_wall_time(p: Params, rk4, dt):
    """Seconds per avalanche: best of TIMING_ROUNDS rounds of `repeats` runs, run serially."""
    best = math.inf
    for _ in range(TIMING_ROUNDS):
        start = time.perf_counter()
        for _ in range(rk4.repeats):
            _avalanche(p, rk4, dt)
        best = min(best, (time.perf_counter() - start) / rk4.repeats)
    return best


def _paths(p, siem, Delta, dt, m_sub, bridge, tag, n):
    """n paths (lanes of one ensemble), path k on the streams of (tag, k): the same increments at every
    level of the ladder."""
    from ._paths import Paths

    return Paths(p, Delta, dt, BAND, TAU_CF, [(siem.base_seed, (tag, k)) for k in range(n)], m_sub=m_sub,
                 bridge=bridge)


class Clock:
    """Seconds spent inside the kernel calls (stream set-up and Python bookkeeping excluded)."""

    def __init__(self):
        self.seconds = 0.0

    def run(self, paths, *args):
        start = time.perf_counter()
        status = paths.run(*args)
        self.seconds += time.perf_counter() - start
        return status


def _first_problem(status, stops=None) -> Status:
    """The status of the first path that failed, else STOPPED if a path that must flow stopped, else OK."""
    bad = np.flatnonzero(status != Status.OK)
    if bad.size:
        return Status(int(status[bad[0]]))
    return Status.STOPPED if stops is not None and np.any(stops > 0) else Status.OK


def flow_ensemble(p, siem, dt, m_sub, clock):
    """Per seed: phi and v at flow_t, from the fixed point in continuous flow."""
    w = siem.flow_omega
    level = float(p.phi_CF(w))
    paths = _paths(p, siem, siem.Delta, dt, m_sub, True, FLOW, siem.flow_seeds).set_flowing(w, level)
    status = clock.run(paths, w, siem.flow_t, level)
    return _first_problem(status, paths.stops), np.stack([paths.phi, paths.v], axis=1)


def stop_ensemble(p, siem, dt, m_sub, bridge, clock):
    """Per trial: stopped before stop_t, min(tau, stop_t) and the time average of phi over [0, stop_t].

    The pile flows from (v, phi) = (stop_v0, phi_d) in a drum turning at stop_omega (the spec checks
    stop_omega * stop_t < phi_s - phi_d, so a stopped pile stays at rest). Trial k is a lane on its own
    streams, so it draws the same increments at every level.
    """
    paths = _paths(p, siem, siem.Delta, dt, m_sub, bridge, STOP, siem.stop_trials).set_flowing(siem.stop_v0, p.phi_d)
    status = clock.run(paths, siem.stop_omega, siem.stop_t, p.phi_d)
    out = np.zeros(siem.stop_trials, FIRST_STOP)
    acc = paths.accs
    out["stopped"] = (acc["stops"] > 0).astype(float)
    out["flow_time"] = acc["time"] - acc["rest"]
    out["phi_mean"] = acc["phi"] / acc["time"]
    return _first_problem(status), out


def variance_ensemble(p, siem, dt, m_sub, clock):
    """Per seed: the time variance of phi over variance_t after a transient of a tenth of it."""
    w, Delta = siem.flow_omega, siem.variance_Delta
    level = float(p.phi_CF(w))
    transient = 0.1 * siem.variance_t
    paths = _paths(p, siem, Delta, dt, m_sub, True, VARIANCE, siem.variance_seeds).set_flowing(w, level)
    clock.run(paths, w, transient, level)
    paths.reset_statistics()
    status = clock.run(paths, w, transient + siem.variance_t, level)
    return _first_problem(status, paths.stops), np.array([st["phi_std"] ** 2 for st in paths.statistics()])


def siem_cell(cell, p: Params, siem):
    """Raw ensembles of one ladder level (coupled to the others through the shared Brownian path)."""
    m, bridge = cell
    dt = m * siem.fine_dt
    out, statuses, clock = {}, [], Clock()
    if bridge:
        s, out["flow"] = flow_ensemble(p, siem, dt, m, clock)
        statuses.append(s)
        s, out["variance"] = variance_ensemble(p, siem, dt, m, clock)
        statuses.append(s)
    s, out["stop"] = stop_ensemble(p, siem, dt, m, bridge, clock)
    statuses.append(s)
    return next((s for s in statuses if s != Status.OK), Status.OK), out


def siem_wall_times(p: Params, siem, m, bridge):
    """Kernel seconds of the stop and (with the bridge) flow ensembles at step m * fine_dt.

    The coupled runs draw m normals per step; a production run draws one, so the diagram is timed on
    uncoupled runs (m_sub = 1). It runs as a cell of its own on the executor, a core to itself, as a
    production run has.
    """
    dt, best_stop, best_flow = m * siem.fine_dt, math.inf, math.inf if bridge else math.nan
    for _ in range(TIMING_ROUNDS):
        stop, flow = Clock(), Clock()
        stop_ensemble(p, siem, dt, 1, bridge, stop)
        best_stop = min(best_stop, stop.seconds)
        if bridge:
            flow_ensemble(p, siem, dt, 1, flow)
            best_flow = min(best_flow, flow.seconds)
    return best_stop, best_flow


def _weak(x, ref):
    """|mean(x - ref)| and its standard error (x and ref coupled per seed/trial)."""
    d = x - ref
    return abs(float(np.mean(d))), float(np.std(d, ddof=1) / math.sqrt(len(d)))


def _weak_rate(stopped, flowed, stopped_ref, flowed_ref):
    """|rate - rate_ref| for rate = mean(stopped) / mean(flowed), and its standard error.

    The standard error linearises the ratio (delta method) on the coupled per-trial differences.
    """
    mean_ref = float(np.mean(flowed_ref))
    rate_ref = float(np.mean(stopped_ref)) / mean_ref
    rate = float(np.mean(stopped)) / float(np.mean(flowed))
    u = ((stopped - stopped_ref) - rate_ref * (flowed - flowed_ref)) / mean_ref
    return abs(rate - rate_ref), float(np.std(u, ddof=1) / math.sqrt(len(u)))


def siem_errors(levels_out, ref, p, siem):
    """Errors per observable for each level of one method, against the reference level."""
    var_ou = theory.ou_variances(p, siem.flow_omega, siem.variance_Delta)[0]
    rows = []
    for out in levels_out:
        e = {}
        if "flow" in out:
            d = out["flow"] - ref["flow"]
            e["phi_strong"] = (float(np.sqrt(np.mean(d[:, 0] ** 2))), math.nan)
            e["v_strong"] = (float(np.sqrt(np.mean(d[:, 1] ** 2))), math.nan)
            var = out["variance"] / var_ou
            e["phi_var"] = (abs(float(np.mean(var)) - 1.0), float(np.std(var, ddof=1) / math.sqrt(len(var))))
        stop, stop_ref = out["stop"], ref["stop"]
        e["stop_probability"] = _weak(stop["stopped"], stop_ref["stopped"])
        e["stop_time"] = _weak(stop["flow_time"], stop_ref["flow_time"])
        e["stop_rate"] = _weak_rate(stop["stopped"], stop["flow_time"], stop_ref["stopped"], stop_ref["flow_time"])
        e["phi_mean"] = _weak(stop["phi_mean"], stop_ref["phi_mean"])
        rows.append(e)
    return rows


def ladder_cell(cell, p: Params, rk4, siem) -> dict:
    """One run of a ladder: ("rk4", dt) -> an avalanche; ("siem", level, bridge) -> the raw ensembles;
    ("time_rk4", dt) and ("time_siem", level, bridge) -> the kernel's seconds (best of TIMING_ROUNDS)."""
    if cell[0] == "rk4":
        return rk4_cell(cell[1], p, rk4)._asdict()
    if cell[0] == "time_rk4":
        return {"status": int(Status.OK), "seconds": rk4_wall_time(p, rk4, cell[1]), "seconds_flow": math.nan}
    if cell[0] == "time_siem":
        stop, flow = siem_wall_times(p, siem, cell[1], cell[2])
        return {"status": int(Status.OK), "seconds": stop, "seconds_flow": flow}
    status, out = siem_cell(cell[1:], p, siem)
    return {"status": int(status), **out}


def precheck(spec) -> None:
    """The checks that need the deterministic kernel, made before a run opens or computes anything: the
    avalanche at rk4.omega must stop at every step of the ladder, and flow_omega must be in continuous flow."""
    p, rk4, siem = spec.param_grid()[0][1], spec.rk4, spec.siem
    for dt in [*map(float, rk4.dt), rk4.reference_dt]:
        out = rk4_cell(dt, p, rk4)
        if out.status == Status.UNSTABLE:
            raise SpecError(spec.path, "rk4.dt", f"dt={dt:g} (RK4): {message(out.status)}")
        if out.status != Status.OK or not out.stopped:
            what = message(out.status) if out.status != Status.OK else "the flow did not stop"
            raise SpecError(spec.path, "rk4.omega", f"omega={rk4.omega:g} must give an avalanche at "
                                                    f"dt={dt:g} ({what}): choose one below omega_T")
    flow = avalanche_cell((p.coefficients(), siem.flow_omega), rk4_config(min(map(float, rk4.dt)), RK4_T_MAX))
    if flow.status == Status.OK and flow.stopped:
        raise SpecError(spec.path, "siem.flow_omega", f"flow_omega={siem.flow_omega:g} must be in continuous flow: "
                                                      f"without noise the flow stops there; choose one above omega_T")


def plan(spec) -> Plan:
    p, rk4, siem = spec.param_grid()[0][1], spec.rk4, spec.siem
    rk4_dts = sorted(map(float, rk4.dt), reverse=True)
    cells = [("rk4", dt) for dt in [*rk4_dts, rk4.reference_dt]]
    cells += [("siem", m, True) for m in [*siem.levels, 1]] + [("siem", m, False) for m in siem.levels]
    labels = [f"rk4 dt={c[1]:g}" if c[0] == "rk4" else f"{'siem' if c[2] else 'siem_nobridge'} level {c[1]}"
              for c in cells]
    # Not stored: the study's point is to time its runs afresh.
    return Plan(cells, [None] * len(cells), labels, ladder_cell, (p, rk4, siem), "ladder runs")


def ladder_errors(plan: Plan, results):
    """(dt, err, se) over (scheme, level) from the ladder's runs in plan order: the step, and per observable
    the error against the reference level and, for the weak errors, its standard error. A run that failed
    (its cell's status, which orchestration's warning names) leaves its errors NaN."""
    from .. import kernels as K

    p, rk4, siem = plan.const
    rk4_dts = sorted(map(float, rk4.dt), reverse=True)
    n_rk4, levels = len(rk4_dts) + 1, siem.levels
    rk4_outs = [K.Avalanche(**r) for r in results[:n_rk4]]
    siem_outs = [(r["status"], r) for r in results[n_rk4:n_rk4 + 2 * len(levels) + 1]]
    shape = (len(METHODS), max(len(rk4_dts), len(levels)))
    dt = np.full(shape, np.nan)
    err = {k: np.full(shape, np.nan) for k in OBS_ATTRS}
    se = {k: np.full(shape, np.nan) for k in WEAK}
    ref = rk4_outs[-1]
    for j, (dt_j, out) in enumerate(zip(rk4_dts, rk4_outs)):
        dt[0, j] = dt_j
        if out.status == Status.OK and ref.status == Status.OK:
            for name in RK4_OBS:
                err[name][0, j] = abs(getattr(out, name) - getattr(ref, name))
    ref_status, ref_out = siem_outs[len(levels)]
    for i, sl in ((1, slice(0, len(levels))), (2, slice(len(levels) + 1, None))):
        for j, (status, out) in enumerate(siem_outs[sl]):
            dt[i, j] = levels[j] * siem.fine_dt
            if status != Status.OK or ref_status != Status.OK:
                continue
            for name, (e, s) in siem_errors([out], ref_out, p, siem)[0].items():
                err[name][i, j] = e
                if name in se:
                    se[name][i, j] = s
    return dt, err, se


def assemble(spec, plan: Plan, results, executor) -> xr.Dataset:
    p, rk4, siem = plan.const
    rk4_dts, levels = sorted(map(float, rk4.dt), reverse=True), siem.levels
    dt, err, se = ladder_errors(plan, results)
    n_level = dt.shape[1]
    # The timings run through the executor too, once every error run is done (no kernel is compiled then),
    # one at a time: a second thread running Python holds the GIL a timed call needs to enter and leave
    # its kernel, which made the coarse levels' timings erratic.
    timing_cells = [("time_rk4", dt_j) for dt_j in rk4_dts]
    timing_cells += [("time_siem", m, bridge) for bridge in (True, False) for m in levels]
    timings = executor.map(ladder_cell, timing_cells, *plan.const, label="timings", serial=True)
    wall, wall_flow = np.full(dt.shape, np.nan), np.full(dt.shape, np.nan)
    wall[0, :len(rk4_dts)] = [t["seconds"] for t in timings[:len(rk4_dts)]]
    for i, part in ((1, timings[len(rk4_dts):len(rk4_dts) + len(levels)]), (2, timings[len(rk4_dts) + len(levels):])):
        wall[i, :len(levels)] = [t["seconds"] for t in part]
        wall_flow[i, :len(levels)] = [t["seconds_flow"] for t in part]

    dims = DIMS
    data = {"dt": (dims, dt), "wall_time": (dims, wall), "wall_time_flow": (dims, wall_flow)}
    orders = {}
    for name in OBS_ATTRS:
        orders[name] = {f"observed_order_{m}": observed_order(dt[i], err[name][i], ROUND_OFF if name not in se
                                                              else 2.0 * se[name][i])
                        for i, m in enumerate(METHODS)}
        data[f"error_{name}"] = (dims, err[name])
        if name in se:
            data[f"stderr_{name}"] = (dims, se[name])
    ds = xr.Dataset(data, coords={
        "scheme": ("scheme", np.array(METHODS)), "level": ("level", np.arange(n_level)),
    })
    ds.attrs.update({
        "rk4": f"kernels.avalanche, omega={rk4.omega:g}, reference dt={rk4.reference_dt:g}, "
               f"order {RK4.order:g} stated",
        "siem": f"ensemble.evolve_lanes, Delta={siem.Delta:g}, shared Brownian path, reference dt={siem.fine_dt:g}, "
                f"order {SIEM.order:g} stated",
        "siem_nobridge": "ensemble.evolve_lanes without the Brownian-bridge stop test; stop statistics only, "
                         "against the siem reference",
        "phi_var_reference": f"Ornstein-Uhlenbeck Var(phi) at Delta={siem.variance_Delta:g}, "
                             f"omega={siem.flow_omega:g}",
        "base_seed": siem.base_seed,
    })
    declare(ds, OUTPUTS, spec)
    for name, fitted in orders.items():   # measured, not declared: the fitted orders that are resolved
        ds[f"error_{name}"].attrs.update({k: v for k, v in fitted.items() if math.isfinite(v)})
    return ds



def estimate(spec) -> budget.Estimate:
    rk4, siem = spec.rk4, spec.siem
    rk4_run = sum(100.0 / dt for dt in rk4.dt)
    rk4_steps = rk4_run * (rk4.repeats * 3 + 1)          # the error run, then 3 timing rounds of `repeats`
    # Each ensemble in time units per level (its lanes decide the lane kernel's cost per step: calibrate.py).
    ensembles = ((siem.flow_seeds, siem.flow_seeds * siem.flow_t), (siem.stop_trials, siem.stop_trials * siem.stop_t),
                 (siem.variance_seeds, siem.variance_seeds * 1.1 * siem.variance_t))
    kernel_steps = [("rk4", rk4_run), ("rk4", rk4_steps - rk4_run, "serial")]
    siem_steps = 0.0
    for lanes, time_units in ensembles:
        # the error runs, with the bridge and without, and the reference; then 3 timing rounds of each level
        runs = (2 * len(siem.levels) + 1) * time_units / siem.fine_dt
        timed = 2 * sum(time_units / (m * siem.fine_dt) * 3 for m in siem.levels)
        kernel_steps += [(budget.lanes(lanes), runs), (budget.lanes(lanes), timed, "serial")]
        siem_steps += runs + timed
    cells = len(rk4.dt) + 2 * len(siem.levels) + 2
    return budget.Estimate(cells, rk4_steps + siem_steps,
                           rk4_steps * budget.NS_PER_RK4_STEP * 1e-9 + siem_steps * budget.NS_PER_NOISY_STEP * 1e-9,
                           siem.stop_trials * 24 * 2 * len(siem.levels) + cells * budget.BYTES_PER_CELL,
                           size_key="siem.stop_trials", time_key="rk4.repeats",
                           kernel_steps=tuple(kernel_steps))   # the timings run one at a time (assemble)

def check(spec) -> None:
    path, rk4, siem = spec.path, spec.rk4, spec.siem
    if spec.param_dims:
        raise SpecError(path, f"sweep.{spec.param_dims[0]}",
                        "the accuracy study takes one parameter set: give it in [model]")
    stable = S.rk4_stable_dt(spec.param_grid()[0][1], rk4.omega)
    if np.max(rk4.dt) > stable:
        raise SpecError(path, "rk4.dt", f"dt={np.max(rk4.dt):g} cannot be stable: RK4 needs dt * (Jacobian "
                                        f"spectral radius) < {RK4.stability:g}; the largest stable step is "
                                        f"{S.round_down(stable):g} here")
    if rk4.reference_dt >= np.min(rk4.dt):
        raise SpecError(path, "rk4.reference_dt", f"must be below every rk4.dt ({np.min(rk4.dt):g})")
    p = spec.param_grid()[0][1]
    if siem.stop_omega * siem.stop_t >= p.phi_s - p.phi_d:
        raise SpecError(path, "siem.stop_omega",
                        "stop_omega * stop_t must be < phi_s - phi_d: a stopped pile must stay at rest "
                        "until stop_t, so that its rest time measures the first stop")
    coarse = max(siem.levels) * siem.fine_dt
    stable = S.stable_dt(p, max(siem.flow_omega, siem.stop_omega))
    if coarse > stable:
        raise SpecError(path, "siem.levels", f"the coarsest step {coarse:g} (levels * fine_dt) cannot be "
                                             f"stable: the explicit velocity update needs dt <= {S.round_down(stable):g}")
    # Averaging windows that end between steps would add an O(dt) error of erratic size.
    for name, span in (("flow_t", siem.flow_t), ("stop_t", siem.stop_t),
                       ("variance_t", 0.1 * siem.variance_t)):   # its transient is a tenth of it
        for m in siem.levels:
            n = span / (m * siem.fine_dt)
            if abs(n - round(n)) > 1e-9 * n:
                raise SpecError(path, f"siem.{name}", f"{span:g} must be a whole number of every ladder step: "
                                                      f"{span:g} / ({m} * fine_dt) = {n:g}")


HEADLINE = (("rk4", "T_av"), ("siem", "phi_strong"), ("siem", "phi_mean"), ("siem", "stop_probability"),
            ("siem_nobridge", "stop_probability"))


def headline(ds) -> dict:
    """The observed orders that say what each integrator is (those resolved): RK4's, the noisy kernel's
    strong and weak ones, and the stop probability's with the bridge and without."""
    out = {}
    for scheme, name in HEADLINE:
        value = ds[f"error_{name}"].attrs.get(f"observed_order_{scheme}") if f"error_{name}" in ds else None
        if value is not None:
            out[f"order_{scheme}_{name}"] = float(value)
    return out

STUDY = Study(
    name="accuracy", doc="error against run time of every integrator: work-precision ladders",
    sections={"model": (S.Model, False), "sweep": (S.ModelAxes, False), "rk4": (S.RK4Ladder, True),
              "siem": (S.SiemLadder, True)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, precheck=precheck, datasets=("accuracy",), layout="2", outputs=OUTPUTS)   # 2: dimension method -> scheme
