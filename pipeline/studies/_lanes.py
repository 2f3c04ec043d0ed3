"""What the lane-based studies (noisy, ramp, phase) share without their kernels: one plan (the grid, the typed
cells, their labels and store keys from declared reads), the integrator's note and the per-path statistics
as labelled variables. Light to import (no numba): a study module imports it at
the top, and the lanes (_paths) only inside its compute.
"""
from __future__ import annotations

from itertools import repeat
from operator import attrgetter
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import xarray as xr

from ..cells import canonical_columns
from ..gcpause import paused
from ..labels import COUNT_ENCODING, Variable, cell_grid, cf
from ..schemes import SIEM
from ..status import Status
from . import Plan


# The lane studies' canonical step, and the factor beyond which a step is accepted only with a warning.
# bench.step_bias measured the bias of Fig. 3's cells at the canonical step (docs/benchmarks.md, run D):
# up to 1.3e-4 rad on <phi> and 2.5e-4 rad on <phi_max>, under one seed-to-seed standard error; at twice
# the step, up to 1.2 standard errors. The scheme is first order, so the bias grows like dt: at dt = 0.5
# the paths at omega = 0.2 stop 26 % less often.
CANONICAL_DT, DT_FACTOR = 1e-3, 2.0
BIAS_AT_CANONICAL = {"<phi>": 1.3e-4, "<phi_max>": 2.5e-4}   # rad, the largest measured


def step_advice(spec) -> list[str]:
    """A warning line, naming the expected bias, when the spec's step is beyond DT_FACTOR times the canonical."""
    dt = spec.integrator.dt
    if dt <= CANONICAL_DT * DT_FACTOR * (1 + 1e-9):
        return []
    scale = dt / CANONICAL_DT
    bias = ", ".join(f"~{b * scale:.1g} rad on {name}" for name, b in BIAS_AT_CANONICAL.items())
    return [f"{spec.path}: integrator.dt: {dt:g} is {scale:.3g}x the canonical {CANONICAL_DT:g} (warned beyond "
            f"{DT_FACTOR:g}x): expect a bias of {bias}, first order in dt (docs/benchmarks.md, step bias)"]


def integrator_note(dt) -> str:
    return f"{SIEM.summary} (strong order {SIEM.order:g}), dt={dt:g}, lockstep lanes, SFC64 streams"


# CF attributes of the per-path statistics, shared by the noisy and ramp datasets.
STAT_ATTRS = {
    "phi_mean": ("rad", "time average of phi (rest phases included)"),
    "phi_std": ("rad", "standard deviation of phi in time"),
    "v_mean": ("1", "time average of v"),
    "stuck_fraction": ("1", "fraction of time at rest"),
    "n_avalanches": ("1", "number of stops"),
    "phi_max_mean": ("rad", "mean maximum of phi between crossings of the band phi_CF +- extrema_band"),
    "phi_min_mean": ("rad", "mean minimum of phi between crossings of the band phi_CF +- extrema_band"),
    "n_phi_max": ("1", "number of maxima of phi behind phi_max_mean"),
    "longest_streak": ("1", "longest run of successive avalanches (no flowing phase longer than cf_duration)"),
    "longest_flow": ("1", "longest flowing phase (time)"),
    "bridge_stops_expected": ("1", "sum of the Brownian-bridge crossing chances over the steps that test "
                                   "one: the expected number of bridge stops"),
}
COUNTS = ("n_avalanches", "n_phi_max", "longest_streak")   # integers on disk (labels.COUNT_ENCODING)


def statistics_variables(results, names, extra_dims=()) -> dict:
    """Per-path statistics over 'cell' (and `extra_dims`), NaN where a cell failed; their labels and encoding
    come from their declaration (stat_outputs)."""
    failed = np.array([r["status"] != Status.OK for r in results])
    out = {}
    for name in names:
        values = np.array([r[name] for r in results], dtype=float)
        values[failed] = np.nan
        out[name] = xr.DataArray(values, dims=("cell", *extra_dims))
    return out


