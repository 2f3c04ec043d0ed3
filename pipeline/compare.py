"""Runs compared across a sweep of runs (issue 19): `drumflow compare` and `drumflow plot`, drumflow.compare().

A comparison takes datasets (by name or path, or the members of a multirun group from the history) of one
study, and gives, over a dimension `run`:
  - the spec keys that differ between them (from each dataset's own effective spec), as coordinates;
  - metrics with their standard errors: a headline number of the study (studies' `headline`), or a data
    variable reduced to one number, its mean over every cell, with the standard error of the per-seed
    means where it has a seed dimension.
`plot` draws one metric against one varied key, with error bars.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from . import store, tracking
from .errors import UsageError
from .studies import study as study_of


def members(results, group) -> list[str]:
    """The dataset names of a multirun group, in the order they ran (the latest run of each name)."""
    names = []
    for run in tracking.history(results):
        if run["group"] == group and run["name"] not in names:
            names.append(run["name"])
    if not names:
        raise UsageError(f"--group {group}: no run of that group in {Path(results) / tracking.HISTORY}")
    return names


def load(results, names) -> dict:
    """name -> Dataset, each a drumflow dataset (by name in RESULTS, or a path)."""
    out = {}
    for name in names:
        path = Path(name) if str(name).endswith(".nc") else store.dataset_path(results, str(name))
        if not path.exists():
            raise UsageError(f"{path}: no such dataset (run its spec first)")
        out[Path(name).stem if str(name).endswith(".nc") else str(name)] = store.read(path)
    return out


def metric(ds: xr.Dataset, name: str) -> tuple[float, float]:
    """(value, standard error) of metric `name` in a dataset: a headline number of its study (no error), or a
    data variable's mean over every cell, with the standard error of its per-seed means (NaN without seeds)."""
    headline = study_of(ds.attrs["study"]).headline
    numbers = headline(ds) if headline is not None else {}
    if name in numbers:
        return float(numbers[name]), math.nan
    if name not in ds.data_vars:
        known = sorted(numbers) + sorted(str(v) for v in ds.data_vars)
        raise UsageError(f"--metric {name}: not a headline number or variable of this {ds.attrs['study']} dataset "
                         f"(known: {', '.join(known[:12])}{', ...' if len(known) > 12 else ''})")
    da = ds[name].astype(float)
    if "seed" in da.dims and da.sizes["seed"] > 1:
        per_seed = da.mean([d for d in da.dims if d != "seed"])
        n = int(per_seed.notnull().sum())
        return float(per_seed.mean()), float(per_seed.std(ddof=1)) / math.sqrt(n) if n > 1 else math.nan
    return float(da.mean()), math.nan


def spec_keys(ds) -> dict:
    return tracking.flatten(json.loads(ds.attrs["spec_canonical"])) if "spec_canonical" in ds.attrs else {}


def compare(datasets: dict, metrics=None, force=False) -> xr.Dataset:
    """The comparison of datasets (name -> Dataset) over a dimension `run`: the spec keys that differ as
    coordinates, each metric and its standard error (`NAME_se`) as variables. Datasets of different studies
    are refused (their same-named numbers need not mean the same), unless force."""
    if not datasets:
        raise UsageError("compare: no datasets given")
    studies = {n: ds.attrs.get("study") for n, ds in datasets.items()}
    if len(set(studies.values())) > 1 and not force:
        a, b = list(studies.items())[0], next(x for x in studies.items() if x[1] != list(studies.values())[0])
        raise UsageError(f"compare: {a[0]} is a {a[1]} dataset and {b[0]} a {b[1]} one: their same-named numbers "
                         f"need not mean the same; --force compares them anyway")
    keys = {n: spec_keys(ds) for n, ds in datasets.items()}
    every = sorted(set().union(*keys.values()) - {"name"})
    varied = [k for k in every if len({json.dumps(keys[n].get(k)) for n in datasets}) > 1]
    if metrics is None:   # the headline numbers every one of them has
        numbers = []
        for ds in datasets.values():
            headline = study_of(ds.attrs["study"]).headline
            numbers.append(list(headline(ds)) if headline is not None else [])
        metrics = [m for m in numbers[0] if all(m in other for other in numbers[1:])]
    names = list(datasets)
    out = xr.Dataset(coords={"run": names})
    for k in varied:
        values = [keys[n].get(k) for n in names]
        plain = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        out.coords[k] = ("run", np.array(values, dtype=float) if plain else np.array([json.dumps(v) for v in values]))
    for m in metrics:
        pairs = [metric(datasets[n], m) for n in names]
        out[m] = ("run", np.array([p[0] for p in pairs]))
        out[f"{m}_se"] = ("run", np.array([p[1] for p in pairs]))
    out.attrs["varied_keys"] = json.dumps(varied)
    return out


