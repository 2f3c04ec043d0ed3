"""drumflow bench: kernel throughput against its floor, parallel speed-up, and the alternatives a user would write.

Reports, in one run (figures, not pass/fail; the targets are printed beside them), also:
  - the cell store's overhead per canonical cell against its compute, bytes per cell, and the time
    and peak memory of assembling 32,000 cells from a full store;
  - the noisy kernel's nanoseconds per flowing step against a floor loop that does only the model
    arithmetic and the normal draw (target: within 1.3x), and steps per second per core;
  - the speed-up from 1 to 2 workers on a full omega x seed sweep (target: at least 1.8x);
  - a numpy-vectorised ensemble of the same model (time-stepped, no bridge) and scipy's solve_ivp with
    events for the deterministic sweep, side by side with the kernels that replace them;
  - with --full, the canonical Fig. 3 dataset on 1 and 2 workers (target: under a minute on 2).
Timings are the best of a few rounds, after a warm-up that compiles (or loads) the kernels: on a
shared machine a single round can be 20 % slow.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from numba import njit

from . import kernels as K
from . import model, orchestration
from .model import Params
from .runner import Executor
from .spec import load
from .studies import deterministic
from .studies._paths import Path as NoisyPath
from .studies._paths import streams

P = Params(0.87, 0.77, 0.1)
BAND, TAU_CF = 0.01, 50.0   # the canonical observables
DT = 1e-3
ROUNDS = 3


def best_of(fn, rounds=ROUNDS):
    """Smallest wall time of `rounds` calls of fn(), and its last result."""
    best, out = math.inf, None
    for _ in range(rounds):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


@njit(**K.JIT)
def floor_loop(gauss, n, v, phi, tan_phi_d, dOm, omega, noise, dt):
    """The floor: n semi-implicit steps of the flowing drift with one normal each, and nothing else."""
    for _ in range(n):
        v = v + K.drift(v, math.sin(phi), math.cos(phi), tan_phi_d, dOm) * dt + noise * gauss.standard_normal()
        phi = phi + (omega - v) * dt
    return v + phi


K.track_sources(globals(), sys.modules[__name__], *K.SOURCES)


def kernel_ns_per_step(omega, Delta, t_run):
    """ns per flowing step of kernels.evolve on one path from the fixed point, and the flowing steps."""
    level = float(P.phi_CF(omega))

    def run():
        gauss, unif = streams(1, omega, Delta, 0)
        path = NoisyPath(P, Delta, DT, BAND, TAU_CF, gauss, unif).set_flowing(omega, level)
        path.run(omega, t_run, level)
        return path.acc["time"][0] - path.acc["rest"][0]

    run()
    seconds, flowing = best_of(run)
    steps = flowing / DT
    return 1e9 * seconds / steps, steps


def floor_ns_per_step(loop, omega, Delta, n):
    gauss, _ = streams(1, omega, Delta, 0)
    args = (float(omega), float(P.phi_CF(omega)), P.tan_phi_d, P.dOm, float(omega), Delta * math.sqrt(DT), DT)
    loop(gauss, 10, *args)
    seconds, _ = best_of(lambda: loop(gauss, n, *args))
    return 1e9 * seconds / n


def numpy_ensemble(omegas, Delta, n_seeds, t_run, rng):
    """What a user would write without drumflow: the ensemble as arrays, one vectorised step at a time.

    Same model and scheme (semi-implicit Euler-Maruyama), but rest phases are time-stepped and stops
    are only checked at the samples (no bridge). Returns the time average of phi per path.
    """
    omega = np.repeat(np.asarray(omegas, float), n_seeds)
    v = np.zeros_like(omega)
    phi = np.full_like(omega, P.phi_s)
    flowing = np.zeros(omega.shape, bool)
    total = np.zeros_like(omega)
    noise = Delta * math.sqrt(DT)
    steps = int(round(t_run / DT))
    for _ in range(steps):
        v1 = v + P.drift(v, phi) * DT + noise * rng.standard_normal(v.shape)
        v1 = np.where(flowing, v1, 0.0)
        phi1 = phi + (omega - v1) * DT
        stop = flowing & (v1 <= 0.0) & (phi1 <= P.phi_s)
        v = np.where(stop, 0.0, v1)
        flowing = (flowing & ~stop) | (~flowing & (phi1 >= P.phi_s))
        total += 0.5 * (phi + phi1) * DT
        phi = phi1
    return total / t_run, steps * omega.size


def fig3_omegas(experiments):
    return load(experiments / "fig3.toml").sweep.omega


def kernel_ensemble(omegas, Delta, n_seeds, t_run):
    """The same ensemble through the pipeline's kernel, one path after another on one core."""
    out = []
    for w in omegas:
        for s in range(n_seeds):
            gauss, unif = streams(2, float(w), Delta, s)
            path = NoisyPath(P, Delta, DT, BAND, TAU_CF, gauss, unif)
            path.run(float(w), t_run, float(P.phi_CF(w)))
            out.append(path.statistics()["phi_mean"])
    return np.array(out)


