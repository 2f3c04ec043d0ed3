"""Orchestration: which specs there are, where their datasets go, what is stale, and running them.

The CLI, the benchmark and the tests drive the pipeline through these functions. Study drivers
(and with them numba) are imported only when a spec has to be computed.
"""
from __future__ import annotations

import time
from pathlib import Path

import xarray as xr

from . import store
from .errors import SpecError, UsageError
from .spec import Spec, load


def numerics_version(study: str) -> str:
    from .studies import driver

    return driver(study).NUMERICS_VERSION


def specs_in(experiments) -> list[Spec]:
    """Every spec in a folder, validated; names must be unique (each names a dataset)."""
    paths = sorted(Path(experiments).glob("*.toml"))
    if not paths:
        raise UsageError(f"{experiments}: no experiment specs (*.toml) found")
    specs = [load(p) for p in paths]
    names = {}
    for s in specs:
        if s.name in names:
            raise SpecError(s.path, "name", f"'{s.name}' is also the name in {names[s.name]}")
        names[s.name] = s.path
    return specs


def dataset_path(results, spec: Spec) -> Path:
    return store.dataset_path(results, spec.name)


def state(spec: Spec, path) -> str:
    """'up to date', 'stale' or 'missing' for the dataset of `spec` at `path`."""
    return store.state(path, spec.hash(numerics_version(spec.study)))


def stale(specs, results) -> list[tuple[Spec, Path]]:
    """The specs whose dataset in `results` is not up to date, with that dataset's path."""
    out = []
    for spec in specs:
        path = dataset_path(results, spec)
        if state(spec, path) != "up to date":
            out.append((spec, path))
    return out


def build(spec: Spec, executor) -> tuple[xr.Dataset, float]:
    """Compute a spec's dataset with its provenance; returns (dataset, wall time in s)."""
    from .studies import driver

    study = driver(spec.study)
    t0 = time.perf_counter()
    ds = study.build(spec, executor)
    wall = time.perf_counter() - t0
    ds.attrs.update(store.provenance(spec, study.NUMERICS_VERSION, wall))
    return ds, wall


def run_spec(spec: Spec, out, force=False, workers=None, scheduler=None, quiet=False, say=print) -> bool:
    """Compute spec's dataset into `out` unless it is up to date. Returns True when it computed."""
    from .runner import Executor

    out = Path(out)
    if not force and state(spec, out) == "up to date":
        say(f"{out}: up to date (spec hash {spec.hash(numerics_version(spec.study))}), nothing recomputed")
        return False
    say(f"{out}: computing {spec.study} study '{spec.name}' from {spec.path}")
    with Executor(workers=workers, scheduler=scheduler, progress=not quiet) as ex:
        ds, wall = build(spec, ex)
    store.write(ds, out)
    say(f"{out}: written in {wall:.2f} s")
    return True


def make(experiments, results, workers=None, scheduler=None, say=print) -> tuple[list, list]:
    """Run every stale spec, then regenerate the stale figures. Returns (specs run, figures written)."""
    from . import figures

    specs = specs_in(experiments)
    todo = stale(specs, results)
    for spec, out in todo:
        run_spec(spec, out, workers=workers, scheduler=scheduler, say=say)
    made = figures.make(results, only_stale=True)
    for path in made:
        say(f"{path}: written")
    if not todo and not made:
        say(f"nothing to do: {len(specs)} datasets and their figures are up to date")
    return [s for s, _ in todo], made
