"""Hysteresis against ramp rate and noise (issue 22): continuous noisy ramps of omega, up and back down.

One path per (epsilon, Delta, seed). It starts at rest at phi_s at omega_low; the drum turns at

    omega(t) = omega_low + epsilon t                  up,   0 <= t <= T = (omega_high - omega_low) / epsilon,
    omega(t) = omega_high - epsilon (t - T)           down, T <= t <= 2 T,

changing every step (kernels.drum_rate), and the path goes on from where the up ramp left it. Along the
ramp, `windows` equal bins of omega, each crossed in T_w = (omega_high - omega_low) / (windows epsilon),
measure the order parameters:

    stop_rate   stops per unit time in the window;
    f_CF        the fraction of its time inside flowing phases longer than cf_duration (the phase study's
                definition: a long phase counts whole, from its release);
    phi_mean    <phi> over the window.

The down ramp's windows are labelled by the same omega bins as the up ramp's, so the loop areas are sums
over bins, A = sum_w (X_up - X_down) (omega_high - omega_low) / windows, per seed: the analysis
(analysis.loop_areas) takes their mean and standard error over seeds, and analysis.ramp_prediction sets the
two-state master equation (theory.two_state_ramp) beside them, from the phase study's rates.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import repeat
from typing import NamedTuple

import numpy as np
import xarray as xr

from .. import budget
from .. import spec as S
from ..errors import SpecError
from ..labels import Variable, declare, label_model, status_output, status_variable
from ..model import Params
from ..status import Status
from . import Plan, Study
from ._lanes import Reads, cell_column, cell_identity, integrator_note, lane_plan, statistics_variables, step_advice

NUMERICS_VERSION = "hysteresis-1"
STORES_CELLS = True
DIRECTIONS = ("up", "down")
SEGMENT = 50.0      # time units per kernel call inside a window: bounds the phase log (LOG_CAPACITY)
LOG_CAPACITY = 4096  # flowing phases a lane may end per call (Paths.take_phases refuses beyond it)


@dataclass(frozen=True)
class Hysteresis:
    """The continuous ramp: omega from omega_low up to omega_high at rate epsilon and back down."""

    epsilon: np.ndarray = S.key(kind=S.POSITIVE_AXIS, doc="ramp rates, the size of d omega / dt: a dimension")
    omega_low: float = S.key(0.05, kind=S.POSITIVE, doc="where the up ramp starts (from rest at phi_s) and the "
                                                        "down ramp ends")
    omega_high: float = S.key(0.45, kind=S.POSITIVE, doc="where the up ramp turns back (> omega_low)")
    windows: int = S.key(40, kind=S.COUNT, doc="equal bins of omega the order parameters are measured in (>= 2)")


PER_WINDOW = {
    "stop_rate": ("1", "stops per unit time in the window"),
    "f_CF": ("1", "fraction of the window's time inside flowing phases longer than cf_duration"),
    "phi_mean": ("rad", "time average of phi over the window"),
}
CELL_DIMS = ("epsilon", "Delta", "seed")
WINDOW_DIMS = ("direction", *CELL_DIMS, "window")
OUTPUTS = {
    **{name: Variable(WINDOW_DIMS, u, d) for name, (u, d) in PER_WINDOW.items()},
    "switch_omega": Variable(("direction", *CELL_DIMS), "1",
                             "omega of the last stop on the up ramp, of the first stop on the down ramp (NaN: none)"),
    "loop_area_stop_rate": Variable(CELL_DIMS, "1", "sum over windows of (stop_rate up - down) times the window's "
                                                    "width in omega"),
    "loop_area_f_CF": Variable(CELL_DIMS, "1", "sum over windows of (f_CF up - down) times the window's width"),
    "status": status_output(CELL_DIMS),
    # coordinates of its own (the cell axes are _lanes.AXIS_ATTRS')
    "direction": Variable(("direction",), "1", "ramp direction (up first, then down from where it ended)"),
    "window": Variable(("window",), "1", "bin of omega along the ramp"),
    "omega": Variable(("window",), "1", "the window's central rotation rate"),
    "omega_lower": Variable(("window",), "1", "the window's lower edge in omega"),
    "epsilon": Variable(("epsilon",), "1", "ramp rate, the size of d omega / dt"),
}


class HysteresisCell(NamedTuple):
    """One ramp path: its model fields and the values that key it and its streams."""

    params: tuple            # (phi_s, phi_d, delta, Omega0sq)
    epsilon: float
    Delta: float
    seed: int
    base_seed: int

    IDENTITY = ("epsilon", "Delta", "seed")   # the values that key the cell and its streams (cell_identity)
    identity = cell_identity

    @property
    def streams(self):
        return self.base_seed, (self.epsilon, self.Delta, self.seed)


READS = Reads({"integrator": ("dt",), "observables": ("extrema_band", "cf_duration"),
               "hysteresis": ("omega_low", "omega_high", "windows")})


def window_times(epsilon, omega_low, omega_high, windows):
    """(T, the windows' (start, end) times in the path's time order: the up ramp's, then the down ramp's)."""
    T = (omega_high - omega_low) / epsilon
    edges = T * np.arange(windows + 1) / windows
    up = np.stack([edges[:-1], edges[1:]], axis=-1)
    return T, np.concatenate([up, T + up])


def cf_overlap(phases, spans, tau_cf):
    """Time each span (start, end) spends inside flowing phases (start, end) longer than tau_cf."""
    phases = phases[phases[:, 1] - phases[:, 0] > tau_cf]
    if not len(phases):
        return np.zeros(len(spans))
    lo = np.maximum(phases[:, None, 0], spans[None, :, 0])
    hi = np.minimum(phases[:, None, 1], spans[None, :, 1])
    return np.clip(hi - lo, 0.0, None).sum(axis=0)


def hysteresis_cells(cells, dt, observables, ramp):
    """Results of a batch of ramp paths: per path its status, each order parameter as (direction, window) and
    the two switch points. The paths of one epsilon share lanes (a window ends at the same time for each)."""
    out = [None] * len(cells)
    by_rate = {}
    for i, c in enumerate(cells):
        by_rate.setdefault(c.epsilon, []).append(i)
    for epsilon, rows in by_rate.items():
        for i, result in zip(rows, _ramp_paths([cells[i] for i in rows], epsilon, dt, observables, ramp)):
            out[i] = result
    return out


def _ramp_paths(cells, epsilon, dt, observables, ramp):
    from ._paths import Paths

    lo, hi, W = ramp.omega_low, ramp.omega_high, ramp.windows
    width = (hi - lo) / W
    params = [Params(*c.params) for c in cells]
    paths = Paths(params, [c.Delta for c in cells], dt, observables.extrema_band, observables.cf_duration,
                  [c.streams for c in cells]).log_phases(LOG_CAPACITY)
    n = len(cells)
    T, spans = window_times(epsilon, lo, hi, W)
    laws = ((lo, epsilon), (hi + epsilon * T, -epsilon))   # omega(t) = omega + omega_rate t, up then down
    stops, time, phi = np.full((n, 2 * W), np.nan), np.full((n, 2 * W), np.nan), np.full((n, 2 * W), np.nan)
    ends = np.zeros((n, 2 * W))   # where each lane's windows ended: within half a step of the spans' ends
    logged = [[] for _ in range(n)]
    for w, (t0, t1) in enumerate(spans):
        omega, rate = laws[w // W]
        centre = lo + (w % W + 0.5) * width if w < W else hi - (w % W + 0.5) * width
        level = [float(p.phi_CF(centre)) for p in params]
        paths.reset_statistics()
        for t_stop in np.linspace(t0, t1, int(np.ceil((t1 - t0) / SEGMENT)) + 1)[1:]:
            status = paths.run(omega, t_stop, level, rate)
            for i, ph in enumerate(paths.take_phases()):
                logged[i].append(ph)
        ok = status == Status.OK
        a = paths.accs
        stops[ok, w], time[ok, w], phi[ok, w] = a["stops"][ok], a["time"][ok], a["phi"][ok] / a["time"][ok]
        ends[:, w] = paths.t
    results = []
    for i in range(n):
        ph = np.concatenate(logged[i]) if logged[i] else np.zeros((0, 2))
        st = paths.states[i]
        if st["flowing"]:   # the phase still flowing at the end of the down ramp
            ph = np.concatenate([ph, [[st["flow_start"], st["t"]]]])
        lane_spans = np.stack([np.concatenate([[0.0], ends[i, :-1]]), ends[i]], axis=-1)
        f_CF = cf_overlap(ph, lane_spans, observables.cf_duration) / (lane_spans[:, 1] - lane_spans[:, 0])
        stopped = ph[:len(ph) - int(bool(st["flowing"])), 1]
        up, down = stopped[stopped <= T], stopped[stopped > T]
        switch = [lo + epsilon * up.max() if len(up) else np.nan,
                  hi - epsilon * (down.min() - T) if len(down) else np.nan]
        by_direction = {name: np.stack([x[:W], x[W:][::-1]]) for name, x in
                        (("stop_rate", stops[i] / time[i]), ("f_CF", f_CF), ("phi_mean", phi[i]))}
        results.append({"status": int(paths.status[i]), **by_direction, "switch_omega": np.array(switch)})
    return results


def plan(spec) -> Plan:
    sweep, h = spec.sweep, spec.hysteresis
    axes = {"epsilon": xr.DataArray(np.asarray(h.epsilon, float), dims=("epsilon",)),   # labelled by OUTPUTS
            "Delta": sweep.Delta, "seed": np.arange(sweep.seeds)}

    def cells(fields, grid):
        return cell_column(HysteresisCell, fields, map(float, grid["epsilon"]), map(float, grid["Delta"]),
                           map(int, grid["seed"]), repeat(sweep.base_seed))

    view = READS.view(spec)
    lanes = lane_plan(spec, study="hysteresis", numerics=NUMERICS_VERSION, cells=cells, reads=READS, extra={},
                      axes=axes, compute=hysteresis_cells,
                      const=(view["integrator"].dt, view["observables"], view["hysteresis"]), label="ramp paths")
    return lanes._replace(cost=[1.0 / c.epsilon for c in lanes.cells])   # a path's steps go as 1 / epsilon


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    h = spec.hysteresis
    width = (h.omega_high - h.omega_low) / h.windows
    ds = plan.grid.assign(statistics_variables(results, tuple(PER_WINDOW), ("direction", "window")))
    ds = ds.assign(statistics_variables(results, ("switch_omega",), ("direction",)))
    ds = ds.assign(status=status_variable(results)).unstack("cell")
    lower = h.omega_low + width * np.arange(h.windows)
    ds = ds.assign_coords({"direction": xr.DataArray(list(DIRECTIONS), dims=("direction",)),
                           "window": np.arange(h.windows),
                           "omega": ("window", lower + 0.5 * width), "omega_lower": ("window", lower)})
    up, down = ds.sel(direction="up"), ds.sel(direction="down")
    for name in ("stop_rate", "f_CF"):
        ds[f"loop_area_{name}"] = ((up[name] - down[name]) * width).sum("window", min_count=h.windows)
    ds = ds.transpose(*spec.param_dims, "direction", *CELL_DIMS, "window")
    label_model(ds, spec)
    obs = spec.observables
    ds.attrs.update({"integrator": integrator_note(spec.integrator.dt), "extrema_band": obs.extrema_band,
                     "cf_duration": obs.cf_duration, "base_seed": spec.sweep.base_seed,
                     "omega_low": h.omega_low, "omega_high": h.omega_high, "window_width": width})
    return declare(ds, OUTPUTS, spec)


def _steps_per_cell(spec, epsilon) -> float:
    h = spec.hysteresis
    return 2.0 * (h.omega_high - h.omega_low) / epsilon / spec.integrator.dt


def estimate(spec) -> budget.Estimate:
    eps = np.asarray(spec.hysteresis.epsilon, float)
    per_rate = budget.param_sets(spec) * len(spec.sweep.Delta) * spec.sweep.seeds
    cells = per_rate * len(eps)
    steps = per_rate * float(sum(_steps_per_cell(spec, e) for e in eps))
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9,
                           cells * (budget.BYTES_PER_CELL + 2 * spec.hysteresis.windows * len(PER_WINDOW) * 8 * 3),
                           steps_per_cell=_steps_per_cell(spec, float(eps.min())), steps_key="hysteresis.epsilon",
                           kernel_steps=((budget.lanes(per_rate), steps),))


def check(spec) -> None:
    h, dt = spec.hysteresis, spec.integrator.dt
    if not h.omega_high > h.omega_low:
        raise SpecError(spec.path, "hysteresis.omega_high", f"must be > omega_low ({h.omega_low:g}), got "
                                                             f"{h.omega_high:g}")
    if h.windows < 2:
        raise SpecError(spec.path, "hysteresis.windows", f"must be >= 2 (a loop needs bins of omega), got {h.windows}")
    fastest = (h.omega_high - h.omega_low) / h.windows / float(np.max(h.epsilon))
    if fastest < 10 * dt:
        raise SpecError(spec.path, "hysteresis.epsilon", f"{float(np.max(h.epsilon)):g} crosses a window in "
                                                          f"{fastest:.3g} time units, under 10 steps of dt={dt:g}: "
                                                          f"fewer windows or a slower ramp")
    S.check_stable(spec, omega_max=h.omega_high)


def headline(ds) -> dict:
    """The loop area of f_CF, mean over seeds, per (epsilon, Delta)."""
    if any(d in ds.dims for d in ("phi_s", "phi_d", "delta", "Omega0sq")):
        return {}
    area = ds.loop_area_f_CF.mean("seed")
    return {f"loop_area_f_CF_eps{float(e):g}_Delta{float(D):g}": float(area.sel(epsilon=e, Delta=D))
            for e in ds.epsilon.values for D in ds.Delta.values}


STUDY = Study(
    name="hysteresis", doc="continuous noisy ramps of omega up and down: windowed order parameters and loop areas",
    sections={"model": (S.Model, False), "sweep": (S.RampSweep, False), "hysteresis": (Hysteresis, True),
              "integrator": (S.RampIntegrator, False), "observables": (S.Observables, False)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, advice=step_advice, check=check, datasets=("hysteresis",),
    cell=HysteresisCell, outputs=OUTPUTS)
