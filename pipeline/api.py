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

from pathlib import Path

import xarray as xr

from . import orchestration, store
from .errors import UsageError
from .spec import Spec, load, parse


def load_spec(path, set=None) -> Spec:
    """The validated spec of a file, with dotted-key overrides ["integrator.dt=5e-4", ...] (TOML values)."""
    return load(path, tuple(set or ()))


def run(spec_or_path, *, set=None, out=None, workers=None, client=None, results="results",
        use_cache=True, progress=False) -> xr.Dataset:
    """Compute a spec's dataset and return it; write it only when `out` is given.

    spec_or_path: a Spec (from load_spec) or the path of a spec file; set: overrides applied on top;
    client: an existing distributed.Client to run the cells on (default: local threads, `workers`);
    results: the folder whose cell store serves and keeps the cells (use_cache=False: none).
    """
    from .runner import Executor

    if isinstance(spec_or_path, Spec):
        spec = parse(spec_or_path.text, spec_or_path.path, (*spec_or_path.overrides, *(set or ()))) if set else \
            spec_or_path
    else:
        spec = load_spec(spec_or_path, set)
    if out is not None:
        store.check_writable(out, create_parent=False)
    cells = orchestration.open_cells(results, use_cache and orchestration.stores_cells(spec))
    try:
        with Executor(workers=workers, client=client, progress=progress) as ex:
            outcome = orchestration.compute(spec, ex, cells, say=lambda line: None)
    finally:
        cells.close()
    orchestration.warn_failures(outcome.failed)
    if out is not None:
        store.write(outcome.dataset, out)
    return outcome.dataset


def open(name_or_path, results="results") -> xr.Dataset:   # noqa: A001 (drumflow.open, as xarray's)
    """A stored dataset by name (RESULTS/NAME.nc) or path, loaded into memory."""
    path = Path(name_or_path)
    if path.suffix != ".nc" and not path.exists():
        path = store.dataset_path(results, str(name_or_path))
    if not path.exists():
        raise UsageError(f"{path}: no such dataset (drumflow make, or drumflow.run(..., out=...), makes it)")
    return store.read(path)


def figure(name, datasets):
    """The matplotlib Figure `name` drawn from datasets, without saving it.

    datasets: a dict {dataset name: Dataset} as the figure registry names them (figures.FIGURES), or a
    single Dataset for a figure that reads one; a figure's secondary datasets may be left out.
    """
    from . import figures

    if name not in figures.FIGURES:
        raise UsageError(f"unknown figure {name!r} (known: {', '.join(figures.FIGURES)})")
    inputs, _, fn = figures.FIGURES[name]
    if isinstance(datasets, xr.Dataset):
        datasets = {inputs[0]: datasets}
    data = {d: datasets.get(d) for d in inputs}
    if data[inputs[0]] is None:
        raise UsageError(f"figure {name} needs the dataset {inputs[0]!r}")
    return fn(data)


__all__ = ["figure", "load_spec", "open", "run"]
