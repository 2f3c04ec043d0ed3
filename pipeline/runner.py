"""The dask runner: maps a cell function over the cells of a sweep, in parallel, in order.

Study drivers hand it pure, module-level functions of one cell; it groups cells into chunks
(tasks), runs them on local threads (the numba kernels release the GIL) or on an existing
dask.distributed scheduler, and returns the results in cell order. Each finished chunk is handed
to `on_result` as soon as its task ends, in the calling process, so that it can be stored before
the next one arrives. A cell's result never depends on the chunking or on the worker count.
"""
from __future__ import annotations

import os
import sys
import threading
import time
from contextlib import contextmanager

import dask.threaded

from .errors import ClusterLost, UsageError

CONNECT_TIMEOUT = 10.0   # seconds to reach a scheduler before giving up
# Cells per task of a batched map. The lockstep kernel's cost per lane falls with the number of lanes
# (a round has a fixed cost) and levels off near 128-256 (docs/benchmarks.md). On the canonical Fig. 3
# grid (1600 cells, 2 workers) tasks of 64, 128 and 200 cells took 22, 19 and 18 s: 128 keeps a dozen
# tasks for load balance and resumable progress.
LANES_PER_TASK = 128
# A task that raises is run again this many times on a cluster. Tasks are pure (a cell's numbers depend
# on its values alone, and nothing but the client writes the store), so a rerun gives the same numbers;
# what fails once and not twice is the node's (memory, a full /tmp), not the cell's. A task whose
# worker dies is rescheduled by dask itself (distributed.scheduler.allowed-failures, 3 by default).
RETRIES = 2



def _run_chunk(func, chunk, const, batched=False):
    return list(func(chunk, *const)) if batched else [func(cell, *const) for cell in chunk]


class Progress:
    """Cells done of total, elapsed time and an estimate of the time left, on stderr: a live line on a
    terminal, a line per 10 % otherwise (logs, CI). While tasks run, a line also comes FIRST_LINE seconds
    after the start and then at least every HEARTBEAT seconds, finished tasks or not: a long task (the
    accuracy study's timings, the phase study's first round) is not silence. Each line also goes to
    `log`, if given (the run's log file)."""

    FIRST_LINE = 10.0
    HEARTBEAT = 30.0

    def __init__(self, label, total, show=True, log=None, weight=None):
        self.label, self.total, self.done, self.shown, self.show = label, total, 0, -1, show
        # The time left is elapsed x (what is left) / (what is done), in cells, or in the cells' costs where
        # the plan gives them: cells of unequal cost (the slowest ramps last) would make a count mislead.
        self.weight, self.weight_done = weight, 0.0
        self.tty = sys.stderr.isatty()
        self.log = log
        self.t0 = self.last = time.perf_counter()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = None

    def __enter__(self):
        if self.show or self.log is not None:
            self._beat = threading.Thread(target=self._heartbeat, daemon=True, name="drumflow-progress")
            self._beat.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._beat is not None:
            self._beat.join()

    def _heartbeat(self):
        while not self._stop.wait(1.0):
            now = time.perf_counter()
            due = self.FIRST_LINE if self.last == self.t0 else self.HEARTBEAT
            if now - self.last >= due and self.done < self.total:
                self._line(", running")

    def advance(self, n, weight=None):
        self.done += n
        self.weight_done += weight or 0.0
        pct = 100 * self.done // max(self.total, 1)
        if self.tty or pct // 10 > self.shown // 10 or self.done == self.total:
            self.shown = pct
            self._line()

    def _line(self, note=""):
        with self._lock:
            self.last = now = time.perf_counter()
            elapsed = now - self.t0
            done, total = (self.weight_done, self.weight) if self.weight else (self.done, self.total)
            left = (f", ~{elapsed * (total - done) / done:.0f} s left"
                    if 0 < self.done < self.total and done > 0 else "")
            text = f"  {self.label}: {self.done}/{self.total} ({100 * self.done // max(self.total, 1):3d}%), " \
                   f"{elapsed:.1f} s{left}{note}"
            if self.log is not None:
                self.log(text)
            if self.show:
                end = "\n" if not self.tty or self.done == self.total else ""
                print(f"\r{text}   ", end=end, file=sys.stderr, flush=True)