def scipy_sweep(omegas, rtol):
    """The deterministic sweep as a user would write it with scipy: solve_ivp with a terminal stop event.

    Continuous-flow omegas never stop and run to t = 200; T_av is NaN there, as in the dataset.
    """
    from scipy.integrate import solve_ivp

    tan_phi_d, dOm = P.tan_phi_d, P.dOm
    T_av = np.full(len(omegas), np.nan)
    for i, w in enumerate(omegas):
        def rhs(t, y, w=w):   # plain floats: numpy ufuncs on scalars would slow the alternative unfairly
            return [model.drift(y[0], math.sin(y[1]), math.cos(y[1]), tan_phi_d, dOm), w - y[0]]

        def stop(t, y):
            return y[0]
        stop.terminal, stop.direction = True, -1
        sol = solve_ivp(rhs, (0.0, 200.0), [0.0, P.phi_s], method="DOP853", rtol=rtol, atol=rtol * 1e-2,
                        events=stop)
        if sol.t_events[0].size:
            T_av[i] = sol.t_events[0][0]
    return T_av


def kernel_sweep(omegas, dt):
    cfg = deterministic.rk4_config(dt, 1e4)
    return np.array([deterministic.avalanche_cell((P.coefficients(), float(w)), cfg).T_av for w in omegas])


def sweep_speedup(spec, rounds=ROUNDS):
    """Wall times of the noisy study's build on 1 and 2 workers, and the speed-up.

    The machine's own speed drifts by up to 20 % over minutes (it is shared), so each round times
    1 and 2 workers back to back and the speed-up is the median of the rounds' ratios; the times
    reported are each count's best.
    """
    times, ratios = {1: math.inf, 2: math.inf}, []
    for _ in range(rounds):
        pair = {}
        for n in (1, 2):
            with Executor(workers=n, progress=False) as ex:
                pair[n] = orchestration.build(spec, ex)[1]
            times[n] = min(times[n], pair[n])
        ratios.append(pair[1] / pair[2])
    return times, float(np.median(ratios)), (min(ratios), max(ratios))


def _shortened(spec, t_end):
    return replace(spec, integrator=replace(spec.integrator, t_end=t_end))


def _synthetic_noisy_result(rng) -> dict:
    """A result shaped like a noisy cell's (the store's cost does not depend on the values)."""
    from .studies._paths import STAT_ATTRS

    return {"status": 0, **{name: float(rng.random()) for name in STAT_ATTRS}}


