"""drumflow bench: kernel throughput against its floor, parallel speed-up, and the alternatives a user would write.

Reports, in one run (figures, not pass/fail; the targets are printed beside them), after the machine (CPU,
numba target, SIMD: simd.py), also:
  - the cell store's overhead per canonical cell against its compute, bytes per cell, and the time
    and peak memory of assembling 32,000 cells from a full store;
  - the lockstep ensemble kernel's nanoseconds per path-step in continuous flow and in stick-slip,
    timed round by round beside the previous scalar kernel and a minimal loop that does only the
    model arithmetic and one normal draw (targets: 3.4x and 2x faster), and where its time goes;
  - on an AVX-512 machine, the same kernels compiled for AVX2, so that no change is tuned to one width;
  - the pipeline's own cost per cell of a large sweep beside the code it replaced (overhead.py);
  - the speed-up from 1 to 2 workers on a full omega x seed sweep (target: at least 1.8x);
  - a numpy-vectorised ensemble of the same model (time-stepped, no bridge) and scipy's solve_ivp with
    events for the deterministic sweep, side by side with the kernels that replace them;
  - with --full, the canonical Fig. 3 dataset on 1 and 2 workers (target: at most 15 s on 2).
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

from . import ensemble as E
from . import kernels as K
from . import model, orchestration, overhead, simd, trig
from .calibrate import best_of
from .jitcache import track_sources
from .model import Params
from .runner import Executor
from .studies import load
from .studies import deterministic
from .studies._paths import Paths, ReferencePath, streams

P = Params(0.87, 0.77, 0.1)
BAND, TAU_CF = 0.01, 50.0   # the canonical observables
DT = 1e-3
ROUNDS = 3


@njit(**K.JIT)
def floor_loop(gauss, n, v, phi, tan_phi_d, dOm, omega, noise, dt):
    """The floor: n semi-implicit steps of the flowing drift with one normal each, and nothing else."""
    for _ in range(n):
        v = v + K.drift(v, math.sin(phi), math.cos(phi), tan_phi_d, dOm) * dt + noise * gauss.standard_normal()
        phi = phi + (omega - v) * dt
    return v + phi


track_sources(globals(), sys.modules[__name__], *E.SOURCES)


def ensemble_run(omega, Delta, lanes, t_run, flowing=True):
    """The production kernel: `lanes` paths in lockstep for t_run; returns (seconds, path-steps, flowing steps)."""
    level = float(P.phi_CF(omega))
    paths = Paths(P, Delta, DT, BAND, TAU_CF, [(1, (omega, Delta, s)) for s in range(lanes)])
    if flowing:
        paths.set_flowing(omega, level)
    start = time.perf_counter()
    paths.run(omega, t_run, level)
    seconds = time.perf_counter() - start
    return seconds, lanes * t_run / DT, float(np.sum(paths.accs["time"] - paths.accs["rest"])) / DT


def scalar_run(omega, Delta, t_run, flowing=True):
    """The previous production kernel: reference.evolve on one path, with the Philox streams it used."""
    level = float(P.phi_CF(omega))
    gauss, unif = (np.random.Generator(np.random.Philox(s)) for s in np.random.SeedSequence(1).spawn(2))
    path = ReferencePath(P, Delta, DT, BAND, TAU_CF, gauss, unif)
    if flowing:
        path.set_flowing(omega, level)
    start = time.perf_counter()
    path.run(omega, t_run, level)
    seconds = time.perf_counter() - start
    return seconds, t_run / DT, float(path.acc["time"][0] - path.acc["rest"][0]) / DT


def floor_ns_per_step(loop, omega, Delta, n):
    gauss, _ = streams(1, omega, Delta, 0)
    args = (float(omega), float(P.phi_CF(omega)), P.tan_phi_d, P.dOm, float(omega), Delta * math.sqrt(DT), DT)
    loop(gauss, 10, *args)
    start = time.perf_counter()
    loop(gauss, n, *args)
    return 1e9 * (time.perf_counter() - start) / n


def kernels_side_by_side(omega, Delta, lanes=256, t_lanes=50.0, rounds=5):
    """ns per path-step of the lockstep kernel, the previous scalar kernel and the minimal loop, timed
    back to back in each round; returns {name: [ns per round]} (ratios are taken within a round)."""
    flowing = omega > 0.5
    ensemble_run(omega, Delta, 4, 1.0, flowing)   # compile or load
    scalar_run(omega, Delta, 1.0, flowing)
    out = {"ensemble": [], "scalar": [], "floor": []}
    for _ in range(rounds):
        sec, steps, _ = ensemble_run(omega, Delta, lanes, t_lanes, flowing)
        out["ensemble"].append(1e9 * sec / steps)
        sec, steps, _ = scalar_run(omega, Delta, t_lanes * 20, flowing)
        out["scalar"].append(1e9 * sec / steps)
        out["floor"].append(floor_ns_per_step(floor_loop, omega, Delta, 1_000_000))
    return out


def ratio(a, b):
    """Median and range over rounds of a[k] / b[k] (pairs timed in the same round)."""
    r = np.asarray(a) / np.asarray(b)
    return float(np.median(r)), float(r.min()), float(r.max())


@njit(**K.JIT)
def _sincos_loop(n, x, s, c):
    for _ in range(n):
        for i in range(x.shape[0]):
            s[i], c[i] = trig.sincos(x[i])


def where_the_time_goes(lanes=256, t_run=40.0, rounds=3):
    """ns per path-step of the lockstep kernel in continuous flow, split: sin and cos alone in a loop;
    the normals, as the kernel with Delta = 0.05 less the kernel with Delta = 0 (same steps; at Delta = 0
    the kernel skips its draw pass, so the difference is the whole pass, paired in each round); and the
    rest of the step, the kernel with Delta = 0 (sin and cos included)."""
    omega = 0.8
    x = np.full(lanes, float(P.phi_CF(omega)))
    _sincos_loop(1, x, np.zeros(lanes), np.zeros(lanes))
    trig_ns = best_of(lambda: _sincos_loop(2000, x, np.zeros(lanes), np.zeros(lanes)))[0] * 1e9 / (2000 * lanes)
    ensemble_run(omega, 0.0, 4, 1.0)   # compile or load
    noisy, plain = [], []
    for _ in range(rounds):
        sec, steps, _ = ensemble_run(omega, 0.05, lanes, t_run)
        noisy.append(1e9 * sec / steps)
        sec, steps, _ = ensemble_run(omega, 0.0, lanes, t_run)
        plain.append(1e9 * sec / steps)
    return {"sin and cos (alone in a loop)": trig_ns,
            "normals (Delta = 0.05 less Delta = 0)": float(np.median(np.subtract(noisy, plain))),
            "the step without normals (Delta = 0; sin and cos included)": float(np.median(plain))}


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


def _full_spec(experiments, name):
    """The full spec of `name` where experiments/full/ has one (the run docs/results.md quotes), else the quick one."""
    full = Path(experiments) / "full" / f"{name}.toml"
    return full if full.exists() else Path(experiments) / f"{name}.toml"


def fig3_omegas(experiments):
    return load(_full_spec(experiments, "fig3")).sweep.omega


def kernel_ensemble(omegas, Delta, n_seeds, t_run):
    """The same ensemble through the pipeline's kernel: all paths as lanes of one lockstep call, one core."""
    omega = np.repeat(np.asarray(omegas, float), n_seeds)
    paths = Paths(P, Delta, DT, BAND, TAU_CF, [(2, (float(w), Delta, s % n_seeds)) for s, w in enumerate(omega)])
    paths.run(omega, t_run, P.phi_CF(omega))
    return np.array([st["phi_mean"] for st in paths.statistics()])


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
    from .studies import noisy as noisy_study

    return {"status": 0, **{name: float(rng.random()) for name in (*noisy_study.STATS, *noisy_study.CV_ATTRS)}}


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
                cells.put([(cellstore.key_of(w), "noisy", noisy_study.NUMERICS_VERSION, w, r)
                           for w, r in zip(plan.what[i:i + chunk], results[i:i + chunk])])
            best = min(best, (time.perf_counter() - start) / len(results))
            cells.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            size = cells.size() / len(results)
            cells.close()
    return best, size


