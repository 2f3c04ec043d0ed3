"""What a run will cost, estimated from its spec before anything runs; absurd sizes are refused.

The estimate (cells, steps, memory, core time) is printed before a run computes. A spec whose
memory would exceed this machine's, or whose time or sample count is beyond any sensible run, is a
SpecError naming the key to change. The time comes from this machine's own earlier runs of the study
(the history's ns per step); before the first, from the ballpark per-step costs below, and says so.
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
    kernel_steps: tuple = ()                # ((kernel, steps[, "serial"]), ...): which kernel makes the steps
                                            # ("lanes", "few_lanes", "rk4", "ramp"); "serial": one worker
                                            # runs them

    def describe(self, workers: int, calibration=None, probe=None) -> str:
        """One line. Its time, by what is known: calibration, (ns per step, runs) of this dataset's earlier runs
        on this machine (tracking.ns_per_step); else probe(kernel) -> ns per step measured now (calibrate.py);
        else the ballpark of this module's constants. The line says which."""
        if calibration is not None:
            ns, runs = calibration
            wall, basis = self.steps * ns * 1e-9 / workers, f"from {runs} earlier run{'s' * (runs > 1)} here"
        elif probe is not None and self.kernel_steps:
            wall = sum(part[1] * probe(part[0]) * 1e-9 / (1 if "serial" in part[2:] else workers)
                       for part in self.kernel_steps)
            basis = "from this machine's kernels, measured now"
        else:
            wall, basis = self.core_seconds / workers, "ballpark: no run of this study recorded on this machine yet"
        # Under a second the run is its fixed costs (loading kernels, planning, assembly): no number is honest.
        time_text = f"~{_duration(wall)}" if wall >= 0.95 else "under 1 s"
        return (f"estimate: {self.cells} cells, {self.steps:.2g} steps, {time_text} "
                f"on {workers} workers ({basis}), ~{self.bytes / 1e6:.0f} MB")


FEW_LANES = 64   # a lane study of fewer cells than this runs them in narrow rounds (calibrate.py's few_lanes)


def lanes(cells: int) -> str:
    """The kernel name that prices a lane study of `cells` cells (calibrate.ns_per_step)."""
    return "lanes" if cells >= FEW_LANES else "few_lanes"


def scaled(est: Estimate, share: float) -> Estimate:
    """The estimate of a share of its cells (those left to compute)."""
    return est._replace(cells=round(est.cells * share), steps=est.steps * share, core_seconds=est.core_seconds * share,
                        kernel_steps=tuple((part[0], part[1] * share, *part[2:]) for part in est.kernel_steps))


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