def store_costs(spec, rounds=ROUNDS):
    """Per cell: seconds to key, encode and store a noisy cell (in chunks, as a run stores them), bytes."""
    import tempfile

    from . import cells as cellstore
    from .studies import noisy as noisy_study

    plan = noisy_study.plan(spec)
    rng = np.random.default_rng(0)
    results = [_synthetic_noisy_result(rng) for _ in plan.cells]
    chunk = max(1, len(plan.cells) // 32)
    best, size = math.inf, 0
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            cells = cellstore.CellStore(tmp)
            start = time.perf_counter()
            for i in range(0, len(results), chunk):
                cells.put([(cellstore.cell_key(w), "noisy", noisy_study.NUMERICS_VERSION, w, r)
                           for w, r in zip(plan.what[i:i + chunk], results[i:i + chunk])])
            best = min(best, (time.perf_counter() - start) / len(results))
            cells.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            size = cells.size() / len(results)
            cells.close()
    return best, size


def canonical_cell_seconds(spec, n=4):
    """Seconds of one canonical noisy cell on one core (mean over n omegas across the sweep)."""
    from .studies import noisy as noisy_study

    plan = noisy_study.plan(spec)
    picks = [plan.cells[i] for i in np.linspace(0, len(plan.cells) - 1, n).astype(int)]
    noisy_study.noisy_cell(plan.cells[0], replace(spec.integrator, t_end=1.0, transient=0.5), spec.observables)
    start = time.perf_counter()
    for cell in picks:
        noisy_study.noisy_cell(cell, *plan.const)
    return (time.perf_counter() - start) / n


ASSEMBLY = """
import resource, sys, time, json, numpy as np
from dataclasses import replace
from pipeline import cells as cellstore, orchestration
from pipeline.bench import _synthetic_noisy_result
from pipeline.runner import Executor
from pipeline.spec import load
from pipeline.studies import noisy
spec = load(sys.argv[1])
spec = replace(spec, sweep=replace(spec.sweep, Delta=np.linspace(0.01, 0.2, 20)), output=replace(spec.output, trajectories=()))
plan = noisy.plan(spec)
rng = np.random.default_rng(0)
cells = cellstore.CellStore(sys.argv[2])
for i in range(0, len(plan.cells), 1000):
    cells.put([(cellstore.cell_key(w), "noisy", noisy.NUMERICS_VERSION, w, _synthetic_noisy_result(rng))
               for w in plan.what[i:i + 1000]])
start = time.perf_counter()
with Executor(workers=1, progress=False) as ex:
    out = orchestration.compute(spec, ex, cells, say=lambda line: None)
print(json.dumps({"cells": out.total, "cached": out.cached, "seconds": time.perf_counter() - start,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def assembly_from_store(experiments):
    """A 32,000-cell dataset (the Fig. 3 grid with 20 Delta) assembled from a full store, in a fresh process."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run([sys.executable, "-c", ASSEMBLY, str(experiments / "fig3.toml"), tmp],
                           capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def deterministic_cell_costs(experiments):
    """Seconds per deterministic cell: computing it, and keying, encoding and storing it."""
    import tempfile

    from . import cells as cellstore
    from .studies import deterministic as det

    spec = load(experiments / "deterministic.toml")
    plan = det.plan(spec)
    det.avalanche_result(plan.cells[0], *plan.const)
    compute, results = best_of(lambda: [det.avalanche_result(c, *plan.const) for c in plan.cells])
    what = [{"study": "deterministic", "cell": list(c[0]) + [c[1]]} for c in plan.cells]
    with tempfile.TemporaryDirectory() as tmp:
        cells = cellstore.CellStore(tmp)
        put, _ = best_of(lambda: cells.put([(cellstore.cell_key(w), "deterministic", det.NUMERICS_VERSION, w,
                                              {k: float(v) for k, v in r.items()}) for w, r in zip(what, results)]))
        cells.close()
    return compute / len(plan.cells), put / len(plan.cells)


def report(experiments: Path, full: bool, out=print):
    rows = []

    def row(what, value, target=""):
        rows.append((what, value, target))
        out(f"  {what:<62s} {value:>16s}   {target}")

    out("noisy kernel against its floor (dt = 1e-3, Delta = 0.05, one core)")
    ns_cf, _ = kernel_ns_per_step(0.8, 0.05, 2000.0)
    ns_floor = floor_ns_per_step(floor_loop, 0.8, 0.05, 2_000_000)
    ns_ss, _ = kernel_ns_per_step(0.1, 0.05, 20000.0)
    row("kernel, continuous flow (omega = 0.8)", f"{ns_cf:.1f} ns/step")
    row("kernel, stick-slip (omega = 0.1: bridge tests, stops)", f"{ns_ss:.1f} ns/step")
    row("floor loop (drift arithmetic + one normal draw)", f"{ns_floor:.1f} ns/step")
    row("ratio kernel / floor (continuous flow)", f"{ns_cf / ns_floor:.2f}", "target <= 1.3")
    row("steps per second per core", f"{1e9 / ns_cf:.3g}")

    out("noisy ensemble: numpy-vectorised alternative against the kernel (one core)")
    omegas, seeds, t_run = fig3_omegas(experiments), 16, 50.0   # the Fig. 3 ensemble, 1600 paths
    t_np, (m_np, n_np) = best_of(lambda: numpy_ensemble(omegas, 0.05, seeds, t_run, np.random.default_rng(0)),
                                 rounds=2)
    kernel_ensemble(omegas[:1], 0.05, 1, 1.0)
    t_k, m_k = best_of(lambda: kernel_ensemble(omegas, 0.05, seeds, t_run), rounds=2)
    row(f"numpy, {omegas.size * seeds} paths x {t_run:g} time units (no bridge)", f"{1e9 * t_np / n_np:.1f} ns/path-step")
    row("kernel, the same paths one after another (bridge on)", f"{1e9 * t_k / n_np:.1f} ns/path-step")
    row("speed-up of the kernel over numpy", f"{t_np / t_k:.2f}x")
    a, b = m_np.reshape(omegas.size, seeds), m_k.reshape(omegas.size, seeds)
    z = (a.mean(1) - b.mean(1)) / np.sqrt((a.var(1, ddof=1) + b.var(1, ddof=1)) / seeds)
    row("<phi> per omega, numpy minus kernel: RMS in standard errors", f"{np.sqrt(np.mean(z * z)):.2f}",
        "(about 1: the same physics)")

    out("deterministic sweep: scipy solve_ivp with events against the RK4 kernel (one core)")
    det = load(experiments / "deterministic.toml")
    w = det.sweep.omega
    ref = scipy_sweep(w, 1e-12)
    kernel_sweep(w[:1], det.integrator.dt)
    t_k, T_k = best_of(lambda: kernel_sweep(w, det.integrator.dt))
    t_s, T_s = best_of(lambda: scipy_sweep(w, 1e-9), rounds=1)
    row(f"kernel (RK4, dt = {det.integrator.dt:g}), {w.size} omega values",
        f"{1e3 * t_k:.1f} ms", f"max |T_av error| {np.nanmax(np.abs(T_k - ref)):.1e}")
    row("scipy solve_ivp DOP853, rtol 1e-9, terminal event", f"{1e3 * t_s:.1f} ms",
        f"max |T_av error| {np.nanmax(np.abs(T_s - ref)):.1e}")
    row("speed-up of the kernel over scipy", f"{t_s / t_k:.0f}x")

    fig3 = load(experiments / "fig3.toml")
    spec = fig3 if full else _shortened(fig3, fig3.integrator.transient + 100.0)
    what = "canonical Fig. 3" if full else "Fig. 3 sweep, 100 time units measured instead of 2000"
    out(f"parallel speed-up: {what} ({spec.sweep.omega.size} omega x {spec.sweep.seeds} seeds)")
    times, speedup, (lo, hi) = sweep_speedup(spec, rounds=2 if full else ROUNDS)
    row("1 worker", f"{times[1]:.2f} s")
    row("2 workers", f"{times[2]:.2f} s", "target < 60 s (canonical)" if full else "")
    row("speed-up 1 -> 2 workers (median of paired rounds)", f"{speedup:.2f}x",
        f"target >= 1.8 (rounds: {lo:.2f} .. {hi:.2f})")

    out("the cell store (results/.cache/cells.sqlite)")
    per_cell, size = store_costs(fig3)
    cell = canonical_cell_seconds(fig3)
    row("store a canonical Fig. 3 cell (key, encode, commit in chunks)", f"{1e6 * per_cell:.0f} us/cell")
    row("compute a canonical Fig. 3 cell (one core, 4 omegas)", f"{cell:.3f} s/cell")
    row("store overhead / compute", f"{100 * per_cell / cell:.3f} %", "target < 2 %")
    row("bytes per stored cell", f"{size:.0f} B")
    det_compute, det_put = deterministic_cell_costs(experiments)
    row("deterministic cell: compute / store", f"{1e6 * det_compute:.0f} / {1e6 * det_put:.0f} us",
        "stored only if storing is cheaper")
    a = assembly_from_store(experiments)
    row(f"assemble {a['cells']} cells (100 omega x 20 Delta x 16 seeds) from the store", f"{a['seconds']:.2f} s",
        "target < 10 s")
    row("peak memory of that process (imports and filling the store included)", f"{a['peak_mb']:.0f} MB")
    return rows

