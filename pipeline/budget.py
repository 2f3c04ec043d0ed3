"""What a run will cost, estimated from its spec before anything runs; absurd sizes are refused.

The estimate (cells, steps, memory, core time) is printed before a run computes. A spec whose
memory would exceed this machine's, or whose time or sample count is beyond any sensible run, is a
SpecError naming the key to change. The per-step costs are ballpark figures of this machine
(docs/benchmarks.md): the estimate is for planning, not a benchmark.
"""
from __future__ import annotations

import math
import os
from typing import NamedTuple

from .errors import SpecError

NS_PER_NOISY_STEP = 30.0       # a step of a lockstep lane (13.5 ns measured on Fig. 3), margin for small batches
NS_PER_RK4_STEP = 150.0        # four drift evaluations and the event tests
BYTES_PER_CELL = 4096          # a cell's result, its key and its share of the assembly
MAX_AXIS = 10_000_000          # values in one swept axis
MAX_STEPS_PER_CELL = 1e11      # about two hours of one core for a single path
MAX_CORE_SECONDS = 30 * 86400  # a month of one core
MAX_SAMPLES = 10_000_000       # trajectory samples of one recorded cell


class Estimate(NamedTuple):
    """What a study (its `estimate`) expects a spec to cost; the keys name what to change when it is too much."""

    cells: int
    steps: float
    core_seconds: float
    bytes: float
    steps_per_cell: float = 0.0             # the longest cell's steps (0: not limited)
    steps_key: str = "integrator.t_end"     # what sets steps_per_cell
    size_key: str | None = None             # what sets the memory (None: the largest sweep key)
    time_key: str | None = None             # what sets the core time (None: the largest sweep key)

    def describe(self, workers: int) -> str:
        return (f"estimate: {self.cells} cells, {self.steps:.2g} steps, ~{_duration(self.core_seconds / workers)} "
                f"on {workers} workers, ~{self.bytes / 1e6:.0f} MB")


def machine_memory() -> float:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def param_sets(spec) -> int:
    """How many parameter sets a spec's swept model parameters make."""
    n = 1
    for d in spec.param_dims:
        n *= len(getattr(spec.sweep, d))
    return n


def check(spec, est: Estimate) -> Estimate:
    """Refuse a spec of absurd size (a study's estimate of it), naming the key to change; returns est."""
    path = spec.path
    if est.steps_per_cell > MAX_STEPS_PER_CELL:
        dt = getattr(spec.integrator, "dt", None)
        key = "integrator.dt" if dt is not None and dt < 1e-7 else est.steps_key
        raise SpecError(path, key, f"{est.steps_per_cell:.3g} steps per cell (simulated time / dt); at most "
                                   f"{MAX_STEPS_PER_CELL:.0e}")
    memory = machine_memory()
    if est.bytes > memory:
        raise SpecError(path, est.size_key or largest_sweep_key(spec),
                        f"the run would need ~{est.bytes / 1e9:.3g} GB, more than this machine's {memory / 1e9:.3g} GB")
    if est.core_seconds > MAX_CORE_SECONDS:
        raise SpecError(path, est.time_key or largest_sweep_key(spec),
                        f"the run would take ~{_duration(est.core_seconds)} of one core; at most "
                        f"{_duration(MAX_CORE_SECONDS)}")
    return est


def largest_sweep_key(spec) -> str:
    """The sweep key with the most values: where a run's size comes from."""
    sizes = {f"sweep.{d}": len(getattr(spec.sweep, d)) for d in (*spec.param_dims, "omega", "Delta")
             if getattr(spec.sweep, d, None) is not None}
    if getattr(spec.sweep, "seeds", None):
        sizes["sweep.seeds"] = spec.sweep.seeds
    return max(sizes, key=sizes.get) if sizes else "sweep"
