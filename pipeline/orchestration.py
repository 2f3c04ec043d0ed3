"""Orchestration: which specs there are, where their datasets go, what is stale, and running them.

A run plans its spec's cells, takes the ones the cell store has, computes the others (storing each
chunk as its task ends), and assembles the dataset. The CLI, the benchmark and the tests drive the
pipeline through these functions. Study drivers (and with them numba) are imported only when a spec
has to be computed.
"""
from __future__ import annotations

import fcntl
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import xarray as xr

from . import budget, store
from . import cells as cellstore
from .errors import DrumflowError, SpecError, UsageError
from .spec import Spec, load
from .status import Status, message


class Interrupted(DrumflowError):
    """Ctrl-C during a run: what was finished is kept in the cell store."""

    def __init__(self, kept: int, where):
        super().__init__(f"interrupted: {kept} cells finished in this run are kept in {where}; "
                         f"run again to continue")
        self.kept = kept


class Outcome(NamedTuple):
    dataset: xr.Dataset
    wall_time: float
    total: int
    cached: int
    computed: int
    failed: dict          # Status -> labels of the cells that ended so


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
    """'up to date', 'stale', 'missing', or 'unreadable (reason)' / 'corrupt (reason)'."""
    return store.state(path, spec.hash(numerics_version(spec.study)))


def stale(specs, results) -> list[tuple[Spec, Path]]:
    """The specs whose dataset in `results` is not up to date, with that dataset's path."""
    return [(spec, dataset_path(results, spec)) for spec in specs
            if state(spec, dataset_path(results, spec)) != "up to date"]


def compute(spec: Spec, executor, cells=None, say=print) -> Outcome:
    """The dataset of `spec`, its provenance, and what was cached, computed and failed.

    `cells` is the cell store (a CellStore or NoStore; default: none is used).
    """
    from .studies import driver

    study = driver(spec.study)
    cells = cells or cellstore.NoStore()
    t0 = time.perf_counter()
    plan = study.plan(spec)
    keys = [cellstore.cell_key(w) if w is not None else None for w in plan.what]
    stored = cells.get(k for k in keys if k is not None)
    usable = getattr(study, "usable", lambda result, cell: True)
    results = [stored[k] if k in stored and usable(stored[k], c) else None for k, c in zip(keys, plan.cells)]
    todo = [i for i, r in enumerate(results) if r is None]
    say(f"cells: {len(results)} total, {len(results) - len(todo)} cached, {len(todo)} to compute")
    if todo:
        whole, share = budget.estimate(spec), len(todo) / len(results)
        say(whole._replace(cells=len(todo), steps=whole.steps * share, core_seconds=whole.core_seconds * share)
            .describe(executor.workers))
    def finished(positions, outs):
        entries = []
        for j, out in zip(positions, outs):
            i = todo[j]
            results[i] = out
            if keys[i] is not None:
                entries.append((keys[i], spec.study, study.NUMERICS_VERSION, plan.what[i], out))
        cells.put(entries)

    try:
        executor.map(plan.compute, [plan.cells[i] for i in todo], *plan.const, label=plan.label, on_result=finished)
    except KeyboardInterrupt:   # the store says what was kept: an interrupt may land after a commit
        kept = len(cells.get(keys[i] for i in todo if keys[i] is not None))
        raise Interrupted(kept, cells.path or "nowhere (--no-cache)") from None
    failed = {}
    for label, r in zip(plan.labels, results):
        if r["status"] != Status.OK:
            failed.setdefault(Status(r["status"]), []).append(label)
    ds = study.assemble(spec, plan, results, executor)
    wall = time.perf_counter() - t0
    ds.attrs.update(store.provenance(spec, study.NUMERICS_VERSION, wall))
    return Outcome(ds, wall, len(results), len(results) - len(todo), len(todo), failed)


def build(spec: Spec, executor) -> tuple[xr.Dataset, float]:
    """Compute a spec's dataset without the cell store; returns (dataset, wall time in s)."""
    out = compute(spec, executor, say=lambda line: None)
    return out.dataset, out.wall_time


