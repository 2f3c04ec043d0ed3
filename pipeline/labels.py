"""Labelling: how a study's numbers become a labelled dataset. CF attributes on every variable, the cell grid
of a sweep (every swept model parameter and the study's own axes, stacked along 'cell'), the status
variable of the cells' outcomes, and the model parameters as coordinates.

No I/O and no numba: study drivers label with it, and the store writes what they label.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import xarray as xr

from .model import default_Omega0sq
from .status import Status


def cf(da: xr.DataArray | np.ndarray, dims, units: str, long_name: str, **attrs):
    """A DataArray with CF attributes (units, long_name) attached."""
    return xr.DataArray(da, dims=dims, attrs={"units": units, "long_name": long_name, **attrs})


PARAM_ATTRS = {
    "phi_s": ("rad", "maximum angle of repose phi_s"),
    "phi_d": ("rad", "dynamic angle phi_d = arctan(b0)"),
    "delta": ("1", "friction nonlinearity delta"),
    "Omega0sq": ("1", "Omega0sq (1/cos(phi_d) unless given)"),
}


def cell_grid(spec, axes: dict) -> xr.Dataset:
    """The cells of a sweep: every combination of the swept model parameters (outer dimensions first)
    and the study's own `axes` (name -> labelled DataArray), stacked along one dimension 'cell'.

    A driver maps its cell function over the grid's `cell` index and assigns the results along
    'cell'; unstack('cell') then labels them with every swept dimension.
    """
    coords = {d: cf(getattr(spec.sweep, d), (d,), *PARAM_ATTRS[d]) for d in spec.param_dims}
    coords.update(axes)
    return xr.Dataset(coords=coords).stack(cell=list(coords))


def cell_values(grid: xr.Dataset) -> list[dict]:
    """Each cell of a stacked grid as {dimension: value}, in grid order."""
    index = grid.indexes["cell"]
    return [dict(zip(index.names, values)) for values in index]


def over_cells(spec, axes: dict, fn) -> xr.DataArray:
    """fn(params, cell) for every cell of cell_grid(spec, axes), labelled by its dimensions."""
    grid = cell_grid(spec, axes)
    values = [fn(spec.params_at(c), c) for c in cell_values(grid)]
    return grid.assign(value=("cell", np.asarray(values, dtype=float))).unstack("cell")["value"]


STATUS_FLAGS = {"flag_values": np.array([s.value for s in Status], dtype=np.int8),
                "flag_meanings": " ".join(s.name.lower() for s in Status)}


def status_variable(results) -> xr.DataArray:
    """Each cell's outcome over 'cell', as CF flags naming every Status."""
    return cf(np.array([r["status"] for r in results], dtype=np.int8), "cell", "1", "outcome of the cell",
              **STATUS_FLAGS)


def status_output(dims) -> "Variable":
    """The declaration of a study's `status` variable over its cells' dimensions."""
    return Variable(tuple(dims), "1", "outcome of the cell", STATUS_FLAGS)


def label_model(ds: xr.Dataset, spec) -> xr.Dataset:
    """Every model parameter as a coordinate: a dimension where swept, a scalar otherwise, so that
    ds.phi_s works either way. Omega0sq is the resolved value (a coordinate along phi_d where its
    default 1/cos(phi_d) follows a swept phi_d)."""
    for k in ("phi_s", "phi_d", "delta"):
        if k not in spec.param_dims:
            ds.coords[k] = cf(float(getattr(spec.model, k)), (), *PARAM_ATTRS[k])
    if "Omega0sq" not in spec.param_dims:
        if spec.model.Omega0sq is not None:
            ds.coords["Omega0sq"] = cf(float(spec.model.Omega0sq), (), *PARAM_ATTRS["Omega0sq"])
        elif "phi_d" in spec.param_dims:
            ds.coords["Omega0sq"] = cf(default_Omega0sq(spec.sweep.phi_d), ("phi_d",), *PARAM_ATTRS["Omega0sq"])
        else:
            ds.coords["Omega0sq"] = cf(float(default_Omega0sq(spec.model.phi_d)), (), *PARAM_ATTRS["Omega0sq"])
    return ds


COUNT_ENCODING = {"dtype": "int32", "_FillValue": np.int32(-1)}   # a count on disk: -1 marks a failed cell


class Variable(NamedTuple):
    """An output variable of a study, declared once (as xarray-simlab's variable(intent="out")).

    dims: the study's own dimensions in the dataset's order; the swept model parameters come before them,
    and a dimension in parentheses, "(time_per_step)", is there only when the spec sweeps it. units,
    long_name: CF attributes; attrs: further static attributes (flags, comments); encoding: netCDF encoding
    (an integer dtype and its fill value for counts). Values that depend on the data (an observed order)
    are set by the assembly itself.
    """

    dims: tuple
    units: str
    long_name: str
    attrs: dict = {}
    encoding: dict = {}

    def own_dims(self, present) -> tuple:
        """The declared dimensions that a dataset whose variable has dims `present` must show."""
        return tuple(d.strip("()") for d in self.dims if not d.startswith("(") or d.strip("()") in present)


def declare(ds: xr.Dataset, outputs: dict, spec) -> xr.Dataset:
    """Put every declared variable's CF attributes and encoding on `ds` (in place), after checking that each
    data variable is declared, with the declared dimensions. A mismatch is a bug of the study, said in
    one line naming the variable."""
    undeclared = [name for name in ds.data_vars if name not in outputs]
    if undeclared:
        raise RuntimeError(f"{ds.attrs.get('study', 'study')}: output {undeclared[0]!r} is not declared")
    for name, var in outputs.items():
        if name not in ds.variables:
            continue   # an optional output (a trajectory no cell recorded)
        present = ds[name].dims
        own = tuple(d for d in present if d not in spec.param_dims)
        if own != var.own_dims(present):
            raise RuntimeError(f"output {name!r} has dimensions {own}, declared {var.dims}")
        ds[name].attrs.update({"units": var.units, "long_name": var.long_name, **var.attrs})
        ds[name].encoding.update(var.encoding)
    return ds


def outputs_markdown(studies) -> str:
    """docs/datasets.md's tables, generated from each study's declared outputs (studies: name -> Study)."""
    lines = ["<!-- generated by pipeline.labels.outputs_markdown(studies.registry()); tests/test_studies.py "
             "checks it -->"]
    for name, study in studies.items():
        lines += ["", f"## {name}", "", study.doc[:1].upper() + study.doc[1:] + "." if study.doc else "", "",
                  "| variable | dimensions | units | meaning |", "|---|---|---|---|"]
        for var_name, var in study.outputs.items():
            dims = ", ".join(var.dims) if var.dims else "—"
            lines.append(f"| `{var_name}` | {dims} | {var.units} | {var.long_name} |")
    return "\n".join(lines) + "\n"