def stat_outputs(names, dims, suffix="", attrs=STAT_ATTRS) -> dict:
    """The declarations (labels.Variable) of per-path statistics over `dims`; counts are integers on disk.
    attrs: name -> (units, long_name)."""
    return {name: Variable(tuple(dims), attrs[name][0], attrs[name][1] + suffix,
                           encoding=COUNT_ENCODING if name in COUNTS else {}) for name in names}


# ------------------------------------------------------------------------ one plan for every lane study

def cell_identity(cell) -> dict:
    """{name: value} of the cell's IDENTITY: the values that key it in the store and seed its streams (every
    lane cell type names them in IDENTITY and takes this as its identity())."""
    return {name: getattr(cell, name) for name in cell.IDENTITY}


class PathCell(NamedTuple):
    """One path of a lane study over (omega, Delta, seed): its model fields and the values that key it and its
    streams (the phase study's cell; a study with more per cell declares its own, as noisy does)."""

    params: tuple            # (phi_s, phi_d, delta, Omega0sq)
    omega: float
    Delta: float
    seed: int
    base_seed: int

    IDENTITY = ("omega", "Delta", "seed")   # the values that key the cell and its streams (cell_identity)
    identity = cell_identity

    @property
    def streams(self):
        return self.base_seed, (self.omega, self.Delta, self.seed)


class Reads(NamedTuple):
    """What a lane study's compute reads of its spec, declared once: {section: (key, ...)}. The cell's store
    key hashes exactly these values (and the cell's own), and compute gets a view of exactly these keys,
    so a key it does not declare can neither reach its numbers nor change its cells' keys."""

    sections: dict

    def values(self, spec) -> dict:
        return {section: {k: _plain(getattr(getattr(spec, section), k)) for k in keys}
                for section, keys in self.sections.items()}

    def view(self, spec) -> dict:
        """{section: a namespace of its declared keys} (picklable: it travels to dask workers)."""
        return {section: SimpleNamespace(**{k: getattr(getattr(spec, section), k) for k in keys})
                for section, keys in self.sections.items()}


AXIS_ATTRS = {
    "omega": ("1", "dimensionless rotation rate of the drum"),
    "Delta": ("1", "strength of the Langevin force"),
    "seed": ("1", "realisation index (stream keyed by cell values)"),
}


def lane_plan(spec, *, study: str, numerics: str, axes: dict, cells, reads: Reads, extra: dict, compute,
              const: tuple, label: str = "paths") -> Plan:
    """The Plan of a lane study: its cell grid (every swept model parameter, then `axes`: name -> values, or
    a labelled DataArray), one cell per grid point, its warning label, and its store key's values.

    cells(fields, grid): the study's typed cells (NamedTuples with an `identity()` of the values that key them
    and their streams), one per grid point, from the model fields (phi_s, phi_d, delta, Omega0sq) of each point
    and the grid's columns {dim: [value of each point]}; `cell_column` builds them column by column.
    The store key hashes the study, its numerics version, the fields, the cell's identity, its base_seed, the
    declared `reads` and `extra` (values the study derives from its spec, e.g. a default resolved).
    """
    coords = {name: (values if isinstance(values, xr.DataArray) else
                     cf(values, (name,), *AXIS_ATTRS[name])) for name, values in axes.items()}
    grid = cell_grid(spec, coords)
    index = grid.indexes["cell"]
    dims, n_params = list(index.names), len(spec.param_dims)
    # The grid's points as Python values, column by column, and the cells made column by column too
    # (iterating the MultiIndex, or a dict and a call a point, was most of the time of planning 1e6 cells).
    columns = [np.array(level.tolist(), dtype=object)[codes].tolist() for level, codes in zip(index.levels, index.codes)]
    with paused():
        points = list(zip(*columns[:n_params])) if n_params else [()] * len(index)
        fields_of = {}
        for values in dict.fromkeys(points):
            p = spec.params_at(dict(zip(dims[:n_params], values)))
            fields_of[values] = (p.phi_s, p.phi_d, p.delta, p.Omega0sq)
        made = cells(list(map(fields_of.__getitem__, points)), dict(zip(dims, columns)))
        what = canonical_columns({"study": study, "numerics": numerics, **reads.values(spec), **extra},
                                 {"params": [c.params for c in made], **_identity_columns(made),
                                  "base_seed": [c.base_seed for c in made]})
    return Plan(made, what, CellLabels(made, spec.param_dims), compute, const, label, grid, batched=True)


