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

import numpy as np

from .errors import SpecError

NS_PER_NOISY_STEP = 30.0       # a step of a lockstep lane (13.5 ns measured on Fig. 3), margin for small batches
NS_PER_RK4_STEP = 150.0        # four drift evaluations and the event tests
BYTES_PER_CELL = 4096          # a cell's result, its key and its share of the assembly
MAX_AXIS = 10_000_000          # values in one swept axis
MAX_STEPS_PER_CELL = 1e11      # about two hours of one core for a single path
MAX_CORE_SECONDS = 30 * 86400  # a month of one core
MAX_SAMPLES = 10_000_000       # trajectory samples of one recorded cell


class Estimate(NamedTuple):
    cells: int
    steps: float
    core_seconds: float
    bytes: float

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


def estimate(spec) -> Estimate:
    """Cells, steps, core time and memory of a validated spec."""
    params = 1
    for d in spec.param_dims:
        params *= len(getattr(spec.sweep, d))
    if spec.study == "deterministic":
        cells = params * len(spec.sweep.omega)
        steps = cells * min(spec.integrator.t_max, 100.0) / spec.integrator.dt   # an avalanche ends within ~100
        return Estimate(cells, steps, steps * NS_PER_RK4_STEP * 1e-9, cells * BYTES_PER_CELL)
    if spec.study == "continuous_ramp":   # the ramp runs up to omega_T, (omega_T - omega0) / epsilon in time
        cells = len(spec.ramp.epsilon)
        steps = float(np.sum(np.minimum(spec.integrator.t_max, spec.ramp.omega_max / spec.ramp.epsilon))) \
            / spec.integrator.dt
        return Estimate(cells, steps, steps * NS_PER_RK4_STEP * 1e-9, cells * BYTES_PER_CELL)
    if spec.study == "schemes":   # a sweep over omega, then ~40 root iterations, per (scheme, dt)
        cells = params * len(spec.integrator.schemes) * len(spec.integrator.dt)
        steps = params * len(spec.integrator.schemes) * (len(spec.sweep.omega) + 40) * \
            float(np.sum(min(spec.integrator.t_max, 100.0) / spec.integrator.dt))
        return Estimate(cells, steps, steps * NS_PER_RK4_STEP * 1e-9, cells * BYTES_PER_CELL)
    if spec.study in ("noisy", "phase"):
        cells = params * len(spec.sweep.omega) * len(spec.sweep.Delta) * spec.sweep.seeds
        steps = cells * spec.integrator.t_end / spec.integrator.dt
        if spec.study == "phase":
            return Estimate(cells, steps, steps * NS_PER_NOISY_STEP * 1e-9, cells * BYTES_PER_CELL)
        samples = spec.output.trajectory_t / spec.output.trajectory_dt
        memory = cells * BYTES_PER_CELL + len(spec.output.trajectories) * 2 * samples * 3 * 8 * 3
        return Estimate(cells, steps, steps * NS_PER_NOISY_STEP * 1e-9, memory)
    if spec.study == "ramp":
        tps = np.atleast_1d(spec.ramp.time_per_step)
        cells = params * len(tps) * len(spec.sweep.Delta) * spec.sweep.seeds
        steps = cells / len(tps) * 2 * len(spec.ramp.omega) * float(np.sum(tps)) / spec.integrator.dt
        return Estimate(cells, steps, steps * NS_PER_NOISY_STEP * 1e-9,
                        cells * (BYTES_PER_CELL + 2 * len(spec.ramp.omega) * 7 * 8 * 3))
    rk4, siem = spec.rk4, spec.siem
    rk4_steps = sum(100.0 / dt for dt in rk4.dt) * (rk4.repeats * 3 + 1)          # 3 timing rounds
    per_level = (siem.flow_seeds * siem.flow_t + siem.stop_trials * siem.stop_t
                 + siem.variance_seeds * 1.1 * siem.variance_t)
    siem_steps = sum(per_level / (m * siem.fine_dt) * (m + 3) for m in siem.levels) + per_level / siem.fine_dt
    cells = len(rk4.dt) + 2 * len(siem.levels) + 2
    return Estimate(cells, rk4_steps + siem_steps,
                    rk4_steps * NS_PER_RK4_STEP * 1e-9 + siem_steps * NS_PER_NOISY_STEP * 1e-9,
                    siem.stop_trials * 24 * 2 * len(siem.levels) + cells * BYTES_PER_CELL)


def check(spec) -> Estimate:
    """Refuse a spec of absurd size, naming the key; returns its estimate otherwise."""
    path = spec.path
    if spec.study == "noisy":
        samples = spec.output.trajectory_t / spec.output.trajectory_dt
        if spec.output.trajectories and samples > MAX_SAMPLES:
            raise SpecError(path, "output.trajectory_dt", f"trajectory_t / trajectory_dt = {samples:.3g} samples per "
                                                          f"trajectory; at most {MAX_SAMPLES:.0e}")
    if spec.study in ("noisy", "ramp", "phase"):
        span = spec.integrator.t_end if spec.study != "ramp" else \
            2 * len(spec.ramp.omega) * float(np.max(spec.ramp.time_per_step))
        per_cell = span / spec.integrator.dt
        if per_cell > MAX_STEPS_PER_CELL:
            key = "integrator.dt" if spec.integrator.dt < 1e-7 else \
                ("integrator.t_end" if spec.study != "ramp" else "ramp.time_per_step")
            raise SpecError(path, key, f"{per_cell:.3g} steps per cell (simulated time / dt); at most "
                                       f"{MAX_STEPS_PER_CELL:.0e}")
    est = estimate(spec)
    memory = machine_memory()
    if est.bytes > memory:
        raise SpecError(path, _largest_key(spec), f"the run would need ~{est.bytes / 1e9:.3g} GB, more than this "
                                                  f"machine's {memory / 1e9:.3g} GB")
    if est.core_seconds > MAX_CORE_SECONDS:
        key = "rk4.repeats" if spec.study == "accuracy" else _largest_key(spec)
        raise SpecError(path, key, f"the run would take ~{_duration(est.core_seconds)} of one core; at most "
                                   f"{_duration(MAX_CORE_SECONDS)}")
    return est


def _largest_key(spec) -> str:
    """The sweep key with the most values: where a run's size comes from."""
    if spec.study == "accuracy":
        return "siem.stop_trials"
    sizes = {f"sweep.{d}": len(getattr(spec.sweep, d)) for d in (*spec.param_dims, "omega", "Delta")
             if getattr(spec.sweep, d, None) is not None}
    if getattr(spec.sweep, "seeds", None):
        sizes["sweep.seeds"] = spec.sweep.seeds
    return max(sizes, key=sizes.get)
