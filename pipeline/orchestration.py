"""Orchestration: which specs there are, where their datasets go, what is stale, and running them.

A run plans its spec's cells, takes the ones the cell store has, computes the others (storing each
chunk as its task ends), and assembles the dataset. The CLI, the benchmark and the tests drive the
pipeline through these functions. The study declarations are light (studies/__init__.py); a study's
kernels, and with them numba, are imported only when its cells are computed.
"""
from __future__ import annotations

import datetime as _dt
import fcntl
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import xarray as xr

from . import budget, simd, store, tracking
from . import cells as cellstore
from .errors import ClusterLost, DrumflowError, Fault, SpecError, UsageError, fault_reason
from .gcpause import paused
from .spec import FORMAT_VERSION, Spec
from .studies import driver, load
from .status import Status, message


LARGE_SWEEP = 100_000   # cells: from here on the estimate is printed before the cells are planned and looked up


class Interrupted(DrumflowError):
    """Ctrl-C during a run: what was finished is kept in the cell store."""

    def __init__(self, kept: int, where, total=0, cached=0):
        super().__init__(f"interrupted: {kept} cells finished in this run are kept in {where}; "
                         f"run again to continue")
        self.kept, self.total, self.cached = kept, total, cached


class Outcome(NamedTuple):
    dataset: xr.Dataset
    wall_time: float
    total: int
    cached: int
    computed: int
    failed: dict          # Status -> labels of the cells that ended so
    steps: float = 0.0    # the study's estimate of the steps of the computed cells


def numerics_version(study: str) -> str:
    return driver(study).version


FULL = "full"   # experiments/full/: the documented full specs (make --full), results/full/ their datasets


def _named_specs(folder) -> dict:
    """name -> Spec of every spec in one folder, validated; names must be unique (each names a dataset)."""
    specs = {}
    for path in sorted(Path(folder).glob("*.toml")):
        s = load(path)
        if s.name in specs:
            raise SpecError(s.path, "name", f"'{s.name}' is also the name in {specs[s.name].path}")
        specs[s.name] = s
    return specs


def specs_in(experiments, full=False) -> list[Spec]:
    """Every spec in a folder, validated; with `full`, those of its full/ folder in place of the ones of the
    same name, and those only there beside them: the documented full run (docs/results.md's numbers)."""
    specs = _named_specs(experiments)
    if not specs:
        raise UsageError(f"{experiments}: no experiment specs (*.toml) found")
    if full:
        specs.update(_named_specs(Path(experiments) / FULL))
    return list(specs.values())


def dataset_path(results, spec: Spec) -> Path:
    return store.dataset_path(results, spec.name)


def dataset_state(spec: Spec, path) -> str:
    """'up to date', 'stale', 'missing', or 'unreadable (reason)' / 'corrupt (reason)'."""
    return store.file_state(path, spec.hash(numerics_version(spec.study)))


def stale(specs, results) -> list[tuple[Spec, Path]]:
    """The specs whose dataset in `results` is not up to date, with that dataset's path."""
    return [(spec, dataset_path(results, spec)) for spec in specs
            if dataset_state(spec, dataset_path(results, spec)) != "up to date"]


