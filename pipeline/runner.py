"""The dask runner: maps a cell function over the cells of a sweep, in parallel, in order.

Study drivers hand it pure, module-level functions of one cell; it groups cells into chunks
(tasks), runs them on local threads (the numba kernels release the GIL) or on an existing
dask.distributed scheduler, and returns the results in cell order. A cell's result never
depends on the chunking or on the worker count.
"""
from __future__ import annotations

import os
import sys
import time

import dask
import dask.callbacks


def _run_chunk(func, chunk, const):
    return [func(cell, *const) for cell in chunk]


class _Progress(dask.callbacks.Callback):
    """Task progress on stderr: a live line on a terminal, a line per 10% otherwise (logs, CI)."""

    def __init__(self, label, total):
        super().__init__()
        self.label, self.total, self.done, self.shown = label, total, 0, -1
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def _posttask(self, key, result, dsk, state, worker_id):
        if not str(key).startswith("_run_chunk"):
            return
        self.done += 1
        pct = 100 * self.done // self.total
        if self.tty or pct // 10 > self.shown // 10 or self.done == self.total:
            self.shown = pct
            end = "\n" if not self.tty or self.done == self.total else ""
            print(f"\r  {self.label}: {pct:3d}% of {self.total} tasks, {time.perf_counter() - self.t0:.1f} s",
                  end=end, file=sys.stderr, flush=True)


class Executor:
    """Where cells run: `workers` local threads, or the dask scheduler at `scheduler`."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 progress: bool = True, tasks_per_worker: int = 16):
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self.progress = progress
        self.tasks_per_worker = tasks_per_worker
        self._client = None

    def __enter__(self):
        if self.scheduler:
            from distributed import Client

            self._client = Client(self.scheduler, set_as_default=False)
            self.workers = max(1, sum(self._client.nthreads().values()))
        return self

    def __exit__(self, *exc):
        if self._client is not None:
            self._client.close()
            self._client = None

    def map(self, func, cells, *const, label="cells"):
        """[func(cell, *const) for cell in cells], computed as dask tasks."""
        cells = list(cells)
        if not cells:
            return []
        n_tasks = min(len(cells), self.workers * self.tasks_per_worker)
        # Interleaved chunks: neighbouring cells (similar omega, similar cost) go to different tasks,
        # which balances the load; results do not depend on the chunking.
        chunks = [cells[k::n_tasks] for k in range(n_tasks)]
        tasks = [dask.delayed(_run_chunk, pure=False)(func, c, const) for c in chunks]
        if self.progress:
            print(f"  {label}: {len(cells)} in {len(tasks)} tasks on {self.workers} "
                  f"{'workers' if self._client else 'threads'}", file=sys.stderr, flush=True)
        if self._client is not None:
            futures = self._client.compute(tasks)
            if self.progress:
                from distributed import as_completed

                for done, _ in enumerate(as_completed(futures, loop=self._client.loop), 1):
                    print(f"\r  [{done}/{len(futures)} tasks]", end="", file=sys.stderr, flush=True)
                print(file=sys.stderr)
            results = self._client.gather(futures)
        else:
            if self.progress:
                with _Progress(label, len(tasks)):
                    results = dask.compute(*tasks, scheduler="threads", num_workers=self.workers)
            else:
                results = dask.compute(*tasks, scheduler="threads", num_workers=self.workers)
        ordered = [None] * len(cells)
        for k, chunk in enumerate(results):
            ordered[k::n_tasks] = chunk
        return ordered
