"""The pipeline's own cost per cell, around the kernel: planning, key hashing, the store lookup, storing and
assembly of a large noisy sweep, each beside the code it replaced (issue 18), for `drumflow bench`.

The sweep is Fig. 3's with n_omegas x n_seeds cells and a t_end so short that no kernel runs here: the
results stored are shaped like real cells (bench._synthetic_noisy_result). Each stage is timed beside the
code it replaced, kept here only as the reference it is measured against:
- planning and hashing beside commit 0a302c9's: a dict and a json.dumps per cell, the garbage collector
  running. The keys of both ways are compared, so the side-by-side is also a check that the stored cells'
  keys did not change;
- storing beside the store's layout 3 (a row per cell: its .npy bytes, its what and its checksum), in
  commits of the same size.
"""
from __future__ import annotations

import dataclasses
import sqlite3
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from . import cells as cellstore
from . import records
from .gcpause import paused
from .labels import cell_values
from .orchestration import COMMIT_CELLS
from .studies import noisy

def large_sweep(fig3, n_omegas: int, n_seeds: int):
    sweep = dataclasses.replace(fig3.sweep, omega=np.linspace(0.01, 1.0, n_omegas), seeds=n_seeds)
    integ = dataclasses.replace(fig3.integrator, t_end=0.02, transient=0.01)
    return dataclasses.replace(fig3, sweep=sweep, integrator=integ,
                               output=dataclasses.replace(fig3.output, trajectories=()))


def keys_before(spec, plan) -> list[str]:
    """The store keys as planning made them before: a Params, a dict and a label per cell, json.dumps each."""
    declared = noisy.READS.values(spec)
    keys = []
    for point, c in zip(cell_values(plan.grid), plan.cells):
        p = spec.params_at(point)
        what = {"study": "noisy", "numerics": noisy.NUMERICS_VERSION, "params": (p.phi_s, p.phi_d, p.delta, p.Omega0sq),
                **c.identity(), "base_seed": c.base_seed, **declared}
        ", ".join(f"{k}={v:g}" for k, v in c.identity().items())
        keys.append(cellstore.cell_key(what))
    return keys


LAYOUT3 = """CREATE TABLE cells (key TEXT PRIMARY KEY, study TEXT NOT NULL, numerics TEXT NOT NULL, what TEXT NOT NULL,
    result BLOB NOT NULL, checksum TEXT NOT NULL, created REAL NOT NULL)"""


def layout3_store(folder) -> sqlite3.Connection:
    """An empty store of the layout before (SCHEMA_VERSION 3: a row per cell), with the same pragmas."""
    db = sqlite3.connect(Path(folder) / "cells.sqlite")
    db.execute(f"PRAGMA page_size={cellstore.PAGE_SIZE}")
    db.execute(f"PRAGMA cache_size=-{cellstore.CACHE_KIB}")
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")
    db.execute(LAYOUT3)
    return db


def put_layout3(db, entries):
    """CellStore.put of layout 3: each cell's .npy bytes and what in a row of its own, with its checksum."""
    blobs = records.encode_many([r for *_, r in entries])
    rows = [(k, s, n, t, b, records.checksum(k, t, b), 0.0) for (k, s, n, t, _), b in zip(entries, blobs)]
    with db:
        db.executemany("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?, ?, ?, ?)", rows)


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def measure(fig3, n_omegas=200, n_seeds=1000, synthetic=None) -> dict:
    """Seconds per cell of each stage, now and before ({stage: (now, before)}; before None where the code
    did not change), the number of cells, and the assembly's peak traced memory over the dataset's size."""
    from .bench import _synthetic_noisy_result

    spec = large_sweep(fig3, n_omegas, n_seeds)
    noisy.plan(large_sweep(fig3, 1, 1))   # what a process imports once (xarray's first DataArray: dask.array, 0.6 s)
    est, _ = _timed(lambda: noisy.estimate(spec))
    plan_s, plan = _timed(lambda: noisy.plan(spec))
    with paused():
        hash_s, keys = _timed(lambda: [cellstore.key_of(w) for w in plan.what])
    before_s, old = _timed(lambda: keys_before(spec, plan))
    assert old == keys, "the store keys changed"
    n = len(keys)
    rng = np.random.default_rng(0)
    results = [(synthetic or _synthetic_noisy_result)(rng) for _ in range(n)]
    entries = [(k, "noisy", noisy.NUMERICS_VERSION, w, r) for k, w, r in zip(keys, plan.what, results)]
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as tmp_before:
        store, store_before = cellstore.CellStore(tmp), layout3_store(tmp_before)
        miss_s, _ = _timed(lambda: store.get(keys))
        put_s = put_before_s = 0.0
        for i in range(0, n, COMMIT_CELLS):   # the two layouts' commits alternate, so that both see the same disk
            put_s += _timed(lambda: store.put(entries[i:i + COMMIT_CELLS]))[0]
            put_before_s += _timed(lambda: put_layout3(store_before, entries[i:i + COMMIT_CELLS]))[0]
        hit_s, got = _timed(lambda: store.get(keys))
        assert len(got) == n
        store.close()
        store_before.close()
    tracemalloc.start()
    assemble_s, ds = _timed(lambda: noisy.assemble(spec, plan, results))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"cells": n, "estimate": (est / n, None),
            "plan": (plan_s / n, None), "hash": (hash_s / n, None), "plan + hash": ((plan_s + hash_s) / n, before_s / n),
            "lookup (empty store)": (miss_s / n, None), "lookup (every cell stored, verified)": (hit_s / n, None),
            "store": (put_s / n, put_before_s / n), "assembly": (assemble_s / n, None),
            "assembly peak / dataset": peak / ds.nbytes, "dataset MB": ds.nbytes / 1e6}


BEFORE = {"plan + hash": "0a302c9's code", "store": "layout 3"}   # what each stage is timed beside


def rows(fig3, full: bool):
    """(what, value, target) rows for the bench report."""
    m = measure(fig3, *((1000, 1000) if full else (200, 1000)))
    n = m["cells"]
    out = []
    for stage, target in (("plan + hash", ""), ("lookup (empty store)", ""),
                          ("lookup (every cell stored, verified)", ""), ("store", "target <= 10 us"),
                          ("assembly", "target <= 5 us")):
        now, before = m[stage]
        was = f"  ({BEFORE[stage]}: {1e6 * before:.1f} us, {before / now:.1f}x)" if before else ""
        out.append((f"  {stage}", f"{1e6 * now:.2f} us/cell", target + was))
    plan_hash, miss = m["plan + hash"][0], m["lookup (empty store)"][0]
    out.append(("  plan + hash + lookup (a fresh sweep)", f"{1e6 * (plan_hash + miss):.2f} us/cell", "target <= 5 us"))
    out.append(("  assembly's peak traced memory / dataset size", f"{m['assembly peak / dataset']:.2f}x",
                f"target <= 3x (dataset {m['dataset MB']:.0f} MB)"))
    return n, out
