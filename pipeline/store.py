"""The netCDF store: provenance, atomic writes, and reuse of up-to-date datasets.

A dataset is up to date when its stored `spec_hash` (canonical spec + the study's numerics
version) equals the one its spec gives now. Writes go to a temporary file in the target
folder, renamed into place once complete.
"""
from __future__ import annotations

import datetime as _dt
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

from . import __version__
from .model import default_Omega0sq


def git_commit() -> str:
    """HEAD of the checkout the package runs from, '+dirty' when its tracked files outside results/ are
    modified (datasets and figures are outputs, not code), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if top.returncode != 0 or head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)results"], cwd=top.stdout.strip(), capture_output=True, text=True,
                               timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(spec, numerics_version: str, wall_time_s: float) -> dict:
    attrs = {
        "Conventions": "CF-1.10",
        "title": f"drumflow {spec.study} study '{spec.name}'",
        "study": spec.study,
        "spec_name": spec.name,
        "spec_path": spec.path,
        "spec_text": spec.text,
        "spec_hash": spec.hash(numerics_version),
        "numerics_version": numerics_version,
        "drumflow_version": __version__,
        "git_commit": git_commit(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": float(round(wall_time_s, 3)),
    }
    if spec.integrator is not None:
        for key, value in vars(spec.integrator).items():
            attrs[f"integrator_{key}"] = value
    return attrs


def write(ds: xr.Dataset, path) -> Path:
    """Write ds to path atomically: complete file or no file, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def dataset_path(results, name: str) -> Path:
    """Where the dataset called `name` lives: RESULTS/<name>.nc (the one place this rule is written)."""
    return Path(results) / f"{name}.nc"


def read(path) -> xr.Dataset:
    """Load a dataset fully into memory (the file is closed on return)."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def stored_hash(path) -> str | None:
    path = Path(path)
    if not path.exists():
        return None
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.attrs.get("spec_hash")
    except (OSError, ValueError):
        return None


def state(path, spec_hash: str) -> str:
    """'up to date', 'stale' or 'missing'."""
    stored = stored_hash(path)
    if stored is None:
        return "missing"
    return "up to date" if stored == spec_hash else "stale"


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
