"""The Python API, importable as `drumflow`: run a spec, open a dataset, load a spec, draw a figure.

    >>> import drumflow
    >>> spec = drumflow.load_spec("experiments/fig3.toml", set=["sweep.seeds=4", "integrator.t_end=400"])
    >>> ds = drumflow.run(spec, workers=2)            # an xarray.Dataset; cells come from the store
    >>> ds.phi_max_mean.mean("seed").sel(Delta=0.05).plot()
    >>> fig = drumflow.figure("fig3", {"fig3": ds, "deterministic": drumflow.open("deterministic")})
    >>> fig.savefig("fig3-short.pdf")

The same validation, cell store and numbers as the command line: `drumflow run SPEC` and
`drumflow.run(SPEC, out=PATH)` write the same dataset.
"""
from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import xarray as xr

from . import orchestration
from . import store as datasets
from .errors import Fault, UsageError
from .spec import Spec
from .studies import load, parse


def _overrides(set) -> tuple:
    """`set=` as KEY=VALUE strings: a list of them (the documented form), or a mapping {"integrator.dt": 5e-4}
    whose values are TOML text or Python numbers, strings, booleans and lists of them."""
    if set is None:
        return ()
    if isinstance(set, Mapping):
        items = []
        for key, value in set.items():
            if not isinstance(key, str):
                raise TypeError(f"set: keys must be dotted spec keys as strings, got {key!r}")
            items.append(f"{key}={_toml_value(key, value)}")
        return tuple(items)
    if isinstance(set, (str, bytes)) or not isinstance(set, Iterable):
        raise TypeError(f"set: a list of 'KEY=VALUE' strings or a mapping {{KEY: value}}, got "
                        f"{type(set).__name__} {set!r:.60}" + (" (wrap a single override in a list)"
                                                              if isinstance(set, str) else ""))
    items = tuple(set)
    bad = [i for i in items if not isinstance(i, str)]
    if bad:
        raise TypeError(f"set: each override is a 'KEY=VALUE' string, got {type(bad[0]).__name__} {bad[0]!r:.60}")
    return items


def _toml_value(key, value) -> str:
    """A Python value as TOML text, for set={KEY: value}."""
    import json
    import math

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)) and not (isinstance(value, float) and not math.isfinite(value)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(key, v) for v in value) + "]"
    raise TypeError(f"set: {key}: a number, string, boolean or list of them, got {type(value).__name__} {value!r:.60}")


def _workers(workers):
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise (ValueError if isinstance(workers, int) and not isinstance(workers, bool) else TypeError)(
            f"workers: a positive int (local threads) or None (all cores), got {workers!r:.60}")
    return workers


def _path(name, value, optional=True):
    if value is None and optional:
        return None
    if not isinstance(value, (str, os.PathLike)):
        raise TypeError(f"{name}: a path (str or os.PathLike), got {type(value).__name__} {value!r:.60}")
    return value


def _client(client):
    """client=: a distributed.Client (used as it is) or a scheduler address string (connected to here)."""
    if client is None or isinstance(client, str):
        return client
    try:
        from distributed import Client
    except ImportError:   # pragma: no cover (distributed is a dependency)
        Client = ()
    if not isinstance(client, Client):
        raise TypeError(f"client: a distributed.Client or a scheduler address such as 'tcp://host:8786', got "
                        f"{type(client).__name__} {client!r:.60}")
    return client


def load_spec(path, set=None) -> Spec:
    """The validated spec of a file, with dotted-key overrides ["integrator.dt=5e-4", ...] (TOML values), or a
    mapping {"integrator.dt": 5e-4}."""
    return load(_path("path", path, optional=False), _overrides(set))


