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


def git_commit() -> str:
    """HEAD of the checkout the package runs from ('+dirty' when modified), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                              text=True, timeout=5)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True, timeout=5)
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
    for key, value in vars(spec.model).items():
        if value is not None:
            attrs[key] = float(value)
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


def label_params(ds: xr.Dataset, spec) -> xr.Dataset:
    """Coordinates for the model parameters a spec sweeps (dimensions of the dataset)."""
    for d in spec.param_dims:
        ds.coords[d] = cf(getattr(spec.sweep, d), (d,), "rad" if d.startswith("phi") else "1", f"model parameter {d}")
    return ds