def step_bias(spec, omegas=(0.1, 0.25, 0.6, 1.0), dts=(2e-3, 1e-3), fine=5e-4):
    """The step bias of <phi> and <phi_max> against the canonical Fig. 3 cells' seed-to-seed error.

    The spec's cells (its seeds, its t_end and transient) at a few omegas run at each step of `dts`
    and at `fine`, on one shared Brownian path per cell (a step of dt sums dt / fine normals of the
    cell's stream). For a first-order scheme the bias at dt is (x(dt) - x(fine)) dt / (dt - fine).
    Returns rows (omega, name, dt, bias, its standard error, the seed-to-seed s.e. of x at dt): the
    bias's own error is small where the paths stay coupled (continuous flow) and about the seed-to-
    seed error where stops decouple them (each level then draws a different number of normals).
    """
    seeds, Delta = spec.sweep.seeds, float(spec.sweep.Delta[0])
    band, tau_cf = spec.observables.extrema_band, spec.observables.cf_duration
    keys = [(spec.sweep.base_seed, (float(w), Delta, s)) for w in omegas for s in range(seeds)]
    level = np.repeat([float(P.phi_CF(w)) for w in omegas], seeds)
    omega = np.repeat(np.asarray(omegas, float), seeds)
    values = {}
    for dt in (*dts, fine):
        paths = Paths(P, Delta, dt, band, tau_cf, keys, m_sub=int(round(dt / fine)))
        paths.run(omega, spec.integrator.transient, level)
        paths.reset_statistics()
        paths.run(omega, spec.integrator.t_end, level)
        stats = paths.statistics()
        values[dt] = {name: np.array([st[name] for st in stats]).reshape(len(omegas), seeds)
                      for name in ("phi_mean", "phi_max_mean")}
    rows = []
    for k, w in enumerate(omegas):
        for name in ("phi_mean", "phi_max_mean"):
            for dt in dts:
                diff = (values[dt][name][k] - values[fine][name][k]) * dt / (dt - fine)
                se = float(np.std(values[dt][name][k], ddof=1) / math.sqrt(seeds))
                rows.append((w, name, dt, float(np.mean(diff)), float(np.std(diff, ddof=1) / math.sqrt(seeds)), se))
    return rows