def compute(spec: Spec, executor, cells=None, say=print, calibration=None, probe=None) -> Outcome:
    """The dataset of `spec`, its provenance, and what was cached, computed and failed.

    `cells` is the cell store (a CellStore or NoStore; default: none is used); calibration: this machine's
    (ns per step, runs) of the dataset's earlier runs (tracking.ns_per_step), or probe(kernel) -> ns per step measured now
    (calibrate.ns_per_step), for the estimate line.
    """
    study = driver(spec.study)
    cells = cells or cellstore.NoStore()
    t0 = time.perf_counter()
    whole = study.estimate(spec)
    if whole.cells >= LARGE_SWEEP:   # planning and looking up a large sweep takes a while: the estimate first
        say(f"planning {whole.cells} cells; for the whole sweep, " + whole.describe(executor.workers, calibration, probe))
    plan = study.plan(spec)
    with paused():
        keys = [cellstore.key_of(w) if w is not None else None for w in plan.what]
        stored = cells.get(k for k in keys if k is not None)
    rejected = getattr(cells, "rejected", 0)
    if rejected:
        print(f"drumflow: warning: {cells.path}: {rejected} stored cells failed their check (damaged or edited) "
              f"and are recomputed", file=sys.stderr)
    usable = study.usable
    with paused():
        results = [stored[k] if k in stored and usable(stored[k], c) else None for k, c in zip(keys, plan.cells)]
    todo = [i for i, r in enumerate(results) if r is None]
    say(f"cells: {len(results)} total, {len(results) - len(todo)} cached, {len(todo)} to compute")
    share = len(todo) / len(results) if results else 0.0
    if todo:
        say(budget.scaled(whole, share)._replace(cells=len(todo)).describe(executor.workers, calibration, probe))
    pending = _Pending(cells)

    def finished(positions, outs):
        entries = []
        for j, out in zip(positions, outs):
            i = todo[j]
            results[i] = out
            if keys[i] is not None:
                entries.append((keys[i], spec.study, study.numerics_version, plan.what[i], out))
        pending.add(entries)

    try:
        try:
            executor.map(plan.compute, [plan.cells[i] for i in todo], *plan.const, label=plan.label,
                         on_result=finished, batched=plan.batched,
                         cost=None if plan.cost is None else [plan.cost[i] for i in todo])
        finally:   # whatever ends the map, what finished is stored
            pending.flush()
    except KeyboardInterrupt:   # the store says what was kept: an interrupt may land after a commit
        kept = len(cells.get(keys[i] for i in todo if keys[i] is not None))
        raise Interrupted(kept, cells.path or "nowhere (--no-cache)", len(results), len(results) - len(todo)) from None
    except ClusterLost as e:
        kept = len(cells.get(keys[i] for i in todo if keys[i] is not None))
        lost = ClusterLost(e.address, e.reason, e.done, e.total, kept, cells.path or "nowhere (--no-cache)")
        lost.cells = (len(results), len(results) - len(todo))
        raise lost from None
    failed = {}
    for i, r in enumerate(results):
        if r["status"] != Status.OK:
            failed.setdefault(Status(r["status"]), []).append(plan.labels[i])
    ds = study.assemble(spec, plan, results, executor)   # the collector on: xarray's objects hold cycles
    wall = time.perf_counter() - t0
    ds.attrs.update(store.provenance(spec, study.version, wall))
    return Outcome(ds, wall, len(results), len(results) - len(todo), len(todo), failed, whole.steps * share)


COMMIT_CELLS = 8192     # finished cells committed to the store together (_Pending)
COMMIT_SECONDS = 1.0


class _Pending:
    """Finished cells on their way to the store: committed together once COMMIT_CELLS are waiting or
    COMMIT_SECONDS have passed since the last commit (the first chunk at once), and at the end of the map however it ends. SQLite
    writes every index page a transaction touches, and random keys touch one page a cell: a commit per
    task of 128 cells cost 14 us a cell, one per 8192 cells 6 us (docs/benchmarks.md). A cell finished
    in the last COMMIT_SECONDS before a crash of the process (not an interrupt) is computed again."""

    def __init__(self, cells):
        self.cells, self.entries, self.last = cells, [], -math.inf   # the first chunk at once

    def add(self, entries):
        self.entries.extend(entries)
        if len(self.entries) >= COMMIT_CELLS or time.monotonic() - self.last >= COMMIT_SECONDS:
            self.flush()

    def flush(self):
        if self.entries:
            entries, self.entries = self.entries, []
            self.cells.put(entries)
        self.last = time.monotonic()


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
def lock(results, name, store_dir=None):
    """Hold the lock of dataset `name`: a second drumflow computing the same dataset waits, then reuses. The
    locks live beside the cell store they guard."""
    path = cellstore.location(results, store_dir).parent / "locks" / f"{_file_stem(name)}.lock"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = open(path, "w")
    except OSError as e:
        raise Fault(f"{path}: the lock of {name} cannot be made ({fault_reason(e)}); use --no-cache to run "
                    f"without the cell store", exit_code=2) from None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting for another drumflow computing {name} ...", flush=True)
            fcntl.flock(f, fcntl.LOCK_EX)
        yield


def stores_cells(spec: Spec) -> bool:
    return driver(spec.study).stores_cells


def open_cells(results, use_cache=True, store_dir=None):
    """The cell store of a results folder, or the one in folder `store_dir` (a StoreFault line when it cannot be
    used), or NoStore."""
    return cellstore.CellStore(results, store=store_dir) if use_cache else cellstore.NoStore()


def cached_count(results, keys, store_dir=None) -> int:
    """How many of `keys` a results folder's store holds and verifies, read-only (a dry run): 0 without one."""
    if not keys or not cellstore.location(results, store_dir).exists():
        return 0
    ro = cellstore.CellStore(results, readonly=True, store=store_dir)
    try:
        return len(ro.get(keys))
    finally:
        ro.close()