def run(spec_or_path, *, set=None, out=None, workers=None, client=None, results="results",
        use_cache=True, progress=False, force=False, store=None) -> xr.Dataset:
    """Compute a spec's dataset and return it; write it only when `out` is given.

    spec_or_path: a Spec (from load_spec) or the path of a spec file; set: overrides applied on top;
    client: an existing distributed.Client to run the cells on (default: local threads, `workers`);
    results: the folder whose cell store serves and keeps the cells (use_cache=False: none); store: a folder
    for the cell store instead (on a local disk when results is on a shared one: docs/cluster.md); force:
    replace a dataset at `out` that another spec file made.
    """
    from .runner import Executor

    overrides, workers, client = _overrides(set), _workers(workers), _client(client)
    _path("out", out), _path("results", results, optional=False)
    if isinstance(spec_or_path, Spec):
        spec = parse(spec_or_path.text, spec_or_path.path, (*spec_or_path.overrides, *overrides)) if overrides \
            else spec_or_path
    elif isinstance(spec_or_path, (str, os.PathLike)):
        spec = load_spec(spec_or_path, overrides)
    else:
        raise TypeError(f"spec_or_path: a Spec (drumflow.load_spec) or the path of a spec file, got "
                        f"{type(spec_or_path).__name__} {spec_or_path!r:.60}")
    if out is not None:
        datasets.check_writable(out, create_parent=False)
        datasets.check_replaceable_by(out, spec, force)
    orchestration.driver(spec.study).precheck(spec)
    orchestration.advise(spec)
    scheduler = client if isinstance(client, str) else None
    client = None if isinstance(client, str) else client
    _path("store", store)
    cells = orchestration.open_cells(results, use_cache and orchestration.stores_cells(spec), store)
    record = orchestration.run_record(spec, orchestration.numerics_version(spec.study), out, "api")
    try:
        with Executor(workers=workers, scheduler=scheduler, client=client, progress=progress) as ex:
            record.update(workers=ex.workers, scheduler=ex.scheduler)
            outcome = orchestration.compute(spec, ex, cells, say=lambda line: None)
    finally:
        cells.close()
    orchestration.warn_failures(outcome.failed)
    if out is not None:
        try:
            datasets.write(outcome.dataset, out)
        except Fault:
            orchestration.record_outcome(results, record, outcome, exit_status=1)
            raise
    orchestration.record_outcome(results, record, outcome)   # the API's runs join the history as the CLI's do
    return outcome.dataset


def log(name=None, results="results"):
    """The run history (RESULTS/runs.jsonl) as a pandas DataFrame, a row per run, oldest first; `name`: only
    that dataset's runs. Lines that are not run records are skipped with a warning, as `drumflow log` does."""
    import pandas as pd

    from . import tracking

    if name is not None and not isinstance(name, str):
        raise TypeError(f"name: a dataset name (str) or None, got {type(name).__name__} {name!r:.60}")
    runs = tracking.history(_path("results", results, optional=False), name)
    frame = pd.DataFrame(runs, columns=list(tracking.RECORD_KEYS))
    frame["time"] = pd.to_datetime(frame["time"])
    return frame


def compare(runs=None, *, group=None, metrics=None, results="results", force=False) -> xr.Dataset:
    """Runs side by side, as `drumflow compare` prints them: a Dataset over `run` with the spec keys that
    differ as coordinates and each metric with its standard error (NAME, NAME_se). runs: dataset names or
    paths; group: a multirun group's members instead; metrics: headline numbers or variable names
    (default: the study's headline numbers)."""
    from . import compare as cmp

    if (runs is None) == (group is None):
        raise TypeError("compare: give runs (dataset names or paths) or group=, not both")
    names = cmp.members(_path("results", results, optional=False), group) if group is not None else list(runs)
    return cmp.compare(cmp.load(results, names), None if metrics is None else list(metrics), force=force)


def open(name_or_path, results="results") -> xr.Dataset:   # noqa: A001 (drumflow.open, as xarray's)
    """A stored dataset by name (RESULTS/NAME.nc) or path, loaded into memory."""
    path = Path(_path("name_or_path", name_or_path, optional=False))
    if path.suffix != ".nc" and not path.exists():
        path = datasets.dataset_path(results, str(name_or_path))
    if not path.exists():
        raise UsageError(f"{path}: no such dataset (drumflow make, or drumflow.run(..., out=...), makes it)")
    return datasets.read(path)


def figure(name, datasets):
    """The matplotlib Figure `name` drawn from datasets, without saving it.

    datasets: a dict {dataset name: Dataset} as the figure registry names them (figures.registered()), or a
    single Dataset for a figure that reads one; a figure's secondary datasets may be left out.
    """
    from . import figures

    if not isinstance(name, str):
        raise TypeError(f"name: a figure name (str), got {type(name).__name__} {name!r:.60}")
    if not isinstance(datasets, (xr.Dataset, Mapping)):
        raise TypeError(f"datasets: an xarray.Dataset or a mapping {{dataset name: Dataset}}, got "
                        f"{type(datasets).__name__} {datasets!r:.60}")
    known = figures.registered()
    if name not in known:
        raise UsageError(f"unknown figure {name!r} (known: {', '.join(known)})")
    inputs, _, fn = known[name]
    if isinstance(datasets, xr.Dataset):
        datasets = {inputs[0]: datasets}
    data = {d: datasets.get(d) for d in inputs}
    if data[inputs[0]] is None:
        raise UsageError(f"figure {name} needs the dataset {inputs[0]!r}")
    return fn(data)


__all__ = ["figure", "load_spec", "log", "open", "run"]