def canonical_cell_seconds(spec, n_omegas=2):
    """Seconds per canonical noisy cell on one core: the seeds of n_omegas omegas across the sweep as
    one batch of lanes, as a task of the runner computes them."""
    from .studies import noisy as noisy_study

    plan = noisy_study.plan(spec)
    seeds = spec.sweep.seeds
    starts = np.linspace(0, len(plan.cells) // seeds - 1, n_omegas).astype(int) * seeds
    batch = [plan.cells[i + s] for i in starts for s in range(seeds)]
    noisy_study.noisy_cells(batch[:1], replace(spec.integrator, t_end=1.0, transient=0.5), spec.observables)
    start = time.perf_counter()
    noisy_study.noisy_cells(batch, *plan.const)
    return (time.perf_counter() - start) / len(batch)


ASSEMBLY = """
import resource, sys, time, json, numpy as np
from dataclasses import replace
from pipeline import cells as cellstore, orchestration
from pipeline.bench import _synthetic_noisy_result
from pipeline.runner import Executor
from pipeline.studies import load
from pipeline.studies import noisy
spec = load(sys.argv[1])
spec = replace(spec, sweep=replace(spec.sweep, Delta=np.linspace(0.01, 0.2, 20)), output=replace(spec.output, trajectories=()))
plan = noisy.plan(spec)
rng = np.random.default_rng(0)
cells = cellstore.CellStore(sys.argv[2])
for i in range(0, len(plan.cells), 1000):
    cells.put([(cellstore.key_of(w), "noisy", noisy.NUMERICS_VERSION, w, _synthetic_noisy_result(rng))
               for w in plan.what[i:i + 1000]])
start = time.perf_counter()
with Executor(workers=1, progress=False) as ex:
    out = orchestration.compute(spec, ex, cells, say=lambda line: None)
# VmHWM, not ru_maxrss: on Linux ru_maxrss counts the forking parent's memory too (drumflow bench's own,
# about 900 MB by then, which this line once reported as the assembly's).
try:
    peak_kb = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"cells": out.total, "cached": out.cached, "seconds": time.perf_counter() - start,
                  "peak_mb": peak_kb / 1024}))
"""


def assembly_from_store(experiments):
    """A 32,000-cell dataset (the Fig. 3 grid with 20 Delta) assembled from a full store, in a fresh process."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        p = subprocess.run([sys.executable, "-c", ASSEMBLY, str(_full_spec(experiments, "fig3")), tmp],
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
        put, _ = best_of(lambda: cells.put([(cellstore.cell_key(w), "deterministic", det.NUMERICS_VERSION, cellstore.canonical(w),
                                              {k: float(v) for k, v in r.items()}) for w, r in zip(what, results)]))
        cells.close()
    return compute / len(plan.cells), put / len(plan.cells)


def report(experiments: Path, full: bool, out=print):
    rows = []

    def row(what, value, target=""):
        rows.append((what, value, target))
        out(f"  {what:<62s} {value:>16s}   {target}")

    out(f"machine: {simd.describe(simd.machine())}")
    widths = [("", None)]
    other = simd.kernels_at_avx2()
    if other is not None:
        widths.append((" [compiled for AVX2]", other))
    out("noisy kernels side by side (dt = 1e-3, Delta = 0.05, one core; ns per path-step, best of 5 rounds;")
    out("  ratios: median over rounds, range in brackets)")
    for width, timings in widths:
        for omega, what in ((0.8, "continuous flow"), (0.1, "stick-slip")):
            t = timings[omega] if timings is not None else kernels_side_by_side(omega, 0.05)
            row(f"lockstep ensemble, 256 lanes, {what} (omega = {omega:g}){width}", f"{min(t['ensemble']):.1f} ns")
            row(f"previous scalar kernel (Philox, libm), {what}", f"{min(t['scalar']):.1f} ns")
            row("minimal loop (one normal per step, semi-implicit update)", f"{min(t['floor']):.1f} ns")
            for name, other_, want in (("previous kernel / ensemble", "scalar", ""),
                                       ("minimal loop / ensemble", "floor", "target >= 3 (issue 18)")):
                m, lo, hi = ratio(t[other_], t["ensemble"])
                row(f"  {name}", f"{m:.2f}x", f"[{lo:.2f} .. {hi:.2f}]  {want}")
    out("where the lockstep kernel's time goes (continuous flow, 256 lanes)")
    for name, ns in where_the_time_goes().items():
        row(f"  {name}", f"{ns:.1f} ns/lane-step")

    out("noisy ensemble: numpy-vectorised alternative against the kernel (one core)")
    omegas, seeds, t_run = fig3_omegas(experiments), 16, 50.0   # the Fig. 3 ensemble, 1600 paths
    t_np, (m_np, n_np) = best_of(lambda: numpy_ensemble(omegas, 0.05, seeds, t_run, np.random.default_rng(0)),
                                 rounds=2)
    kernel_ensemble(omegas[:1], 0.05, 1, 1.0)
    t_k, m_k = best_of(lambda: kernel_ensemble(omegas, 0.05, seeds, t_run), rounds=2)
    row(f"numpy, {omegas.size * seeds} paths x {t_run:g} time units (no bridge)", f"{1e9 * t_np / n_np:.1f} ns/path-step")
    row("kernel, the same paths as lockstep lanes (bridge on)", f"{1e9 * t_k / n_np:.1f} ns/path-step")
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

    fig3 = load(_full_spec(experiments, "fig3"))
    spec = fig3 if full else _shortened(fig3, fig3.integrator.transient + 100.0)
    what = "canonical Fig. 3" if full else "Fig. 3 sweep, 100 time units measured instead of 2000"
    out(f"parallel speed-up: {what} ({spec.sweep.omega.size} omega x {spec.sweep.seeds} seeds)")
    times, speedup, (lo, hi) = sweep_speedup(spec, rounds=2 if full else ROUNDS)
    row("1 worker", f"{times[1]:.2f} s")
    row("2 workers", f"{times[2]:.2f} s", "target <= 15 s (canonical)" if full else "")
    row("speed-up 1 -> 2 workers (median of paired rounds)", f"{speedup:.2f}x",
        f"target >= 1.8 (rounds: {lo:.2f} .. {hi:.2f})")

    out(f"step bias against Fig. 3's statistical error ({fig3.sweep.seeds} seeds, t_end = {fig3.integrator.t_end:g}, "
        "shared Brownian paths; bias in units of the seed-to-seed s.e.)")
    for w, name, dt, bias, bias_se, se in step_bias(fig3):
        row(f"  omega = {w:g}, <{name.removesuffix('_mean')}>, dt = {dt:g}", f"{bias / se:+.3f} s.e.",
            f"bias {bias:+.1e} +- {bias_se:.1e}, s.e. {se:.1e}" + ("   (canonical dt)" if dt == fig3.integrator.dt else ""))

    out("the cell store (results/.cache/cells.sqlite)")
    per_cell, size = store_costs(fig3)
    cell = canonical_cell_seconds(fig3)
    row("store a canonical Fig. 3 cell (key, encode, commit in chunks)", f"{1e6 * per_cell:.0f} us/cell")
    row("compute a canonical Fig. 3 cell (one core, the seeds of 2 omegas as lanes)", f"{cell:.3f} s/cell")
    row("store overhead / compute", f"{100 * per_cell / cell:.3f} %", "target < 2 %")
    row("bytes per stored cell", f"{size:.0f} B")
    n, plumbing = overhead.rows(fig3, full)
    out(f"the pipeline's own cost per cell: a {n}-cell noisy sweep (Fig. 3's, t_end tiny), beside the code before")
    for r in plumbing:
        row(*r)
    det_compute, det_put = deterministic_cell_costs(experiments)
    row("deterministic cell: compute / store", f"{1e6 * det_compute:.0f} / {1e6 * det_put:.0f} us",
        "stored only if storing is cheaper")
    a = assembly_from_store(experiments)
    row(f"assemble {a['cells']} cells (100 omega x 20 Delta x 16 seeds) from the store", f"{a['seconds']:.2f} s",
        "target < 10 s")
    row("peak memory of that process (imports and filling the store included)", f"{a['peak_mb']:.0f} MB")
    out("splitting (AMS, issue 21): one escape estimate at omega = 0.5, Delta = 0.05 (E_b/T = 9.8), N = 1000, k = 100")
    s = splitting_costs()
    row("AMS: path-steps of the run", f"{s['steps']:.2e}")
    row("AMS replicas' dynamics (one replica at a time, in locals), best run", f"{s['ns_dynamics']:.1f} ns/path-step")
    row("lockstep ensemble, 256 lanes, continuous flow, the same run", f"{s['ns_lanes']:.1f} ns/path-step")
    book = 100 * np.array(s["bookkeeping"])
    row("cloning and bookkeeping / the path-steps' cost, median of 5 runs", f"{np.median(book):.1f} %",
        f"[{book.min():.1f} .. {book.max():.1f}]  target <= 10 % (issue 21)")
    return rows


def splitting_costs(n=1000, k=100, omega=0.5, Delta=0.05, rounds=5) -> dict:
    """One AMS escape estimate's path-steps, its time inside the dynamics and outside it (cloning, the levels,
    the estimator), beside the lanes' throughput in the same process."""
    import math

    from . import splitting as SP
    from .studies._lanes import PathCell
    from .studies._paths import lane_words
    from .studies.escape import Escape, setup

    cell = PathCell((P.phi_s, P.phi_d, P.delta, P.Omega0sq), omega, Delta, 0, 1)
    pb = setup(cell, Escape())
    gamma, k_ = P.linearised(omega)
    y0 = math.sqrt(2 * (Escape().exit_level + 0.1) * Delta ** 2 / (2 * gamma) / k_)   # just past the interface
    starts = np.zeros((n, 3))
    starts[:, 0], starts[:, 1] = omega, pb.escape.phi_CF + y0

    def one(seed):
        streams = (lambda q, rows: lane_words([(seed, (q, int(r))) for r in rows]))
        start = time.perf_counter()
        r = SP.ams(pb.escape, starts, n, k, streams, np.random.default_rng(seed))
        return time.perf_counter() - start, r

    one(0)   # compile or load
    runs = [one(1) for _ in range(rounds)]
    lanes = kernels_side_by_side(0.8, 0.05, rounds=3)["ensemble"]
    r = runs[0][1]
    return {"steps": r.steps, "ns_dynamics": min(1e9 * x.dynamics_seconds / x.steps for _, x in runs),
            "ns_lanes": min(lanes), "bookkeeping": [(wall - x.dynamics_seconds) / x.dynamics_seconds for wall, x in runs]}