def table(cmp: xr.Dataset) -> str:
    """The comparison as a table: a row per run, the keys that differ, then each metric +- its error."""
    varied = json.loads(cmp.attrs.get("varied_keys", "[]"))
    metrics = [str(v) for v in cmp.data_vars if not str(v).endswith("_se")]
    head = ["run", *varied, *metrics]
    rows = []
    for i, run in enumerate(cmp.run.values):
        row = [str(run), *(_short(cmp[k].values[i]) for k in varied)]
        for m in metrics:
            v, e = float(cmp[m].values[i]), float(cmp[f"{m}_se"].values[i])
            row.append("-" if not math.isfinite(v) else f"{v:.6g}" + (f" +- {e:.2g}" if math.isfinite(e) else ""))
        rows.append(row)
    widths = [max(len(r[j]) for r in [head, *rows]) for j in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [head, *rows]]
    if not varied:
        lines.append("(no spec key differs between these runs)")
    return "\n".join(lines)


def _short(v) -> str:
    text = f"{v:g}" if isinstance(v, (float, np.floating)) else str(v)
    return text if len(text) <= 40 else text[:37] + "..."


def plot(cmp: xr.Dataset, name: str, over: str, out) -> Path:
    """Metric `name` against the varied key `over`, with its error bars, to a PNG at `out`."""
    from . import figures   # first: it sets the Agg backend; and it owns the stamp that marks drumflow's files

    import matplotlib.pyplot as plt

    if name not in cmp:
        raise UsageError(f"plot: {name} is not among the compared metrics")
    if over not in cmp.coords or cmp[over].dtype.kind not in "fi":
        varied = json.loads(cmp.attrs.get("varied_keys", "[]"))
        raise UsageError(f"plot --over {over}: not a numeric spec key that differs between these runs "
                         f"(those that do: {', '.join(varied) or 'none'})")
    order = np.argsort(cmp[over].values)
    x, y, e = cmp[over].values[order], cmp[name].values[order], cmp[f"{name}_se"].values[order]
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    ax.errorbar(x, y, yerr=np.where(np.isfinite(e), e, 0.0), fmt="ko-", ms=4, capsize=3)
    for xi, yi, run in zip(x, y, cmp.run.values[order]):
        ax.annotate(str(run), (xi, yi), xytext=(3, 3), textcoords="offset points", fontsize=6, color="0.4")
    if np.all(x > 0) and x.max() / x.min() > 20:
        ax.set_xscale("log")
    ax.set_xlabel(over)
    ax.set_ylabel(name + (" (mean +- s.e. over seeds)" if np.isfinite(e).any() else ""))
    ax.set_title(f"{name} against {over}: {cmp.sizes['run']} runs", fontsize=9)
    out = Path(out)
    if not figures.owned(out):
        plt.close(fig)
        raise store.ForeignFile(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    store.replace_atomically(out, lambda tmp: fig.savefig(tmp, format="png", dpi=130,
                                                          metadata={figures.STAMP_KEY: f"plot {name} over {over}"}))
    plt.close(fig)
    return out