def run_spec(spec: Spec, out, force=False, workers=None, scheduler=None, quiet=False, say=print,
             use_cache=True, results="results", explicit_out=False, store_dir=None, group=None) -> Outcome | None:
    """Compute spec's dataset into `out` unless it is up to date. Returns the Outcome, or None when it was
    up to date. Everything that can be checked is checked before anything runs. Every run that computes
    is recorded in RESULTS/runs.jsonl and its lines kept in RESULTS/logs/NAME-TIME.log."""
    out = Path(out)
    store.check_writable(out, create_parent=not explicit_out)
    store.check_replaceable_by(out, spec, force)
    _check_space(out, driver(spec.study).estimate(spec).cells)
    driver(spec.study).precheck(spec)
    advise(spec)
    store.remove_stale_temporaries(out.parent)
    version = numerics_version(spec.study)
    if not force and dataset_state(spec, out) == "up to date":
        say(f"{out}: up to date (spec hash {spec.hash(version)}), nothing recomputed")
        return None
    use_cache = use_cache and stores_cells(spec)
    cells = open_cells(results, use_cache, store_dir)
    log, say = _tee(results, spec.name, say)
    try:
        return _run(spec, out, force, workers, scheduler, quiet, say, use_cache, results, version, cells, store_dir,
                    log, group)
    finally:
        cells.close()
        log.close()


def advise(spec, out=None):
    """The study's warnings for a spec that runs but not as accurately as it may think, one line each."""
    advice = driver(spec.study).advice
    for line in (advice(spec) if advice is not None else ()):
        print(f"drumflow: warning: {line}", file=out or sys.stderr)


MIN_BYTES_PER_CELL = 256   # a lower bound of a cell's share of its dataset on disk (20 float64s and labels)


def _check_space(out, cells):
    """Refuse, before computing, a dataset that cannot fit in its folder's free space: a lower bound of its
    size (MIN_BYTES_PER_CELL a cell, and 1 MB), so that no run that could fit is refused."""
    import shutil

    try:
        free = shutil.disk_usage(Path(out).parent).free
    except OSError:
        return
    needed = cells * MIN_BYTES_PER_CELL + 1e6
    if free < needed:
        raise UsageError(f"{out}: cannot be written (no space left on device: {free / 1e6:.1f} MB free, at least "
                         f"{needed / 1e6:.1f} MB needed for {cells} cells); free some space and run again")


def _run(spec, out, force, workers, scheduler, quiet, say, use_cache, results, version, cells, store_dir=None,
         log=None, group=None):
    from . import calibrate
    from .runner import Executor

    t0 = time.perf_counter()
    record = run_record(spec, version, out, "cli", group)
    try:
        with lock(results, spec.name, store_dir) if use_cache else _nothing():
            if not force and dataset_state(spec, out) == "up to date":   # another drumflow just made it
                say(f"{out}: up to date (spec hash {spec.hash(version)}), made by another run")
                return None
            say(f"{out}: computing {spec.study} study '{spec.name}' from {spec.path}")
            with Executor(workers=workers, scheduler=scheduler, progress=not quiet,
                          log=log.write if log is not None else None) as ex:
                record.update(workers=ex.workers, scheduler=ex.scheduler)
                calibration = tracking.ns_per_step(results, spec.name, spec.study, record["machine"])
                outcome = compute(spec, ex, cells, say, calibration, None if calibration else calibrate.ns_per_step)
            try:
                store.write(outcome.dataset, out)
            except Fault:
                record_outcome(results, record, outcome, exit_status=1)
                raise
    except Interrupted as e:
        if log is not None:
            log.write(f"drumflow: {e}")
        _record(results, **record, cells_total=e.total, cells_cached=e.cached, cells_computed=e.kept,
                cells_failed=0, wall_time_s=round(time.perf_counter() - t0, 3), exit_status=130)
        raise
    except ClusterLost as e:
        if log is not None:
            log.write(f"drumflow: {e}")
        total, cached = getattr(e, "cells", (e.total, 0))
        _record(results, **record, cells_total=total, cells_cached=cached, cells_computed=e.kept or 0,
                cells_failed=0, wall_time_s=round(time.perf_counter() - t0, 3), exit_status=1)
        raise
    record_outcome(results, record, outcome)
    n_failed = sum(map(len, outcome.failed.values()))
    warn_failures(outcome.failed)
    rate = f", {outcome.computed / outcome.wall_time:.3g} cells/s" if outcome.computed and outcome.wall_time else ""
    say(f"{out}: written in {outcome.wall_time:.2f} s{rate}" + (f"; {n_failed} cells failed (status variable)"
                                                                 if n_failed else ""))
    return outcome


