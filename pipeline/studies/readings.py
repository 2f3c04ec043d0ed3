"""Readings study (issue 20, item 3): which reading of the paper gives its omega_T ~ 0.35 and its noisy statements?

The printed model gives omega_T = 0.2271. Two readings reproduce 0.35 (docs/results.md): delta ~ 0.0293
with an exact integration, or delta = 0.1 with explicit Euler at dt ~ 0.036; and the paper's noise may
have been added per step. This study runs the grid of them side by side:

  delta            swept in [sweep] (0.1 printed, 0.0293 the value that gives 0.35 exactly)
  scheme, dt       siem at the canonical step, or explicit Euler-Maruyama at the coarse one (a pair each)
  noise            the convention behind Delta: "langevin", <zeta(t) zeta(t')> = Delta^2 delta(t - t') as
                   Eq. (4) states it, so a step adds Delta sqrt(dt) xi; or "per_step", zeta ~ N(0, Delta^2)
                   drawn once a step and added as zeta dt, so a step adds Delta dt xi: the Langevin force of
                   strength Delta sqrt(dt) (EFFECTIVE_DELTA)

Each cell is one path of the phase study's kernel and bookkeeping (phase.phase_cells) at the reading's
scheme, step and effective noise, keyed by (omega, Delta, seed) and the reading: the readings of one
(omega, Delta, seed) draw the same normals, so their differences are the readings' and not the draws'.
From the stored counts the assembly gives, per reading: the deterministic omega_T of the scheme at its
step (deterministic.omega_T_of_sweep), the N-avalanche transitions, the omega where f_CF = 1/2, and the
width <phi_max> - <phi_min> at width_omega.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from itertools import repeat
from typing import NamedTuple

import numpy as np
import xarray as xr

from .. import budget
from .. import spec as S
from ..errors import SpecError
from ..observables import crossing, seed_mean
from ..labels import Variable, cf, declare, label_model, over_cells, status_output, status_variable
from ..schemes import BY_NAME, EULER_MARUYAMA, NOISY, SIEM
from ..status import Status
from . import Plan, Study, phase
from ._lanes import Reads, cell_column, cell_identity, lane_plan, statistics_variables

NUMERICS_VERSION = "readings-1"
STORES_CELLS = True
NOISE_CONVENTIONS = ("langevin", "per_step")
DETERMINISTIC_PART = {SIEM.name: "semi_implicit_euler", EULER_MARUYAMA.name: "euler"}   # the scheme at Delta = 0
OMEGA_T_T_MAX = 1e4   # the deterministic avalanche gives up after this long (the schemes study's default)
OMEGA_T_GRID = np.linspace(0.05, 2.0, 40).round(12)   # brackets omega_T from the printed model's to 0.9


def effective_Delta(Delta: float, noise: str, dt: float) -> float:
    """The strength of the Langevin force that a convention's Delta amounts to at step dt."""
    return Delta if noise == "langevin" else Delta * math.sqrt(dt)


def _steps(path, key, value):
    if not isinstance(value, list) or not value:
        raise SpecError(path, key, "must be a non-empty list of numbers > 0, one per scheme")
    return tuple(float(S._number(path, f"{key}[{i}]", v, positive=True)) for i, v in enumerate(value))


@dataclass(frozen=True)
class Readings:
    """The readings, and how each path runs and is measured (the phase study's definitions)."""

    scheme: tuple = S.key(kind=S.Kind("list of distinct noisy schemes (siem, euler_maruyama)",
                                      S.distinct_list_of(tuple(s.name for s in NOISY), "noisy schemes")),
                          doc="the noisy integrators: siem (semi-implicit), euler_maruyama (explicit)")
    dt: tuple = S.key(kind=S.Kind("list of numbers > 0, one per scheme", _steps), units="1/sqrt(g a)",
                      doc="the step of each scheme, in order")
    noise: tuple = S.key(NOISE_CONVENTIONS, kind=S.Kind("list of distinct conventions (langevin, per_step)",
                                                        S.distinct_list_of(NOISE_CONVENTIONS, "conventions")),
                         units="Delta in g (g a)^(-1/4) (langevin, a white-noise strength) or g (per_step)",
                         doc="what Delta means: langevin, a step adds Delta sqrt(dt) xi (Eq. 4); per_step, "
                             "zeta ~ N(0, Delta^2) added as zeta dt, an effective Delta sqrt(dt)")
    t_end: float = S.key(8200.0, kind=S.POSITIVE, doc="simulated time per path")
    transient: float = S.key(200.0, kind=S.NONNEGATIVE, doc="discarded before any count; < t_end")
    cf_duration: float = S.key(50.0, kind=S.POSITIVE, doc="a flowing phase longer than this is continuous flow")
    criterion: tuple = S.key((25, 200), kind=S.CRITERIA,
                             doc="N of 'at least N successive avalanches' in the measured window (paper: 200)")
    width_omega: float = S.key(1.0, kind=S.POSITIVE, doc="the omega of the sweep where the width is reported")
    omega_T_grid: np.ndarray | None = S.key(None, kind=S.POSITIVE_AXIS,
                                            doc="the omega grid that brackets each scheme's deterministic omega_T "
                                                "(default 0.05, 0.10, ..., 2.0)")