def _chunk_callbacks(on_chunk):
    """dask's callback tuple (start, start_state, pretask, posttask, finish) that hands each finished chunk of
    one threaded computation to `on_chunk` (called in the calling thread).

    Passed to that computation alone (dask.threaded.get(callbacks=...)), never through
    dask.callbacks.Callback: dask keeps one active set of those for the whole process, so two computations
    in two threads (two drumflow.run calls in a notebook) received each other's chunks.
    """
    def posttask(key, result, dsk, state, worker_id):
        name = key[0] if isinstance(key, tuple) else key
        if str(name).startswith("chunk-"):
            on_chunk(int(str(name).rsplit("-", 1)[1]), result)
    return [(None, None, None, posttask, None)]


class Executor:
    """Where cells run: `workers` local threads, or the dask scheduler at `scheduler`."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 progress: bool = True, tasks_per_worker: int = 16, client=None, log=None):
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler or (client.scheduler.address if client is not None else None)
        self.progress = progress
        self.log = log   # a callable that keeps each progress line (the run's log file), or None
        self.tasks_per_worker = tasks_per_worker
        self._client, self._own_client = client, False   # a client handed in is the caller's to close

    def __enter__(self):
        if self._client is None and self.scheduler:
            self._client, self._own_client = connect(self.scheduler), True
        if self._client is not None:
            self.workers = max(1, sum(self._client.nthreads().values()))
            if self.progress and self._client.dashboard_link:
                print(f"  dask dashboard: {self._client.dashboard_link}", file=sys.stderr, flush=True)
        return self

    def __exit__(self, *exc):
        if self._client is not None and self._own_client:
            with _quiet("distributed"):   # a client whose scheduler went away logs its reconnection attempts
                self._client.close(timeout=CONNECT_TIMEOUT)
        self._client = None

    def map(self, func, cells, *const, label="cells", on_result=None, batched=False, serial=False, cost=None):
        """[func(cell, *const) for cell in cells], computed as dask tasks.

        batched: func takes a whole chunk, func(cells, *const) -> results (the lockstep ensembles).
        on_result(indices, results), if given, receives each finished chunk: the positions of its cells
        in `cells` and their results.
        serial: one task a cell, one at a time (timings: a thread that waits for the GIL while another
        runs Python adds milliseconds to a timed kernel call).
        cost: per cell, its relative cost, for the progress line's estimate of the time left (None: alike).
        """
        cells = list(cells)
        if not cells:
            return []
        n_tasks = len(cells) if serial else min(len(cells), self.workers * self.tasks_per_worker)
        if batched:   # about LANES_PER_TASK cells a task, and every worker busy
            # However large the sweep: a task is what an interrupt or a lost worker costs, and what one
            # progress line and one store commit cover (a cap of 16 tasks a worker made 1e6 cells 32 tasks).
            # Rounded up to a multiple of the workers: 13 tasks on 2 workers leave one worker idle for the last.
            per_worker = -(-len(cells) // (LANES_PER_TASK * self.workers))
            n_tasks = len(cells) if serial else min(len(cells), self.workers * per_worker)
            # Contiguous chunks: neighbouring cells (the seeds of one omega) need about as many lockstep
            # rounds, so few lanes of a chunk idle while the others finish.
            bounds = [len(cells) * k // n_tasks for k in range(n_tasks + 1)]
            positions = [range(bounds[k], bounds[k + 1]) for k in range(n_tasks)]
        else:
            # Interleaved chunks: neighbouring cells (similar omega, similar cost) go to different tasks,
            # which balances the load.
            positions = [range(k, len(cells), n_tasks) for k in range(n_tasks)]
        # Either way, results do not depend on the chunking.
        chunks = [[cells[i] for i in pos] for pos in positions]
        ordered = [None] * len(cells)
        weights = None if cost is None else [float(sum(cost[i] for i in pos)) for pos in positions]
        progress = Progress(label, len(cells), self.progress, self.log, weight=None if cost is None else sum(weights))

        def finished(k, results):
            for i, r in zip(positions[k], results):
                ordered[i] = r
            progress.advance(len(results), None if weights is None else weights[k])
            if on_result is not None:
                on_result(positions[k], results)

        where = f"{self.workers} workers at {self.scheduler}" if self._client else f"{self.workers} threads"
        header = f"  {label}: {len(cells)} in {len(chunks)} tasks on {where}"
        if self.progress:
            print(header, file=sys.stderr, flush=True)
        if self.log is not None:
            self.log(header)
        with progress:
            self._map(chunks, func, const, batched, serial, progress, finished)
        return ordered

    def _map(self, chunks, func, const, batched, serial, progress, finished):
        if self._client is not None:
            from distributed import as_completed

            def submit(k, c):
                return self._client.submit(_run_chunk, func, c, const, batched, key=f"chunk-{k}-{time.time_ns()}",
                                           pure=False, retries=RETRIES)

            with self._lost(progress):
                if serial:
                    for k, c in enumerate(chunks):
                        finished(k, submit(k, c).result())
                    return
                futures = [submit(k, c) for k, c in enumerate(chunks)]
                index = {f.key: k for k, f in enumerate(futures)}
                try:
                    for future in as_completed(futures, loop=self._client.loop):
                        finished(index[future.key], future.result())
                except BaseException:
                    if self._client.status == "running":
                        self._client.cancel(futures)
                    raise
        else:
            tasks = {f"chunk-{k}": (_run_chunk, func, c, const, batched) for k, c in enumerate(chunks)}
            dask.threaded.get(tasks, list(tasks), num_workers=1 if serial else self.workers,
                              callbacks=_chunk_callbacks(finished))

    @contextmanager
    def _lost(self, progress):
        """The scheduler gone (killed, its node lost, the network down) as one ClusterLost line, not
        distributed's traceback: the futures are cancelled for 'scheduler-connection-lost' at once, or
        a comm error surfaces."""
        from distributed.client import FutureCancelledError

        try:
            with _quiet("distributed"):
                yield
        except FutureCancelledError as e:
            reason = getattr(e, "reason", None) or "its futures were cancelled"
            raise ClusterLost(self.scheduler, reason, progress.done, progress.total) from None
        except (OSError, TimeoutError) as e:   # distributed's CommClosedError is an OSError
            if self._client is not None and self._client.status == "running":
                raise
            raise ClusterLost(self.scheduler, type(e).__name__, progress.done, progress.total) from None


def connect(address: str):
    """A distributed.Client for `address`, or a one-line refusal within about CONNECT_TIMEOUT seconds.

    The address is parsed, its host resolved and its port tried first: distributed itself retries a
    host that does not resolve until its own timeout, and reports it with a traceback.
    """
    import socket

    from distributed import Client
    from distributed.comm.addressing import parse_address, parse_host_port

    def refuse(reason):
        return UsageError(f"--scheduler {address}: cannot reach a dask scheduler there ({reason})")

    try:
        protocol, location = parse_address(address)
        if protocol in ("tcp", "tls"):
            host, port = parse_host_port(location)
            if port is None:
                raise refuse("no port given, expected e.g. tcp://host:8786")
            with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT / 2):
                pass
    except UsageError:
        raise
    except (OSError, ValueError, TypeError) as e:
        raise refuse(str(e).splitlines()[0] if str(e) else type(e).__name__) from None
    reason = _not_a_scheduler(address)
    if reason:
        raise refuse(reason)
    try:
        with _quiet("distributed"):
            return Client(address, set_as_default=False, timeout=CONNECT_TIMEOUT)
    except Exception as e:   # distributed raises OSError, TimeoutError and its own comm errors
        raise refuse(str(e).splitlines()[0] if str(e) else type(e).__name__) from None


@contextmanager
def _quiet(logger):
    """distributed logs a failed handshake, or a lost scheduler, as an error with a traceback, from the
    logger and from children with levels of their own (distributed.client); drumflow's one line says it."""
    import logging

    names = [logger, *(n for n in logging.root.manager.loggerDict if n.startswith(logger + "."))]
    levels = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for n, level in levels.items():
            logging.getLogger(n).setLevel(level)


def _not_a_scheduler(address) -> str | None:
    """Why `address` is not a dask scheduler (None: it answers as one), asked within CONNECT_TIMEOUT: its
    identity over distributed's own comm. Something else at that port (a web server, another protocol)
    would otherwise be read as a frame length ('Unable to allocate 3.07 EiB') and retried for 30 s."""
    import asyncio

    from distributed.comm import connect as comm_connect

    async def identity():
        comm = await comm_connect(address, timeout=CONNECT_TIMEOUT / 2)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            await comm.close()

    async def ask():
        return await asyncio.wait_for(identity(), CONNECT_TIMEOUT / 2)

    try:
        with _quiet("distributed"):
            answer = asyncio.run(ask())
    except (asyncio.TimeoutError, TimeoutError):
        return "no answer as a dask scheduler within the timeout"
    except Exception as e:   # garbage frames: MemoryError, ValueError, comm errors
        return f"it answers, but not as a dask scheduler ({type(e).__name__})"
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        return "it answers, but not as a dask scheduler"
    return None