def _tee(results, name, say):
    """A log file RESULTS/logs/NAME-TIME.log, and a `say` that writes each line there too. The log is a
    convenience: where it cannot be written (a read-only results folder, a name too long, a full disk) a
    warning says so once and the run goes on without it."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    log = _RunLog(Path(results) / "logs" / f"{_file_stem(name)}-{stamp}.log")

    def tee(line):
        say(line)
        log.write(line)
    return log, tee


class _RunLog:
    """A run's log file, written line by line; the first fault is one warning and the log is given up."""

    def __init__(self, path: Path):
        self.path, self.file = path, None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # surrogateescape: a file name read under a C locale goes out as the bytes it came in as
            self.file = open(path, "a", encoding="utf-8", errors="surrogateescape")
        except OSError as e:
            self._lost(e)

    def write(self, line: str):
        if self.file is None:
            return
        try:
            self.file.write(line + "\n")
            self.file.flush()
        except OSError as e:
            self._lost(e)

    def close(self):
        if self.file is not None:
            try:
                self.file.close()
            except OSError:
                pass
            self.file = None

    def _lost(self, e):
        print(f"drumflow: warning: {self.path}: the run log cannot be written ({fault_reason(e)}); the run goes on "
              f"without it", file=sys.stderr)
        self.close()


def _file_stem(name: str) -> str:
    """A file-name stem for a dataset name: the name itself, or for a long one its start and a digest (the
    logs' and locks' names add to it, and a file system takes 255 bytes)."""
    if len(name.encode()) <= 100:
        return name
    import hashlib

    return name[:60] + "-" + hashlib.sha256(name.encode()).hexdigest()[:12]


def run_record(spec, version, out, caller, group=None) -> dict:
    """What the history keeps of a run besides its counts and where it ran (workers, scheduler: set once the
    executor is up): the spec, the code, who ran it and where it wrote."""
    return dict(name=spec.name, spec_path=spec.path, spec_hash=spec.hash(version), git_commit=store.git_commit(),
                numerics_version=version, overrides=list(spec.overrides), caller=caller,
                out_path=str(Path(out).resolve()) if out is not None else None,   # absolute: where it ran
                study=spec.study, machine=simd.describe(simd.machine()), group=group)


def record_outcome(results, record, outcome, exit_status=None):
    """Append a finished run to the history (a warning where it cannot be written), with its study's headline
    numbers."""
    n_failed = sum(map(len, outcome.failed.values()))
    _record(results, **record, cells_total=outcome.total, cells_cached=outcome.cached, cells_computed=outcome.computed,
            cells_failed=n_failed, wall_time_s=round(outcome.wall_time, 3), steps=outcome.steps,
            exit_status=exit_status if exit_status is not None else (3 if n_failed else 0),
            headline=headline(record.get("study"), outcome.dataset))


def headline(study, ds) -> dict | None:
    """The study's headline numbers of a dataset, to 10 significant digits (NaN: None). None where the study
    declares none, or where they cannot be had from this dataset: the history never fails a run."""
    fn = driver(study).headline if study else None
    if fn is None:
        return None
    try:
        numbers = fn(ds)
    except Exception:   # a dataset of a shape the study's headline does not cover (a swept parameter)
        return None
    return {k: (float(f"{v:.10g}") if math.isfinite(v) else None) for k, v in numbers.items()}


def _record(results, **fields):
    """Append a run to the history; one warning where the history cannot be written, never a failure (the
    dataset is written by then)."""
    try:
        tracking.record_run(results, **fields)
    except OSError as e:
        print(f"drumflow: warning: {Path(results) / tracking.HISTORY}: this run is not recorded in the history "
              f"({fault_reason(e)})", file=sys.stderr)