class ReadingCell(NamedTuple):
    params: tuple            # (phi_s, phi_d, delta, Omega0sq)
    scheme: str
    noise: str
    omega: float
    Delta: float
    seed: int
    base_seed: int

    IDENTITY = ("scheme", "noise", "omega", "Delta", "seed")   # the values that key the cell and its streams (cell_identity)
    identity = cell_identity

    @property
    def streams(self):   # shared by the readings of one (omega, Delta, seed): common random numbers
        return self.base_seed, (self.omega, self.Delta, self.seed)


READS = Reads({"readings": ("scheme", "dt", "t_end", "transient", "cf_duration", "criterion")})
READING = ("scheme", "noise")
CELL_DIMS = ("scheme", "noise", "omega", "Delta", "seed")
PER_READING = ("scheme", "noise", "Delta")
OUTPUTS = {
    "status": status_output(CELL_DIMS),
    "n_stops": Variable(CELL_DIMS, "1", "stops in the measured window"),
    "cf_time": Variable(CELL_DIMS, "1", "time inside flowing phases longer than cf_duration"),
    "longest_streak": Variable(CELL_DIMS, "1", "longest run of successive avalanches in the measured window"),
    "phi_max_mean": Variable(CELL_DIMS, "rad", "mean maximum of phi between crossings of phi_CF +- 0.01"),
    "phi_min_mean": Variable(CELL_DIMS, "rad", "mean minimum of phi between crossings of phi_CF +- 0.01"),
    "n_phi_max": Variable(CELL_DIMS, "1", "maxima behind phi_max_mean"),
    "phi_std": Variable(CELL_DIMS, "rad", "standard deviation of phi in time"),
    "f_CF": Variable(("scheme", "noise", "omega", "Delta"), "1",
                     "fraction of time in continuous-flow episodes, seeds pooled"),
    "avalanching": Variable(("scheme", "noise", "omega", "Delta", "criterion"), "1",
                            "fraction of seeds whose measured window holds `criterion` successive avalanches"),
    "omega_T": Variable(("scheme",), "1", "deterministic transition of the scheme's Delta = 0 part at its step",
                        {"comment": "root of v_min(omega) on the sweep's omega grid (deterministic.omega_T_of_sweep)"}),
    "transition": Variable((*PER_READING, "criterion"), "1",
                           "largest omega where at least half the seeds hold `criterion` successive avalanches"),
    "f_CF_crossing": Variable((*PER_READING, "f_CF_level"), "1",
                              "omega where f_CF first crosses f_CF_level (linear between grid points)"),
    "width": Variable(PER_READING, "rad", "<phi_max> - <phi_min> at width_omega, mean over the seeds"),
    "width_se": Variable(PER_READING, "rad", "its standard error over the seeds"),
    "width_rayleigh": Variable(PER_READING, "rad", "sqrt(2 pi) x the standard deviation of phi at width_omega, "
                               "seeds' mean: 2 E[A] of a narrow-band oscillation, no trigger band"),
    "width_rayleigh_se": Variable(PER_READING, "rad", "its standard error over the seeds"),
    "Delta_effective": Variable(PER_READING, "1", "strength of the Langevin force the kernel gets"),
    # coordinates of its own (omega, Delta, seed are _lanes.AXIS_ATTRS')
    "scheme": Variable(("scheme",), "1", "noisy integrator"),
    "dt": Variable(("scheme",), "1/sqrt(g a)", "step of the scheme"),
    "noise": Variable(("noise",), "1", "noise convention: what Delta means"),
    "criterion": Variable(("criterion",), "1", "N of the N-successive-avalanche criterion"),
    "f_CF_level": Variable(("f_CF_level",), "1", "a level of f_CF: 1/2, and the intermittent band's ends"),
}
F_CF_LEVELS = (0.1, 0.5, 0.9)   # the phase study's regimes (avalanching below 0.1, continuous above 0.9), and 1/2