def path_cells(cls, fields, grid, base_seed) -> list:
    """Cells of a type whose fields are (params, omega, Delta, seed, base_seed) over an (omega, Delta, seed) grid."""
    return cell_column(cls, fields, map(float, grid["omega"]), map(float, grid["Delta"]), map(int, grid["seed"]),
                       repeat(base_seed))


def cell_column(cls, *columns) -> list:
    """[cls(*values) for values in zip(*columns)]: a cell type's instances from its fields' columns (iterables
    of one length; a value all cells share as itertools.repeat(value))."""
    return list(map(cls._make, zip(*columns)))


def _identity_columns(cells) -> dict:
    """{name: [each cell's value]} of the cells' identities: read as attributes where the cell type names them
    in IDENTITY (a dict a cell was a fifth of planning 1e6 cells), else from each identity()."""
    if not cells:
        return {}
    if hasattr(cells[0], "IDENTITY"):
        return {name: list(map(attrgetter(name), cells)) for name in cells[0].IDENTITY}
    identities = [c.identity() for c in cells]
    return {name: [i[name] for i in identities] for name in identities[0]}


class CellLabels:
    """How a warning names each cell of a lane plan ("omega=0.3, Delta=0.05, seed=2"), made only for the cells
    a warning names."""

    def __init__(self, cells, param_dims):
        self.cells, self.param_dims = cells, list(param_dims)

    def __len__(self):
        return len(self.cells)

    def __getitem__(self, i) -> str:
        c = self.cells[i]
        fields = dict(zip(("phi_s", "phi_d", "delta", "Omega0sq"), c.params))
        return ", ".join([*(f"{d}={fields[d]:g}" for d in self.param_dims),
                          *(f"{k}={v}" if isinstance(v, str) else f"{k}={v:g}" for k, v in c.identity().items())])


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple):
        return list(x)
    if isinstance(x, np.generic):
        return x.item()
    return x


def cell_per_task_plan(spec, *, study: str, numerics: str, reads: Reads, section: str, compute) -> Plan:
    """The plan of a study whose every (omega, Delta, seed) cell is seconds of work (the splitting studies): a
    PathCell a task, so that every worker stays busy; compute(cell, the section's view) -> the cell's dict."""
    sweep = spec.sweep

    def cells(fields, grid):
        return path_cells(PathCell, fields, grid, sweep.base_seed)

    lanes = lane_plan(spec, study=study, numerics=numerics, cells=cells, reads=reads, extra={},
                      axes={"omega": sweep.omega, "Delta": sweep.Delta, "seed": np.arange(sweep.seeds)},
                      compute=compute, const=(reads.view(spec)[section],), label="cells")
    return lanes._replace(batched=False)


def check_splitting(spec, section: str) -> None:
    """The refusals every AMS section shares (its replicas, killed, runs and levels), before anything runs."""
    from ..errors import SpecError

    s = getattr(spec, section)
    if s.replicas < 2:
        raise SpecError(spec.path, f"{section}.replicas", f"must be >= 2, got {s.replicas}")
    if s.runs < 2:
        raise SpecError(spec.path, f"{section}.runs", f"must be >= 2 (the standard error is their spread), got {s.runs}")
    if not s.killed < s.replicas:
        raise SpecError(spec.path, f"{section}.killed", f"must be < replicas ({s.replicas}), got {s.killed}")
    if s.levels < 2:
        raise SpecError(spec.path, f"{section}.levels", f"must be >= 2, got {s.levels}")


def per_cell_headline(variable: str):
    """headline(ds) of an (omega, Delta) study of one seed: `variable` at each cell, named by its omega and
    Delta; none where a model parameter is swept."""
    from ..model import KEYS

    def headline(ds) -> dict:
        if any(d in ds.dims for d in KEYS):
            return {}
        d = ds.isel(seed=0)
        return {f"{variable}_omega{float(w):g}_Delta{float(D):g}": float(d[variable].sel(omega=w, Delta=D))
                for w in d.omega.values for D in d.Delta.values}
    return headline