def dry_run(experiments, results, say=print, store_dir=None, full=False) -> list:
    """What make would do and why, computing and writing nothing. Returns the stale (spec, path) pairs."""
    from . import figures
    todo = stale(specs_in(experiments, full), results)
    for spec, out in todo:
        st = dataset_state(spec, out)
        reasons = [st] if st != "stale" else tracking.why_stale(store.read(out).attrs, spec,
                                                                  numerics_version(spec.study), FORMAT_VERSION)
        plan = driver(spec.study).plan(spec)
        cached = cached_count(results, [cellstore.key_of(w) for w in plan.what if w is not None], store_dir)
        per_cell = tracking.seconds_per_cell(results, spec.name)
        to_compute = len(plan.cells) - cached
        eta = f"~{per_cell * to_compute:.0f} s from the run history" if per_cell is not None else "no estimate"
        say(f"would run {spec.path} -> {out}: {len(plan.cells)} cells, {cached} cached, {to_compute} to compute, "
            f"{eta}")
        for reason in reasons:
            say(f"    {reason}")
    for path in figures.make(results, only_stale=True, dry_run=True,
                             changing={spec.name: spec for spec, _ in todo}):
        say(f"would write {path}")
    if not todo:
        say("nothing to compute")
    return todo


@contextmanager
def _nothing():
    yield


def make(experiments, results, workers=None, scheduler=None, say=print, use_cache=True,
         store_dir=None, full=False) -> tuple[list, list, int]:
    """Run every stale spec, then regenerate the stale figures. Returns (specs run, figures written, cells
    failed). A dataset or figure path held by somebody's file is refused in one line (stderr) and the others
    go on; then MakeRefused (exit code 2) names how many were refused."""
    from . import figures

    specs = specs_in(experiments, full)
    todo = stale(specs, results)
    failed, refused = 0, []
    for spec, out in todo:
        try:
            outcome = run_spec(spec, out, workers=workers, scheduler=scheduler, say=say, use_cache=use_cache,
                               results=results, store_dir=store_dir)
        except store.ForeignFile as e:
            print(f"drumflow: {e}", file=sys.stderr)
            refused.append(e.path)
            continue
        if outcome is not None:
            failed += sum(map(len, outcome.failed.values()))
    removed = []
    try:
        made = figures.make(results, only_stale=True, removed=removed)
    except figures.NotOurs as e:
        made = e.written
        for path in e.refused:
            print(f"drumflow: {figures.refusal(path)}", file=sys.stderr)
        refused += e.refused
    for path in made:
        say(f"{path}: written")
    for path in removed:
        say(f"{path}: removed (nothing to draw from its dataset now)")
    if refused:
        raise MakeRefused(refused)
    if not todo and not made:
        say(f"nothing to do: {len(specs)} datasets and their figures are up to date")
    return [s for s, _ in todo], made, failed


class MakeRefused(UsageError):
    def __init__(self, paths):
        self.paths = paths
        super().__init__(f"make: {len(paths)} output paths refused (above); everything else was made")


def store_status(results, store_dir=None) -> str:
    """One line on a results folder's cell store: its cells and size, or what is wrong with it (read-only)."""
    path = cellstore.location(results, store_dir)
    if not path.exists():
        return f"{path}: no cell store"
    ro = cellstore.CellStore(results, readonly=True, store=store_dir)
    try:
        n, bad = ro.check()
        size = ro.size()
    finally:
        ro.close()
    if ro.other_layout is not None:
        return (f"{path}: a cell store of layout {ro.other_layout}, {size / 1e6:.1f} MB; this drumflow writes layout "
                f"{cellstore.SCHEMA_VERSION}, and its next run empties it")
    return f"{path}: {n} cells, {size / 1e6:.1f} MB" + (
        f"; {bad} fail their check and will be recomputed" if bad else ", every one verified")


def clean(experiments, results, dry_run=False, store_dir=None) -> tuple[int, int]:
    """Remove stored cells that no spec in `experiments` references. Returns (cells removed, bytes freed);
    dry_run: (cells that would be removed, 0), the store opened read-only."""
    if not cellstore.location(results, store_dir).exists():
        return 0, 0
    wanted = set()   # the full run's cells too: they may share the store (make --full)
    for spec in specs_in(experiments) + list(_named_specs(Path(experiments) / FULL).values()):
        wanted.update(cellstore.key_of(w) for w in driver(spec.study).plan(spec).what if w is not None)
    cells = (cellstore.CellStore(results, readonly=True, store=store_dir) if dry_run
             else open_cells(results, store_dir=store_dir))
    try:
        if dry_run:
            return len(cells.keys() - wanted), 0
        before = cells.size()
        removed = cells.delete(cells.keys() - wanted)
        cells.compact()
        return removed, before - cells.size()
    finally:
        cells.close()