def reading_cells(cells, readings, dt_of):
    """A batch of cells, as one ensemble of lanes per scheme (a call shares its step and scheme)."""
    out = [None] * len(cells)
    measured = readings.t_end - readings.transient
    for scheme in sorted({c.scheme for c in cells}):
        rows = [i for i, c in enumerate(cells) if c.scheme == scheme]
        dt = dt_of[scheme]
        integrator = SimpleNamespace(dt=dt, t_end=readings.t_end, transient=readings.transient)
        noise = [effective_Delta(cells[i].Delta, cells[i].noise, dt) for i in rows]
        results = phase.phase_cells([cells[i] for i in rows], integrator, [readings.cf_duration], readings.criterion,
                                    [measured], Delta=noise, explicit=scheme == EULER_MARUYAMA.name, extremes=True)
        for i, r in zip(rows, results):
            out[i] = {"status": r["status"], "n_stops": float(r["n_stops"]), "cf_time": float(r["cf_time"][0]),
                      "longest_streak": float(r["longest_streak"][0]),
                      **{k: float(r[k]) for k in phase.EXTREMES}}
    return out


def plan(spec) -> Plan:
    sweep, readings = spec.sweep, spec.readings
    schemes = cf(list(readings.scheme), ("scheme",), "1", "noisy integrator")
    noise = cf(list(readings.noise), ("noise",), "1", "noise convention: what Delta means")

    def cells(fields, grid):
        return cell_column(ReadingCell, fields, grid["scheme"], grid["noise"], map(float, grid["omega"]),
                           map(float, grid["Delta"]), map(int, grid["seed"]), repeat(sweep.base_seed))

    return lane_plan(spec, study="readings", numerics=NUMERICS_VERSION, cells=cells, reads=READS, extra={},
                     axes={"scheme": schemes, "noise": noise, "omega": sweep.omega, "Delta": sweep.Delta,
                           "seed": np.arange(sweep.seeds)},
                     compute=reading_cells, const=(READS.view(spec)["readings"], dict(zip(readings.scheme, readings.dt))))


def assemble(spec, plan: Plan, results, executor=None) -> xr.Dataset:
    readings = spec.readings
    ds = plan.grid.assign(status=status_variable(results))
    ds = ds.assign(statistics_variables(results, ["n_stops", "cf_time", "longest_streak", *phase.EXTREMES]))
    ds = ds.unstack("cell").transpose(*spec.param_dims, *CELL_DIMS)
    ds.coords["dt"] = ("scheme", np.asarray(readings.dt, float))
    ds.coords["criterion"] = ("criterion", np.asarray(readings.criterion))
    label_model(ds, spec)
    measured = readings.t_end - readings.transient
    ok = ds.status == Status.OK
    n_ok = ok.sum("seed").where(ok.any("seed"))   # seeds that count; NaN where none does
    ds["f_CF"] = ds.cf_time.sum("seed", min_count=1) / (measured * n_ok)
    streak = xr.concat([ds.longest_streak >= N for N in readings.criterion], dim=ds.criterion)
    ds["avalanching"] = streak.where(ok).sum("seed") / n_ok
    ds["avalanching"] = ds.avalanching.transpose(*spec.param_dims, "scheme", "noise", "omega", "Delta", "criterion")
    ds["transition"] = ds.omega.where(ds.avalanching >= 0.5).max("omega")
    levels = xr.DataArray(list(F_CF_LEVELS), dims="f_CF_level")
    ds["f_CF_crossing"] = xr.apply_ufunc(_crossing, ds.f_CF, levels, input_core_dims=[["omega"], []], vectorize=True,
                                         kwargs={"omega": ds.omega.values}).transpose(..., "f_CF_level")
    ds.coords["f_CF_level"] = levels
    at = ds.sel(omega=readings.width_omega)
    ds["width"], ds["width_se"] = seed_mean((at.phi_max_mean - at.phi_min_mean).where(at.n_stops == 0))
    # Below the trigger's band the extremes are not recorded; the narrow-band oscillation's 2 E[A] is
    # sqrt(2 pi) sigma_phi (Rayleigh amplitude), which needs no band.
    ds["width_rayleigh"], ds["width_rayleigh_se"] = seed_mean(math.sqrt(2 * math.pi) * at.phi_std.where(at.n_stops == 0))
    ds["Delta_effective"] = xr.apply_ufunc(np.vectorize(effective_Delta), ds.Delta, ds.noise, ds.dt).transpose(
        *PER_READING)
    ds["omega_T"] = _omega_T(spec, ds)
    ds.attrs.update({"integrator": "; ".join(f"{s}: {BY_NAME[s].summary}, dt={dt:g}"
                                             for s, dt in zip(readings.scheme, readings.dt)),
                     "base_seed": spec.sweep.base_seed, "measured_time": measured,
                     "cf_duration": readings.cf_duration, "width_omega": readings.width_omega})
    return declare(ds, OUTPUTS, spec)