def warn_failures(failed: dict, out=None, shown=3) -> None:
    """One warning line per kind of failure, naming the first failing cells."""
    out = out or sys.stderr
    for status, labels in failed.items():
        first = "; ".join(labels[:shown]) + ("; ..." if len(labels) > shown else "")
        print(f"drumflow: warning: {len(labels)} cells failed, {message(status)} ({status.name.lower()}): {first}",
              file=out)


@contextmanager
def lock(results, name):
    """Hold the lock of dataset `name`: a second drumflow computing the same dataset waits, then reuses."""
    path = Path(results) / cellstore.FILE.parent / "locks" / f"{name}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting for another drumflow computing {name} ...", flush=True)
            fcntl.flock(f, fcntl.LOCK_EX)
        yield


def open_cells(results, use_cache=True):
    if not use_cache:
        return cellstore.NoStore()
    try:
        return cellstore.CellStore(results)
    except Exception as e:   # sqlite3.OperationalError, OSError: an unwritable or broken store
        raise UsageError(f"{Path(results) / cellstore.FILE}: the cell store cannot be opened ({e}); "
                         f"use --no-cache to run without it") from None


def run_spec(spec: Spec, out, force=False, workers=None, scheduler=None, quiet=False, say=print,
             use_cache=True, results="results", explicit_out=False) -> Outcome | None:
    """Compute spec's dataset into `out` unless it is up to date. Returns the Outcome, or None when it was
    up to date. Everything that can be checked is checked before anything runs."""
    from .runner import Executor
    from .studies import driver

    out = Path(out)
    store.check_writable(out, create_parent=not explicit_out)
    store.remove_stale_temporaries(out.parent)
    version = numerics_version(spec.study)
    if not force and state(spec, out) == "up to date":
        say(f"{out}: up to date (spec hash {spec.hash(version)}), nothing recomputed")
        return None
    use_cache = use_cache and driver(spec.study).STORES_CELLS
    cells = open_cells(results, use_cache)
    try:
        with lock(results, spec.name) if use_cache else _nothing():
            if not force and state(spec, out) == "up to date":   # another drumflow just made it
                say(f"{out}: up to date (spec hash {spec.hash(version)}), made by another run")
                return None
            say(f"{out}: computing {spec.study} study '{spec.name}' from {spec.path}")
            with Executor(workers=workers, scheduler=scheduler, progress=not quiet) as ex:
                outcome = compute(spec, ex, cells, say)
            store.write(outcome.dataset, out)
    finally:
        cells.close()
    warn_failures(outcome.failed)
    n_failed = sum(map(len, outcome.failed.values()))
    say(f"{out}: written in {outcome.wall_time:.2f} s" + (f"; {n_failed} cells failed (status variable)"
                                                          if n_failed else ""))
    return outcome


@contextmanager
def _nothing():
    yield


def make(experiments, results, workers=None, scheduler=None, say=print, use_cache=True) -> tuple[list, list, int]:
    """Run every stale spec, then regenerate the stale figures. Returns (specs run, figures written, cells failed)."""
    from . import figures

    specs = specs_in(experiments)
    todo = stale(specs, results)
    failed = 0
    for spec, out in todo:
        outcome = run_spec(spec, out, workers=workers, scheduler=scheduler, say=say, use_cache=use_cache,
                           results=results)
        if outcome is not None:
            failed += sum(map(len, outcome.failed.values()))
    made = figures.make(results, only_stale=True)
    for path in made:
        say(f"{path}: written")
    if not todo and not made:
        say(f"nothing to do: {len(specs)} datasets and their figures are up to date")
    return [s for s, _ in todo], made, failed


def clean(experiments, results) -> tuple[int, int]:
    """Remove stored cells that no spec in `experiments` references. Returns (cells removed, bytes freed)."""
    from .studies import driver

    path = Path(results) / cellstore.FILE
    if not path.exists():
        return 0, 0
    wanted = set()
    for spec in specs_in(experiments):
        wanted.update(cellstore.cell_key(w) for w in driver(spec.study).plan(spec).what if w is not None)
    cells = open_cells(results)
    try:
        before = cells.size()
        removed = cells.delete(cells.keys() - wanted)
        cells.compact()
        return removed, before - cells.size()
    finally:
        cells.close()
