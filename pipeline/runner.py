"""The dask runner: maps a cell function over the cells of a sweep, in parallel, in order.

Study drivers hand it pure, module-level functions of one cell; it groups cells into chunks
(tasks), runs them on local threads (the numba kernels release the GIL) or on an existing
dask.distributed scheduler, and returns the results in cell order. A cell's result never
depends on the chunking or on the worker count.
"""
from __future__ import annotations

import os
import sys

import dask


def _run_chunk(func, chunk, const):
    return [func(cell, *const) for cell in chunk]


class Executor:
    """Where cells run: `workers` local threads, or the dask scheduler at `scheduler`."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 progress: bool = True, tasks_per_worker: int = 4):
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
        size = -(-len(cells) // n_tasks)
        chunks = [cells[i:i + size] for i in range(0, len(cells), size)]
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
            from dask.diagnostics import ProgressBar

            if self.progress:
                with ProgressBar(minimum=2.0, out=sys.stderr):
                    results = dask.compute(*tasks, scheduler="threads", num_workers=self.workers)
            else:
                results = dask.compute(*tasks, scheduler="threads", num_workers=self.workers)
        return [r for chunk in results for r in chunk]