def _omega_T(spec, ds) -> xr.DataArray:
    """The deterministic omega_T of each (model parameters, scheme) at its step, on the sweep's omega grid."""
    from .deterministic import omega_T_of_sweep, rk4_config

    dt_of = dict(zip(spec.readings.scheme, spec.readings.dt))
    grid = spec.readings.omega_T_grid if spec.readings.omega_T_grid is not None else OMEGA_T_GRID

    def omega_T(p, c):
        cfg = rk4_config(dt_of[c["scheme"]], OMEGA_T_T_MAX, DETERMINISTIC_PART[c["scheme"]])
        status, value = omega_T_of_sweep(p.coefficients(), grid, cfg)
        return value if status == Status.OK else np.nan

    return over_cells(spec, {"scheme": ds.scheme}, omega_T)


def _crossing(f, level, omega):
    at = crossing(omega, f, level)
    return np.nan if at is None else at


def estimate(spec) -> budget.Estimate:
    sweep, readings = spec.sweep, spec.readings
    per_reading = budget.param_sets(spec) * len(readings.noise) * len(sweep.omega) * len(sweep.Delta) * sweep.seeds
    cells = per_reading * len(readings.scheme)
    steps = per_reading * sum(readings.t_end / dt for dt in readings.dt)
    return budget.Estimate(cells, steps, steps * budget.NS_PER_NOISY_STEP * 1e-9, cells * budget.BYTES_PER_CELL,
                           steps_per_cell=steps / cells, kernel_steps=((budget.lanes(cells), steps),))


def check(spec) -> None:
    readings = spec.readings
    if len(readings.dt) != len(readings.scheme):
        raise SpecError(spec.path, "readings.dt", f"must give one step per scheme ({len(readings.scheme)}), "
                                                  f"got {len(readings.dt)}")
    if readings.transient >= readings.t_end:
        raise SpecError(spec.path, "readings.transient", f"must be < t_end ({readings.t_end:g}), got "
                                                         f"{readings.transient:g}")
    for i, dt in enumerate(readings.dt):
        if dt >= readings.t_end - readings.transient:
            raise SpecError(spec.path, f"readings.dt[{i}]", "must be smaller than the measured time t_end - transient")
        S.check_stable(spec, dt, f"readings.dt[{i}]")
    if not np.any(np.isclose(spec.sweep.omega, readings.width_omega, rtol=0, atol=1e-12)):
        raise SpecError(spec.path, "readings.width_omega", f"{readings.width_omega:g} is not in sweep.omega")
    if not np.all(spec.sweep.Delta > 0):
        raise SpecError(spec.path, "sweep.Delta", "must be > 0: the readings differ in what the noise means")


def headline(ds) -> dict:
    """Per reading at the first Delta (and the first model parameters): the deterministic omega_T and the
    paper's N = 200 transition (the largest criterion)."""
    first = {d: 0 for d in ("phi_s", "phi_d", "delta", "Omega0sq", "Delta") if d in ds.dims}
    d = ds.isel(first)
    N = int(d.criterion.max())
    out = {}
    for s in d.scheme.values:
        out[f"omega_T_{s}"] = float(d.omega_T.sel(scheme=s))
        for n in d.noise.values:
            out[f"transition_N{N}_{s}_{n}"] = float(d.transition.sel(scheme=s, noise=n, criterion=N))
    return out


STUDY = Study(
    name="readings", doc="the readings of the paper's 0.35: delta x scheme x noise convention, side by side",
    sections={"model": (S.Model, False), "sweep": (S.NoisySweep, False), "readings": (Readings, True)},
    numerics_version=NUMERICS_VERSION, stores_cells=STORES_CELLS, plan=plan, assemble=assemble,
    estimate=estimate, headline=headline, check=check, datasets=("readings",), cell=ReadingCell, outputs=OUTPUTS)
