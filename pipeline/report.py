"""Result tables, generated from the stored datasets (no simulation): the numbers docs/results.md quotes.

Each table is a block between `<!-- report:NAME -->` and `<!-- /report -->` whose first line names the
dataset, its spec and its spec hash. `drumflow report` prints every block whose datasets exist;
`drumflow report --check FILE` fails when a block in FILE differs from the datasets, and the test
suite runs that check on docs/results.md for every dataset it finds.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from . import store, theory
from .analysis import (MIN_ESCAPES, avalanching_fraction, canonical_cf_duration, enough_escapes, first_noisy_Delta,
                       hysteresis_width, largest_avalanching_omega, noisy_Deltas, params_of, transition_by_criterion)
from .observables import crossing, seed_mean
from .errors import UsageError

PAPER_OMEGA_T = 0.35   # the caption of the paper's Fig. 2
CRITERIA = (25, 50, 100, 200)
REPORTS = {}           # name -> (dataset names, function(datasets) -> markdown lines)
BLOCK = re.compile(r"<!-- report:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /report -->", re.S)


def report(name, *inputs):
    def register(fn):
        REPORTS[name] = (inputs, fn)
        return fn
    return register


FULL = "full"   # results/full/: the datasets of the full specs (experiments/full/, make --full)
FOLDER = "_report_folder"   # an attribute blocks() sets on the datasets it read: how their folder is shown


def _folder(ds) -> str:
    """The folder a dataset was read from, as blocks() shows it (results, or results/full)."""
    return ds.attrs.get(FOLDER, "results")


def _source(ds) -> str:
    """The block's first line: the dataset it comes from, its spec and hash; a full run's (RESULTS/full/, as
    blocks() read it) is named so, with its spec in experiments/full/ where it has one there."""
    folder = _folder(ds)
    spec = Path(ds.attrs["spec_path"])
    shown = f"{FULL}/{spec.name}" if spec.parent.name == FULL else spec.name
    return f"*From `{folder}/{ds.attrs['spec_name']}.nc` (spec `{shown}`, hash {ds.attrs['spec_hash']}).*"


def _pm(mean, se, digits=4) -> str:
    mean, se = float(mean), float(se)
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ± {se:.{digits}f}" if math.isfinite(se) else f"{mean:.{digits}f}"


@report("omega_T", "deterministic")
def omega_T_table(data):
    ds = data["deterministic"]
    lines = ["| parameters | omega_T |", "|---|---|"]
    for params, value in _over_parameters(ds, "omega_T"):
        lines.append(f"| {params} | **{value:.10f}** |")
    return lines


def _over_parameters(ds, name):
    da = ds[name]
    fixed = ", ".join(f"{k}={float(ds[k]):.4g}" for k in ("phi_s", "phi_d", "delta", "Omega0sq")
                      if k in ds.coords and ds[k].ndim == 0)
    if da.ndim == 0:
        return [(fixed, float(da))]
    flat = da.stack(set=da.dims)
    return [(", ".join([*(f"{d}={float(flat[d][i]):.4g}" for d in da.dims), fixed]), float(flat[i]))
            for i in range(flat.size)]


@report("omega_T_delta", "omega_T_delta")
def omega_T_delta_table(data):
    ds = data["omega_T_delta"]
    needed = crossing(ds.delta.values, ds.omega_T.values, PAPER_OMEGA_T, log_x=True)
    lines = [f"omega_T = {PAPER_OMEGA_T} (the paper's) needs delta ≈ **{needed:.4f}**"
             if needed is not None else f"no delta in the sweep gives omega_T = {PAPER_OMEGA_T}", "",
             "| delta | " + " | ".join(f"{d:g}" for d in ds.delta.values) + " |",
             "|---|" + "---|" * ds.sizes["delta"],
             "| omega_T | " + " | ".join(f"{w:.4f}" for w in ds.omega_T.values) + " |"]
    return lines


@report("omega_T_scheme", "omega_T_scheme")
def omega_T_scheme_table(data):
    ds = data["omega_T_scheme"]
    lines = ["| dt | " + " | ".join(str(s) for s in ds.scheme.values) + " |", "|---|" + "---|" * ds.sizes["scheme"]]
    for dt in ds.dt.values:
        lines.append(f"| {dt:g} | " + " | ".join(f"{float(ds.omega_T.sel(scheme=s, dt=dt)):.4f}" for s in ds.scheme.values)
                     + " |")
    lines.append("")
    for s in ds.scheme.values:
        at = crossing(ds.dt.values, ds.omega_T.sel(scheme=s).values, PAPER_OMEGA_T, log_x=True)
        lines.append(f"- {s}: " + (f"omega_T = {PAPER_OMEGA_T} at dt ≈ **{at:.3f}**" if at is not None
                                   else f"omega_T = {PAPER_OMEGA_T} at no step of the ladder"))
    return lines


@report("readings", "deterministic", "reading_Omega0sq", "reading_degrees", "reading_delta", "omega_T_scheme",
        "omega_T_delta")
def readings_table(data):
    """One row per reading of the paper tested for its omega_T = 0.35, each from its dataset."""
    det, om, deg, dl = (data[k] for k in ("deterministic", "reading_Omega0sq", "reading_degrees", "reading_delta"))
    euler = crossing(data["omega_T_scheme"].dt.values, data["omega_T_scheme"].omega_T.sel(scheme="euler").values,
                     PAPER_OMEGA_T, log_x=True)
    needed = crossing(data["omega_T_delta"].delta.values, data["omega_T_delta"].omega_T.values, PAPER_OMEGA_T,
                      log_x=True)
    rows = [
        ("as printed: phi_s = 0.87, phi_d = 0.77, delta = 0.1, Omega0sq = 1/cos(phi_d), RK4", "deterministic",
         f"{float(det.omega_T):.4f}"),
        ("Omega0sq = 1.4, as the paper rounds it", "reading_Omega0sq", f"{float(om.omega_T.sel(Omega0sq=1.4)):.4f}"),
        ("phi_s, phi_d exactly 50° and 44°", "reading_degrees", f"{float(deg.omega_T):.4f}"),
        ("the quoted 0.1 as delta Omega0sq (the coefficient of v^2 in Eq. 4)", "reading_delta",
         f"{float(dl.omega_T):.4f}"),
        ("the paper's criterion: phi_max, phi_min of the avalanche cease to exist", "deterministic",
         f"{float(det.omega_T):.4f} (the same: an avalanche's extremes exist as long as avalanches stop)"),
        ("explicit Euler at a coarse step", "omega_T_scheme",
         f"0.35 at dt ≈ {euler:.3f}" if euler is not None else "never 0.35 on the ladder"),
        ("delta as a free parameter", "omega_T_delta", f"0.35 at delta ≈ {needed:.4f}" if needed is not None else "—"),
    ]
    return ["| reading | dataset | omega_T |", "|---|---|---|"] + [f"| {r} | `{d}` | {v} |" for r, d, v in rows]


@report("euler_mapping", "omega_T_scheme", "omega_T_delta")
def euler_mapping_table(data):
    """Explicit Euler's omega_T against the exact omega_T at the delta whose damping matches Euler's."""
    ds, exact = data["omega_T_scheme"], data["omega_T_delta"]
    p = params_of(ds)
    lines = ["Explicit Euler's omega_T at each step, and the exact (RK4) omega_T(delta) of `omega_T_delta` at "
             "delta_eff = delta (1 - k dt / gamma), solved for omega = omega_T(delta_eff(omega)) "
             "(`theory.euler_omega_T`; — : the root leaves the delta table).", "",
             "| dt | explicit Euler omega_T | exact flow at delta_eff | mapped / Euler - 1 | delta_eff there |",
             "|---|---|---|---|---|"]
    for dt in ds.dt.values:
        euler = float(ds.omega_T.sel(scheme="euler", dt=dt))
        mapped = theory.euler_omega_T(p, float(dt), exact.delta.values, exact.omega_T.values)
        ok = math.isfinite(mapped)
        lines.append(f"| {dt:g} | {euler:.4f} | {f'{mapped:.4f}' if ok else '—'} | "
                     f"{f'{100 * (mapped / euler - 1):+.1f} %' if ok else '—'} | "
                     f"{f'{theory.euler_delta_eff(p, mapped, float(dt)):.4f}' if ok else '—'} |")
    return lines


NARROW = 0.05        # "a very narrow vicinity": the f_CF band 0.1 -> 0.9 at most this wide
SLIGHTLY = 0.05      # "slightly larger than omega_T": the N = 200 transition above omega_T by at most this
PAPER_TOLERANCE = 0.01   # "omega_T ~ 0.35" within this


@report("noisy_readings", "readings")
def noisy_readings_table(data):
    """Per reading (delta, scheme at its step, noise convention): omega_T, the transitions, the intermittent
    band and the width, and whether it gives the paper's two statements."""
    ds = data["readings"]
    ds = ds.isel(Delta=0) if "Delta" in ds.dims else ds
    N = sorted(int(n) for n in ds.criterion.values)
    step = float(np.min(np.diff(ds.omega.values)))
    lines = [f"Delta = {float(ds.Delta):g}, {ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} per omega "
             f"(grid step {step:g} at small omega); f_CF at cf_duration {ds.attrs['cf_duration']:g}. Transition N: "
             f"the largest omega where half the seeds hold N successive avalanches. Band: where f_CF crosses "
             f"0.1 and 0.9. Width: <phi_max> - <phi_min> at omega = {ds.attrs['width_omega']:g} (Schmitt band "
             f"0.01; where the oscillation is inside the band, sqrt(2 pi) sigma_phi, marked R). "
             f"(A): |omega_T - {PAPER_OMEGA_T}| <= {PAPER_TOLERANCE}; (B): omega_T < transition N = {N[-1]} <= "
             f"omega_T + {SLIGHTLY} and the band at most {NARROW} wide.", "",
             "| delta | scheme, dt | noise | Delta_eff | omega_T | " + " | ".join(f"N = {n}" for n in N)
             + " | f_CF = 1/2 | band | width | (A) | (B) |",
             "|---|---|---|---|---|" + "---|" * len(N) + "---|---|---|---|---|"]
    deltas = ds.delta.values if "delta" in ds.dims else [float(ds.delta)]
    for delta in deltas:
        for scheme in ds.scheme.values:
            for noise in ds.noise.values:
                c = ds.sel(scheme=scheme, noise=noise, **({"delta": delta} if "delta" in ds.dims else {}))
                omega_T = float(c.omega_T)
                trans = [float(c.transition.sel(criterion=n)) for n in N]
                lo, half, hi = (float(c.f_CF_crossing.sel(f_CF_level=x)) for x in (0.1, 0.5, 0.9))
                width = _pm(c.width, c.width_se, 4) if math.isfinite(float(c.width)) else \
                    f"{float(c.width_rayleigh):.4f} ± {float(c.width_rayleigh_se):.1e} R" \
                    if math.isfinite(float(c.width_rayleigh)) else "— (paths stop)"
                a = abs(omega_T - PAPER_OMEGA_T) <= PAPER_TOLERANCE
                b = omega_T < trans[-1] <= omega_T + SLIGHTLY and hi - lo <= NARROW
                lines.append(f"| {delta:g} | {scheme}, {float(c.dt):g} | {noise} | {float(c.Delta_effective):.4g} | "
                             f"{omega_T:.3f} | " + " | ".join(_omega_or_none(t) for t in trans)
                             + f" | {_omega_or_none(half, 3)} | {_omega_or_none(lo, 3)}–{_omega_or_none(hi, 3)} | "
                             f"{width} | {'yes' if a else 'no'} | {'yes' if b else 'no'} |")
    return lines


def _omega_or_none(x, digits=2) -> str:
    return f"{x:.{digits}f}" if math.isfinite(x) else "—"


@report("ramp_continuous", "ramp_continuous")
def ramp_continuous_table(data):
    ds = data["ramp_continuous"]
    lines = ["| epsilon | switching point | omega_T - switch | / epsilon | stops |", "|---|---|---|---|---|"]
    for e in ds.epsilon.values:
        c = ds.sel(epsilon=e)
        lines.append(f"| {e:g} | {float(c.switch_omega):.6f} | {float(c.gap):.3e} | {float(c.gap) / e:.1f} | "
                     f"{int(c.avalanches)} |")
    power = ds.gap.attrs.get("fitted_power")
    return lines + ["", f"omega_T = {float(ds.omega_T):.10f}; fitted power of epsilon: **{power:.2f}**"
                    if power is not None else "no power fitted"]


@report("phi_CF_shape", "deterministic", "fig3")
def phi_CF_shape_table(data):
    """The slope of phi_CF (Eq. 6) and of the noisy <phi> over omega: the paper's "close to linearly first,
    then much more weakly" (section 3) against the model's own curve."""
    det, noisy = data["deterministic"], data["fig3"]
    D = first_noisy_Delta(noisy)
    mean, se = seed_mean(noisy.phi_mean.sel(Delta=D))
    lines = [_source(noisy), "",
             f"Slope over each interval, rad per unit omega: phi_CF from Eq. (6), and <phi> at Delta = {D:g} "
             f"(mean over {noisy.sizes['seed']} seeds, ± the s.e. of the difference).", "",
             "| omega | d phi_CF / d omega | d <phi> / d omega |", "|---|---|---|"]
    for a, b in ((0.1, 0.2), (0.3, 0.4), (0.5, 0.6), (0.7, 0.8), (0.9, 1.0)):
        slope = (float(det.phi_CF.sel(omega=b)) - float(det.phi_CF.sel(omega=a))) / (b - a)
        noisy_slope = (float(mean.sel(omega=b)) - float(mean.sel(omega=a))) / (b - a)
        noisy_se = math.hypot(float(se.sel(omega=a)), float(se.sel(omega=b))) / (b - a)
        lines.append(f"| {a:.1f}–{b:.1f} | {slope:.4f} | {_pm(noisy_slope, noisy_se)} |")
    return lines


@report("criterion", "fig3")
def criterion_table(data):
    ds = data["fig3"]
    D = first_noisy_Delta(ds)
    cell = ds.sel(Delta=D)
    values = [float(transition_by_criterion(cell, N)) for N in CRITERIA]
    return [f"Delta = {D:g}, {ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} time units; a flowing phase "
            f"longer than cf_duration = {ds.attrs['cf_duration']:g} breaks a streak.", "",
            "| N (successive avalanches) | " + " | ".join(str(N) for N in CRITERIA) + " |",
            "|---|" + "---|" * len(CRITERIA),
            "| transition omega | " + " | ".join(f"{v:.2f}" for v in values) + " |"]


@report("fig3", "fig3")
def fig3_table(data):
    ds = data["fig3"]
    D = first_noisy_Delta(ds)
    cell = ds.sel(Delta=D)
    mx, mx_se = seed_mean(cell.phi_max_mean)
    mn, mn_se = seed_mean(cell.phi_min_mean)
    spread, spread_se = seed_mean(cell.phi_max_mean - cell.phi_min_mean)
    i_max, i_min = int(np.nanargmax(mx.values)), int(np.nanargmin(mn.values))
    lines = [f"Delta = {D:g}, mean ± s.e. over {ds.sizes['seed']} seeds.", "",
             "| quantity | omega | value [rad] |", "|---|---|---|",
             f"| largest <phi_max> | {float(ds.omega[i_max]):.2f} | {_pm(mx[i_max], mx_se[i_max])} |",
             f"| smallest <phi_min> | {float(ds.omega[i_min]):.2f} | {_pm(mn[i_min], mn_se[i_min])} |"]
    for w in (0.6, 1.0):
        if np.isclose(ds.omega, w).any():
            k = int(np.argmin(abs(ds.omega.values - w)))
            lines.append(f"| <phi_max - phi_min> | {w:.2f} | {_pm(spread[k], spread_se[k])} |")
    lines.append(f"| median s.e. of <phi_max> | all | {float(np.nanmedian(mx_se)):.1e} |")
    lines.append(f"| median s.e. of <phi> | all | {float(np.nanmedian(seed_mean(cell.phi_mean)[1])):.1e} |")
    return lines


@report("hysteresis", "ramp")
def hysteresis_table(data):
    ramp = data["ramp"]
    width, width_se, sw = hysteresis_width(ramp)
    # The loop area of the stop rate: the switch point is set by the rare-escape tail, the area by the whole
    # intermittent band where a loop would sit (issue 20).
    rate = ramp.n_avalanches / float(ramp.time_per_step)
    step = float(ramp.attrs["omega_step"])
    area = ((rate.sel(direction="up") - rate.sel(direction="down")).sum("omega") * step)
    total = rate.sel(direction="up").sum("omega") * step
    lines = [f"{ramp.sizes['omega']} steps of {ramp.attrs['omega_step']:.4g}, {float(ramp.time_per_step):g} time "
             f"units each, {ramp.sizes['seed']} seeds; switch point: the largest omega of a step with a stop; loop "
             f"area: the integral over omega of the stop rate up minus down, mean ± s.e. over seeds, and over the "
             f"integral of the up ramp's stop rate.", "",
             "| Delta | up switch | down switch | width up - down | loop area of the stop rate | of its integral |",
             "|---|---|---|---|---|---|"]
    for D in ramp.Delta.values:
        up, up_se = seed_mean(sw.sel(direction="up", Delta=D))
        down, down_se = seed_mean(sw.sel(direction="down", Delta=D))
        w, w_se = width.sel(Delta=D), width_se.sel(Delta=D)
        down_text = _pm(down, down_se, 3) if math.isfinite(float(down)) else "never (stays in continuous flow)"
        width_text = _pm(w, w_se, 3) if math.isfinite(float(w)) else \
            f"> {float(up) - float(ramp.omega.min()):.3f}"
        a, a_se = seed_mean(area.sel(Delta=D))
        mean_total = float(total.sel(Delta=D).mean("seed"))
        share = f"{100 * float(a) / mean_total:+.2f} ± {100 * float(a_se) / mean_total:.2f} %" if mean_total > 0 else "—"
        lines.append(f"| {D:g} | {_pm(up, up_se, 3)} | {down_text} | {width_text} | {_pm(a, a_se, 5)} | {share} |")
    return lines


@report("hysteresis_map", "hysteresis", "phase", "omega_T_scheme")
def hysteresis_map_table(data):
    """The loop areas of continuous noisy ramps against the master equation, and the noiseless switch's gap."""
    from .analysis import CROSSOVER_FRACTION, crossover_epsilon, loop_area, ramp_prediction, renewal_ramp

    hy, phase, schemes = data["hysteresis"], data["phase"], data["omega_T_scheme"]
    pred, renewal = ramp_prediction(hy, phase), renewal_ramp(hy, phase)
    area, area_se = loop_area(hy, "f_CF")
    rate, rate_se = loop_area(hy, "stop_rate")
    eps = np.sort(hy.epsilon.values)
    lo, hi = float(hy.attrs["omega_low"]), float(hy.attrs["omega_high"])
    lines = [f"Ramps from omega {lo:g} to {hi:g} and back, {hy.sizes['window']} windows, {hy.sizes['seed']} seeds, "
             f"cf_duration {hy.attrs['cf_duration']:g}. Loop areas A = sum over windows of (up - down) times the "
             "window's width, mean ± s.e. over seeds; predicted: the two-state master equation with the phase "
             f"study's rates (`{_folder(phase)}/phase.nc`, its {phase.sizes['seed']} seeds), ± propagated from "
             "their errors; z = (measured - predicted) / combined error. Renewal: the renewal picture run along the "
             "ramp (256 realisations, `analysis.renewal_ramp`), ± its Monte Carlo error. A / A(0): over the noiseless loop at the same rate.",
             "", "| Delta | epsilon | A of f_CF | master equation | z | renewal picture | z | A / A(0) | A of the stop rate |",
             "|---|---|---|---|---|---|---|---|---|"]
    for D in hy.Delta.values:
        for e in eps:
            a, a_se = float(area.sel(Delta=D, epsilon=e)), float(area_se.sel(Delta=D, epsilon=e))
            predicted, z, by_renewal, z_renewal = "—", "—", "—", "—"
            if pred is not None and np.isclose(pred.Delta.values, D).any() and D > 0:
                q = pred.sel(Delta=D, epsilon=e, method="nearest")
                b, b_se = float(q.loop_area_f_CF_predicted), float(q.loop_area_f_CF_predicted_se)
                predicted, z = _pm(b, b_se, 4), f"{(a - b) / math.hypot(a_se, b_se):+.1f}"
                r = renewal.sel(Delta=D, epsilon=e, method="nearest")
                c, c_se = float(r.loop_area_f_CF_renewal), float(r.loop_area_f_CF_renewal_se)
                by_renewal, z_renewal = _pm(c, c_se, 4), f"{(a - c) / math.hypot(a_se, c_se):+.1f}"
            share = a / float(area.sel(Delta=0.0, epsilon=e)) if 0.0 in hy.Delta.values else math.nan
            lines.append(f"| {D:g} | {e:g} | {_pm(a, a_se, 4)} | {predicted} | {z} | {by_renewal} | {z_renewal} | "
                         f"{share:.2f} | "
                         f"{_pm(rate.sel(Delta=D, epsilon=e), rate_se.sel(Delta=D, epsilon=e), 5)} |")
    if 0.0 in hy.Delta.values:
        cross = crossover_epsilon(area)
        lines += ["", f"Crossover epsilon* (A / A(0) = {CROSSOVER_FRACTION:g}, interpolated in ln epsilon): " + ", ".join(
            f"Delta {D:g}: " + (f"{float(v):.2g}" if math.isfinite(float(v)) else
                                ("below " if bool((area.sel(Delta=D) / area.sel(Delta=0.0) >= CROSSOVER_FRACTION).all())
                                 else "above ") + "the rates here")
            for D, v in zip(cross.Delta.values, cross.values)) + "."]
        dt = float(hy.attrs["integrator_dt"])
        omega_T = float(schemes.omega_T.sel(scheme="semi_implicit_euler").sel(dt=dt, method="nearest"))
        up = hy.switch_omega.sel(direction="up", Delta=0.0).isel(seed=0)
        lines += ["", f"Delta = 0: the up ramp's last stop against the scheme's own omega_T = {omega_T:.6f} "
                      f"(semi-implicit Euler at dt = {dt:g}, `{_folder(schemes)}/omega_T_scheme.nc`):", "",
                  "| epsilon | switch | omega_T - switch | / epsilon |", "|---|---|---|---|"]
        for e in eps:
            w = float(up.sel(epsilon=e))
            lines.append(f"| {e:g} | {w:.6f} | {omega_T - w:.3e} | {(omega_T - w) / e:.1f} |")
    return lines


@report("ramp_rate", "ramp_rate")
def ramp_rate_table(data):
    rr = data["ramp_rate"]
    from .analysis import switch_point

    up = switch_point(rr.isel(Delta=0, seed=0).sel(direction="up"))
    return [f"Delta = {float(rr.Delta[0]):g}, steps of {rr.attrs['omega_step']:.4g}.", "",
            "| time per step | " + " | ".join(f"{t:g}" for t in rr.time_per_step.values) + " |",
            "|---|" + "---|" * rr.sizes["time_per_step"],
            "| up switch point | " + " | ".join(f"{float(u):.3f}" for u in up.values) + " |"]


@report("phi_shift", "phi_shift")
def phi_shift_table(data):
    ds = data["phi_shift"]
    Deltas = noisy_Deltas(ds)
    lines = [f"{ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} time units; measured <phi> - phi_CF "
             "(phi_mean_cv) over the prediction Delta^2 / (4 omega k), mean ± s.e. over the seeds that never "
             "stopped (how many in brackets); the control variate's gain in standard error over the plain "
             "time average (both over the same seeds).", "",
             "| omega | " + " | ".join(f"Delta = {D:g}: measured / predicted | gain" for D in Deltas) + " |",
             "|---|" + "---|---|" * len(Deltas)]
    for w in ds.omega.values:
        row = [f"{w:.2f}"]
        for D in Deltas:
            cell = ds.sel(omega=w, Delta=D)
            kept = cell.phi_mean_cv.notnull()
            if int(kept.sum()) < 2:
                row += [f"— ({int(kept.sum())})", "—"]
                continue
            mean, se = seed_mean(cell.phi_mean_cv - cell.phi_CF)
            _, se_plain = seed_mean((cell.phi_mean - cell.phi_CF).where(kept))
            predicted = float(cell.phi_shift_theory)
            row += [f"{_pm(mean / predicted, se / predicted, 3)} ({int(kept.sum())})", f"{float(se_plain / se):.0f}x"]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _shift_ratio(cell):
    """(measured / predicted shift, its standard error, seeds kept) of one (omega, Delta) of a noisy dataset."""
    kept = int(cell.phi_mean_cv.notnull().sum())
    if kept < 2:
        return math.nan, math.nan, kept
    mean, se = seed_mean(cell.phi_mean_cv - cell.phi_CF)
    predicted = float(cell.phi_shift_theory)
    return float(mean) / predicted, float(se) / predicted, kept


MIN_KEPT = 0.9   # a shift is fitted only where this fraction of the seeds never stopped: the kept paths are
#                 then a negligibly conditioned sample (issue 20: conditioning is small at a survival of 0.8)


def _weighted_fit(x, y, se, intercept=False):
    """Weighted least squares of y on x (through the origin unless `intercept`): (coefficients, their standard
    errors, chi^2)."""
    return _weighted_lstsq(np.column_stack([np.ones_like(x), x] if intercept else [x]), y, se)


def _arrhenius(Delta, rate, rate_se):
    """ln rate against 1/Delta^2 by weighted least squares, twice: with a constant prefactor,
    ((a, slope), (a_se, slope_se), chi2) of ln rate = a + slope / Delta^2, and with a prefactor Delta^b,
    (coef, coef_se, chi2) of ln rate = coef[0] + coef[1] ln Delta + coef[2] / Delta^2."""
    x, y, y_se = 1.0 / Delta ** 2, np.log(rate), rate_se / rate
    return (_weighted_fit(x, y, y_se, intercept=True),
            _weighted_lstsq(np.column_stack([np.ones_like(x), np.log(Delta), x]), y, y_se))


def _weighted_lstsq(design, y, se):
    """Weighted least squares of y on the columns of `design`: (coefficients, their standard errors, chi^2)."""
    weight = 1 / se ** 2
    cov = np.linalg.inv(design.T @ (design * weight[:, None]))
    coef = cov @ (design.T @ (weight * y))
    return coef, np.sqrt(np.diag(cov)), float(np.sum(weight * (y - design @ coef) ** 2))


@report("shift_order", "shift_order")
def shift_order_table(data):
    """The next-order term of the shift, measured: r - 1 = c Delta^2 per omega (weighted least squares), and
    with a Delta-independent part a."""
    ds = data["shift_order"]
    Deltas = noisy_Deltas(ds)
    lines = [f"{ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} time units per cell; r = measured / "
             "predicted shift (phi_mean_cv over Delta^2 / (4 omega k)), mean ± s.e. over the seeds that never "
             f"stopped (how many in brackets). Fitted where at least {MIN_KEPT:.0%} of the seeds never stopped: "
             "r - 1 = c Delta^2 (the O(Delta^4) term of the shift) and its chi^2, what it implies at Delta = "
             "0.05, and r - 1 = a + c Delta^2 where three or more Deltas are fitted.", "",
             "| omega | " + " | ".join(f"r at Delta = {D:g}" for D in Deltas)
             + " | c | chi^2 / dof | c Delta^2 at 0.05 | a, with c free |",
             "|---|" + "---|" * len(Deltas) + "---|---|---|---|"]
    for w in ds.omega.values:
        cells = [_shift_ratio(ds.sel(omega=w, Delta=D)) for D in Deltas]
        usable = [(D, r, se) for D, (r, se, kept) in zip(Deltas, cells)
                  if math.isfinite(r) and kept >= MIN_KEPT * ds.sizes["seed"]]
        row = [f"{w:.2f}"] + [f"{_pm(r, se, 4)} ({kept})" if math.isfinite(r) else f"— ({kept})" for r, se, kept in cells]
        if usable:
            D, r, se = (np.array(v) for v in zip(*usable))
            (c,), (c_se,), chi2 = _weighted_fit(D ** 2, r - 1, se)
            row += [_pm(c, c_se, 2), f"{chi2:.1f} / {len(D) - 1}" if len(D) > 1 else "—",
                    f"{100 * c * 0.0025:+.2f} ± {100 * c_se * 0.0025:.2f} %"]
            if len(D) >= 3:
                (a, _), (a_se, _), _ = _weighted_fit(D ** 2, r - 1, se, intercept=True)
                row.append(f"{100 * a:+.2f} ± {100 * a_se:.2f} %")
            else:
                row.append("—")
        else:
            row += ["—"] * 4
        lines.append("| " + " | ".join(row) + " |")
    return lines


@report("width", "phi_shift")
def width_table(data):
    ds = data["phi_shift"]
    Deltas = noisy_Deltas(ds)
    lines = [f"<phi_max> - <phi_min>, mean ± s.e. over {ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} "
             "time units, over the prediction Delta sqrt(pi / (gamma k)) (`theory.extremes_width`); Q = sqrt(k) / gamma; "
             "a Delta's entry where all its paths flow continuously.", "",
             "| omega | Q | " + " | ".join(f"Delta = {D:g}: width | / predicted" for D in Deltas) + " |",
             "|---|---|" + "---|---|" * len(Deltas)]
    for w in ds.omega.values:
        cells = [ds.sel(omega=w, Delta=D) for D in Deltas]
        flowing = [int(c.n_avalanches.sum()) == 0 for c in cells]
        if not any(flowing):
            continue
        gamma, k = float(cells[0].gamma), float(cells[0].k)
        row = [f"{w:.2f}", f"{math.sqrt(k) / gamma:.1f}"]
        for c, flows in zip(cells, flowing):
            if not flows:
                row += ["— (paths stop)", "—"]
                continue
            mean, se = seed_mean(c.phi_max_mean - c.phi_min_mean)
            predicted = float(c.width_theory)
            row += [_pm(mean, se), _pm(mean / predicted, se / predicted, 3)]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _width_ratio(cell, flows=True):
    """(width / its leading order, standard error) over the seeds of one (omega, Delta) cell."""
    if not flows:
        return math.nan, math.nan
    mean, se = seed_mean(cell.phi_max_mean - cell.phi_min_mean)
    predicted = float(cell.width_theory)
    return float(mean) / predicted, float(se) / predicted


@report("width_band", "linear_width", "phi_shift")
def width_band_table(data):
    """The width over its leading order at two Deltas, linearised flow beside the full model: the fall from the
    smaller Delta to the larger, 1 - r(large) / r(small), with its error."""
    lin, full = data["linear_width"], data["phi_shift"]
    small, large = min(noisy_Deltas(lin)), max(noisy_Deltas(lin))
    lines = [f"<phi_max> - <phi_min> over Delta sqrt(pi / (gamma k)), mean ± s.e. over the seeds, at Delta = "
             f"{small:g} and {large:g}: the linearised flow (`linear_width`, {lin.sizes['seed']} seeds of "
             f"{lin.attrs['measured_time']:g}, trigger band {lin.attrs['extrema_band']:g}) beside the full model "
             f"(`phi_shift`, where all its paths flow continuously), and the fall 1 - r({large:g}) / r({small:g}). "
             "band / sigma_y is the trigger's band over the stationary deviation of y at each Delta.", "",
             f"| omega | band / sigma_y | linear: r({small:g}) | r({large:g}) | fall | full model: r({small:g}) | "
             f"r({large:g}) | fall |", "|---|---|---|---|---|---|---|---|"]
    falls = {"linear": [], "full": []}
    for w in lin.omega.values:
        a, b = lin.sel(omega=w, Delta=small), lin.sel(omega=w, Delta=large)
        band = f"{lin.attrs['extrema_band'] / float(a.sigma_theory):.2f} / {lin.attrs['extrema_band'] / float(b.sigma_theory):.2f}"
        row = [f"{w:.2f}", band]
        for name, ds in (("linear", lin), ("full", full)):
            if not np.any(np.isclose(ds.omega.values, w)):
                row += ["—"] * 3
                continue
            cells = [ds.sel(omega=w, Delta=D, method="nearest") for D in (small, large)]
            flows = [("n_avalanches" not in c) or int(c.n_avalanches.sum()) == 0 for c in cells]
            (r1, s1), (r2, s2) = (_width_ratio(c, f) for c, f in zip(cells, flows))
            fall = 1 - r2 / r1
            fall_se = (r2 / r1) * math.hypot(s1 / r1, s2 / r2) if math.isfinite(fall) else math.nan
            if math.isfinite(fall):
                falls[name].append((fall, fall_se))
            row += [_pm(r1, s1, 3), _pm(r2, s2, 3),
                    f"{100 * fall:+.1f} ± {100 * fall_se:.1f} %" if math.isfinite(fall) else "—"]
        lines.append("| " + " | ".join(row) + " |")
    summary = []
    for name, values in falls.items():
        if values:
            f, se = np.array(values).T
            weight = 1 / se ** 2
            summary.append(f"{name}: {100 * np.sum(weight * f) / np.sum(weight):+.2f} ± {100 / math.sqrt(np.sum(weight)):.2f} % "
                           f"over {len(f)} omegas")
    lines += ["", "The fall, weighted mean over the omegas where both Deltas flow: " + "; ".join(summary) + "."]
    return lines


@report("extremes_offset", "extremes_offset")
def extremes_offset_table(data):
    ds = data["extremes_offset"]
    p = params_of(ds)
    lines = [f"Stick-slip, {ds.sizes['seed']} seeds of {ds.attrs['measured_time']:g} time units: (<phi_min>(Delta) - "
             "<phi_min>(0)) / Delta^2 and the same for <phi_max> (the Delta = 0 run of the same step, so the "
             "step's own bias cancels), mean ± s.e.; the prediction c Delta^2 of `theory.avalanche_extremes_offset`; "
             "extremes recorded per avalanche.", "",
             "| omega | Delta | <phi_min> offset / Delta^2 | predicted | <phi_max> offset / Delta^2 | predicted "
             "| maxima per avalanche |", "|---|---|---|---|---|---|---|"]
    for w in ds.omega.values:
        base = ds.sel(omega=w, Delta=0.0)
        c_max, c_min = theory.avalanche_extremes_offset(p, float(w))
        for D in noisy_Deltas(ds):
            c = ds.sel(omega=w, Delta=D)
            lo, lo_se = seed_mean((c.phi_min_mean - float(base.phi_min_mean.mean())) / D**2)
            hi, hi_se = seed_mean((c.phi_max_mean - float(base.phi_max_mean.mean())) / D**2)
            per = float((c.n_phi_max / c.n_avalanches).mean())
            lines.append(f"| {w:g} | {D:g} | {_pm(lo, lo_se, 2)} | {c_min:+.2f} | {_pm(hi, hi_se, 2)} | {c_max:+.2f} "
                         f"| {per:.3f} |")
    return lines


def _span(values, digits=2) -> str:
    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    return f"{values.min():.{digits}f}–{values.max():.{digits}f}" if values.size else "—"


@report("escape", "phase")
def escape_table(data):
    ds = data["phase"]
    p = params_of(ds)
    tau = canonical_cf_duration(ds)
    lines = [f"Escapes from continuous flow (flowing phases longer than {tau:g}), seeds pooled ({ds.sizes['seed']} "
             f"of {ds.attrs['measured_time']:g}); at each Delta the omegas with at least {MIN_ESCAPES} escapes and a "
             "barrier E_b/T > 1. delta_e: energy lost per cycle on the barrier orbit over T (small: energy "
             "diffusion holds). Ratios measured / predicted, smallest to largest over those omegas; the last "
             "column compares the hazard with cf_duration 100 and 30 (1 for a memoryless escape).", "",
             "| Delta | omega | E_b/T | delta_e | / Kramers | / energy diffusion | / Mel'nikov-Meshkov "
             "| hazard(100) / hazard(30) |", "|---|---|---|---|---|---|---|---|"]
    for D in ds.Delta.values:
        cell = ds.sel(Delta=D)
        ok = enough_escapes(cell.n_escapes.sel(cf_duration=tau)) & (cell.escape_barrier > 1)
        if int(ok.sum()) == 0:
            lines.append(f"| {D:g} | — | — | — | — | — | — | — |")
            continue
        rate = cell.cf_hazard_rate_pooled.sel(cf_duration=tau).where(ok)
        w = cell.omega.where(ok)
        loss = [theory.energy_loss(p, float(x), float(D)) for x in w.values if math.isfinite(float(x))]
        ratio = ""
        if {30.0, 100.0} <= set(ds.cf_duration.values.tolist()):
            both = enough_escapes(cell.n_escapes).all("cf_duration") & ok
            h = cell.cf_hazard_rate_pooled.where(both)
            ratio = _span(h.sel(cf_duration=100.0) / h.sel(cf_duration=30.0))
        lines.append(f"| {D:g} | {_span(w)} | {_span(cell.escape_barrier.where(ok), 1)} | {_span(loss, 1)} | "
                     f"{_span(rate / cell.rate_kramers)} | {_span(rate / cell.rate_energy_diffusion)} | "
                     f"{_span(rate / cell.rate_melnikov_meshkov)} | {ratio or '—'} |")
    return lines


@report("splitting", "escape", "phase", "escape_nonlinear")
def splitting_table(data):
    """Escape rates and capture probabilities by AMS, against brute force, at large barriers, and for a second score."""
    ams, phase, other = data["escape"], data["phase"], data["escape_nonlinear"]
    D = float(ams.Delta.values[0])
    ams = ams.isel(seed=0).sel(Delta=D)
    tau = canonical_cf_duration(phase)
    brute = phase.sel(Delta=D, cf_duration=tau, method="nearest")
    pooled = brute.sum("seed")
    lines = [f"Delta = {D:g}. AMS: {ams.attrs['integrator']}; mean ± s.e. over the runs. Brute force: the phase "
             f"study's escapes from phases longer than {tau:g} ({phase.sizes['seed']} seeds of "
             f"{phase.attrs['measured_time']:g}), Poisson errors, and its 1 - p_short, binomial errors. z: "
             "(AMS - brute force) / combined error.", "",
             "| omega | E_b/T | escape rate, AMS | brute force (escapes) | z | capture, AMS | 1 - p_short | z |",
             "|---|---|---|---|---|---|---|---|"]
    zs = []
    for w in ams.omega.values:
        if not np.any(np.isclose(phase.omega.values, w)):
            continue
        a, b, n = ams.sel(omega=w), brute.sel(omega=w), pooled.sel(omega=w)
        escapes = float(n.n_escapes)
        if escapes < MIN_ESCAPES:
            continue
        h, h_se = float(b.cf_hazard_rate_pooled), float(b.cf_hazard_rate_pooled) / math.sqrt(escapes)
        z = (float(a.escape_rate) - h) / math.hypot(h_se, float(a.escape_rate_se))
        q = 1 - float(n.n_short) / float(n.n_decided)
        q_se = math.sqrt(q * (1 - q) / float(n.n_decided))
        zc = (float(a.capture_probability) - q) / math.hypot(q_se, float(a.capture_probability_se))
        zs += [z, zc]
        lines.append(f"| {w:.2f} | {float(a.escape_barrier):.1f} | {float(a.escape_rate):.3e} ± "
                     f"{float(a.escape_rate_se):.1e} | {h:.3e} ± {h_se:.1e} ({int(escapes)}) | {z:+.2f} | "
                     f"{float(a.capture_probability):.4f} ± {float(a.capture_probability_se):.4f} | {q:.4f} ± "
                     f"{q_se:.4f} | {zc:+.2f} |")
    if zs:
        lines += ["", f"Over these {len(zs)} comparisons: mean z {np.mean(zs):+.2f}, RMS z {math.sqrt(np.mean(np.square(zs))):.2f} "
                      "(about 1 if the AMS standard errors are honest and the estimates unbiased)."]
    lines += ["", "Beyond brute force: relative error, the rate over Mel'nikov-Meshkov and over energy diffusion (± "
                  "from the rate's error), and the cost in path-steps against brute force's for the same relative "
                  "error (its escapes alone).", "",
              "| omega | E_b/T | escape rate | rel. error | / MM | / energy diffusion | AMS steps | brute-force steps "
              "| ratio |", "|---|---|---|---|---|---|---|---|---|"]
    for w in ams.omega.values:
        a = ams.sel(omega=w)
        h, se = float(a.escape_rate), float(a.escape_rate_se)
        mm, ed = float(a.rate_melnikov_meshkov), float(a.rate_energy_diffusion)
        cost = float(a.escape_steps)
        lines.append(f"| {w:.2f} | {float(a.escape_barrier):.1f} | {h:.3e} | {100 * se / h:.1f} % | {h / mm:.2f} ± "
                     f"{se / mm:.2f} | {h / ed:.2f} ± {se / ed:.2f} | {cost:.2e} | {float(a.brute_force_steps):.1e} | "
                     f"{cost / float(a.brute_force_steps):.1e} |")
    lines += ["", f"A second score ({other.attrs['integrator'].split('score ')[-1].rstrip(')')}), the same cells' rates:", "",
              "| omega | E_b/T | energy | second score | z |", "|---|---|---|---|---|"]
    other = other.isel(seed=0).sel(Delta=D)
    for w in other.omega.values:
        if not np.any(np.isclose(ams.omega.values, w)):
            continue
        a, b = ams.sel(omega=w), other.sel(omega=w)
        z = (float(b.escape_rate) - float(a.escape_rate)) / math.hypot(float(a.escape_rate_se), float(b.escape_rate_se))
        lines.append(f"| {w:.2f} | {float(a.escape_barrier):.1f} | {float(a.escape_rate):.3e} ± {float(a.escape_rate_se):.1e} "
                     f"| {float(b.escape_rate):.3e} ± {float(b.escape_rate_se):.1e} | {z:+.2f} |")
    return lines


@report("escape_action", "escape_delta", "escape")
def escape_action_table(data):
    """The Arrhenius slope of the AMS rates against the Freidlin-Wentzell action, and the action against the
    linearised barrier gamma omega^2."""
    ds, canonical = data["escape_delta"].isel(seed=0), data["escape"].isel(seed=0)
    p = params_of(ds)
    lines = []
    for w in ds.omega.values:
        d = ds.sel(omega=w)
        ok = np.isfinite(d.escape_rate.values) & (d.escape_rate.values > 0)
        Delta, h, se = d.Delta.values[ok], d.escape_rate.values[ok], d.escape_rate_se.values[ok]
        y, y_se, x = np.log(h), se / h, 1.0 / Delta ** 2
        ((a, slope), (_, slope_se), chi2), (coef, coef_se, power_chi2) = _arrhenius(Delta, h, se)
        fixed, fixed_se, fixed_chi2 = _weighted_fit(x, y + 2 * np.log(Delta), y_se, intercept=True)
        S = float(d.escape_action)
        gamma, _ = p.linearised(float(w))
        lines += [f"omega = {w:g}: AMS rates ({ds.attrs['integrator']}) against 1/Delta^2; the slope -d ln h / "
                  f"d(1/Delta^2) by weighted least squares, alone and with a prefactor Delta^b; S_esc = "
                  f"`theory.escape_action` (shooting on the unstable manifold), gamma omega^2 the linearised barrier.", "",
                  "| Delta | E_b/T | escape rate | rel. error | ln h + S_esc / Delta^2 | / Mel'nikov-Meshkov |",
                  "|---|---|---|---|---|---|"]
        mm = d.rate_melnikov_meshkov.values[ok]
        for D, r, e, m in zip(Delta, h, se, mm):
            lines.append(f"| {D:g} | {float(d.escape_barrier.sel(Delta=D)):.1f} | {r:.3e} | {100 * e / r:.1f} % | "
                         f"{math.log(r) + S / D ** 2:.2f} | {r / m:.2f} ± {e / m:.2f} |")
        far = d.escape_barrier.values[ok] >= 10
        if far.sum() >= 2:
            ratio, ratio_se = h[far] / mm[far], se[far] / mm[far]
            w_mm = 1 / ratio_se ** 2
            mean = float(np.sum(w_mm * ratio) / np.sum(w_mm))
            lines += ["", f"Measured / MM where E_b/T >= 10: weighted mean {mean:.2f} ± {1 / math.sqrt(np.sum(w_mm)):.2f}, "
                          f"chi^2 about it {float(np.sum(w_mm * (ratio - mean) ** 2)):.1f} / {int(far.sum()) - 1}."]
        lines += ["", "| fit | slope | / S_esc | chi^2 / dof |", "|---|---|---|---|",
                  f"| ln h = a - S / Delta^2 | {-slope:.5f} ± {slope_se:.5f} | {-slope / S:.4f} ± {slope_se / S:.4f} | "
                  f"{chi2:.1f} / {len(x) - 2} |",
                  f"| ln h = a + b ln Delta - S / Delta^2 (b = {coef[1]:.2f} ± {coef_se[1]:.2f}) | "
                  f"{-coef[2]:.5f} ± {coef_se[2]:.5f} | {-coef[2] / S:.4f} ± {coef_se[2] / S:.4f} | "
                  f"{power_chi2:.1f} / {len(x) - 3} |",
                  f"| ln h + 2 ln Delta = a - S / Delta^2 (the theories' prefactor, E_b/T) | {-fixed[1]:.5f} ± "
                  f"{fixed_se[1]:.5f} | {-fixed[1] / S:.4f} ± {fixed_se[1] / S:.4f} | {fixed_chi2:.1f} / {len(x) - 2} |",
                  f"| S_esc (theory) | {S:.5f} | 1 | |",
                  f"| gamma omega^2 (linearised) | {gamma * w * w:.5f} | {gamma * w * w / S:.4f} | |", ""]
    lines += ["S_esc against the linearised barrier at the canonical escape study's omegas:", "",
              "| omega | S_esc | gamma omega^2 | S_esc / gamma omega^2 - 1 |", "|---|---|---|---|"]
    for w in canonical.omega.values:
        S = float(canonical.escape_action.sel(omega=w))
        gamma, _ = p.linearised(float(w))
        lines.append(f"| {w:.2f} | {S:.5f} | {gamma * w * w:.5f} | {S / (gamma * w * w) - 1:+.1e} |")
    return lines


CAPTURE_FIT = (2.0, 70.0)   # S_cap / Delta^2 fitted: rare enough for Arrhenius; the instanton score resolves all of it


@report("boundary_ams", "boundary_escape", "boundary_capture", "deterministic", "phase", "actions")
def boundary_ams_table(data):
    """The phase boundary f_CF = 1/2 against Delta from the splitting rates through the renewal model, beside brute
    force and omega*."""
    from .analysis import RELIABLE_MEDIAN_OVER_MEAN, reliable, ams_boundary, boundary_with_error

    esc, cap, phase, actions = data["boundary_escape"], data["boundary_capture"], data["phase"], data["actions"]
    tau = canonical_cf_duration(phase)
    b = ams_boundary(esc, cap, data["deterministic"], tau)
    star = float(actions.omega_star)
    c, e = cap.isel(seed=0), esc.isel(seed=0)
    lines = [f"The escape rate h (`{_folder(esc)}/boundary_escape.nc`, {esc.attrs['integrator']}) and the capture chance q "
             f"(`{_folder(cap)}/boundary_capture.nc`, {cap.attrs['integrator']}) through the renewal model "
             f"(`theory.renewal_logit`, cf_duration {tau:g}, the noiseless avalanche and rest of `deterministic.nc`). "
             f"Cells whose runs' median is under {RELIABLE_MEDIAN_OVER_MEAN:g} of their mean are left out (—).", "",
             "| omega | " + " | ".join(f"Delta {float(D):g}: h, q, f_CF" for D in b.Delta.values) + " |",
             "|---|" + "---|" * b.sizes["Delta"]]
    for w in b.omega.values:
        row = []
        for D in b.Delta.values:
            f = float(b.f_CF_renewal.sel(omega=w, Delta=D))
            h, q = float(e.escape_rate.sel(omega=w, Delta=D)), float(c.capture_probability.sel(omega=w, Delta=D))
            row.append(f"{h:.2e}, {q:.2e}, " + (f"{f:.3f}" if math.isfinite(f) else "—"))
        lines.append(f"| {w:g} | " + " | ".join(row) + " |")
    lines += ["", f"The boundary f_CF = 1/2 (± from the rates' errors), against brute force (`{_folder(phase)}/phase.nc`, "
                  f"± jackknife over seeds) and omega* = {star:.4f} (`theory.boundary_omega`):", "",
              "| Delta | S_esc(omega*) / Delta^2 | boundary, splitting + renewal | brute force | (boundary - omega*) / Delta^2 |",
              "|---|---|---|---|---|"]
    S = float(actions.action_at_omega_star)
    # The boundary per Delta, the † ones (next to a cell whose runs spread, taken with its mean) in the gaps.
    strict = np.isfinite(b.omega_boundary.values)
    every, every_se = (np.where(strict, b.omega_boundary.values, b.omega_boundary_spread.values),
                       np.where(strict, b.omega_boundary_se.values, b.omega_boundary_spread_se.values))
    dagger = ~strict & np.isfinite(every)
    for j, D in enumerate(b.Delta.values):
        at, at_se = float(every[j]), float(every_se[j])
        mark = f" † (median: {float(b.omega_boundary_median.values[j]):.4f})" if dagger[j] else ""
        brute = "—"
        if np.isclose(phase.Delta.values, D).any():
            x, x_se = boundary_with_error(phase, float(phase.Delta.sel(Delta=D, method="nearest")), tau, 0.5)
            brute = _pm(x, x_se, 3)
        shift = f"{(at - star) / D ** 2:.0f} ± {at_se / D ** 2:.0f}" if math.isfinite(at) else "—"
        lines.append(f"| {D:g} | {S / D ** 2:.1f} | {_pm(at, at_se, 4)}{mark} | {brute} | {shift} |")
    if dagger.any():
        lines += ["", f"†: next to a cell whose runs spread (median under {RELIABLE_MEDIAN_OVER_MEAN:g} of the mean), "
                      "taken with its mean all the same; in brackets, with its runs' median in its place instead."]
    # The approach to omega*: Arrhenius rates with prefactors Delta^b put the boundary where S_esc - S_cap =
    # Delta^2 (ln K + (b_c - b_e) ln(1/Delta)), so (boundary - omega*) / Delta^2 = a + c ln(1/Delta), with
    # c = (b_c - b_e) / (d(S_esc - S_cap)/d omega at omega*).
    gap = (actions.escape_action - actions.capture_action).values
    slope = float(np.interp(star, actions.omega.values, np.gradient(gap, actions.omega.values)))
    for which, (x, x_se) in (("", (b.omega_boundary.values, b.omega_boundary_se.values)),
                             (", † included", (every, every_se))):
        known = np.isfinite(x)
        if known.sum() < 3 or (which and not dagger.any()):
            continue
        D = b.Delta.values[known]
        y, y_se = (x[known] - star) / D ** 2, x_se[known] / D ** 2
        (a0, c1), (_, c1_se), chi2 = _weighted_fit(np.log(1.0 / D), y, y_se, intercept=True)
        # omega* left free: does the measured boundary extrapolate to the actions' omega*, and is Delta^2 enough?
        free, free_se, free_chi2 = _weighted_lstsq(np.column_stack([np.ones_like(D), D ** 2, D ** 2 * np.log(1.0 / D)]),
                                                   x[known], x_se[known])
        plain_chi2 = _weighted_lstsq(np.column_stack([np.ones_like(D), D ** 2]), x[known], x_se[known])[2]
        lines += ["", f"(boundary - omega*) / Delta^2 = a + c ln(1/Delta) over the {int(known.sum())} Deltas{which}: c = "
                      f"{c1:.0f} ± {c1_se:.0f}, a = {a0:.0f} (chi^2 {chi2:.1f} / {int(known.sum()) - 2}); with "
                      f"d(S_esc - S_cap)/d omega = {slope:.4f} at omega* (`actions.nc`), the prefactors' powers of Delta "
                      f"differ by b_c - b_e = {c1 * slope:.2f} ± {c1_se * slope:.2f}. With omega* left free, the "
                      f"boundary extrapolates to {free[0]:.5f} ± {free_se[0]:.5f} (chi^2 {free_chi2:.1f} / "
                      f"{int(known.sum()) - 3}); as omega* + a Delta^2 alone, chi^2 {plain_chi2:.0f} / {int(known.sum()) - 2}."]
    # Below omega_T both ways out are activated: the Arrhenius slope of each rate against its action, per omega.
    lines += ["", "Arrhenius slopes below omega_T, over the reliable cells of each omega: -d ln h / d(1/Delta^2) against "
                  "S_esc (`theory.escape_action`) and -d ln q / d(1/Delta^2) against S_cap (`theory.capture_action`), "
                  "with a constant prefactor and with a prefactor Delta^b:", "",
              "| omega | rate | cells | slope / S, constant prefactor (chi^2 / dof) | slope / S, Delta^b (b) (chi^2 / dof) | "
              "slope / S, Delta^b (1 + c Delta^2) (chi^2 / dof) |",
              "|---|---|---|---|---|---|"]
    for w in b.omega.values:
        for name, rate, se, runs, S_w in (
                ("h", e.escape_rate, e.escape_rate_se, e.escape_rate_run, float(e.escape_action.sel(omega=w))),
                ("q", c.capture_probability, c.capture_probability_se, c.capture_probability_run,
                 float(c.capture_action.sel(omega=w)))):
            r, r_se, keep = rate.sel(omega=w).values, se.sel(omega=w).values, reliable(runs.sel(omega=w)).values
            use = keep & np.isfinite(r) & (r > 0)
            n = int(use.sum())
            if n < 5:
                lines.append(f"| {w:g} | {name} | {n} | — | — | — |")
                continue
            D = b.Delta.values[use]
            ((_, slope), (_, slope_se), chi2), (coef, coef_se, power_chi2) = _arrhenius(D, r[use], r_se[use])
            # the prefactor's next order, a Delta^2 correction (what a slope a few per cent off S leaves over)
            more, more_se, more_chi2 = _weighted_lstsq(np.column_stack([np.ones(n), np.log(D), D ** 2, 1 / D ** 2]),
                                                       np.log(r[use]), r_se[use] / r[use])
            lines.append(f"| {w:g} | {name} | {n} | {-slope / S_w:.3f} ± {slope_se / S_w:.3f} ({chi2:.1f} / {n - 2}) | "
                         f"{-coef[2] / S_w:.3f} ± {coef_se[2] / S_w:.3f} ({coef[1]:.1f} ± {coef_se[1]:.1f}) "
                         f"({power_chi2:.1f} / {n - 3}) | {-more[3] / S_w:.3f} ± {more_se[3] / S_w:.3f} "
                         f"({more_chi2:.1f} / {n - 4}) |")
    return lines


@report("capture_action", "capture_delta", "actions")
def capture_action_table(data):
    """The Arrhenius slope of the AMS capture probabilities against the Freidlin-Wentzell action S_cap, and the
    limit omega* of the phase boundary where S_cap = S_esc."""
    ds, actions = data["capture_delta"].isel(seed=0), data["actions"]
    lo, hi = CAPTURE_FIT
    lines = [f"Capture of an avalanche from rest, AMS ({ds.attrs['integrator']}), against "
             f"1/Delta^2. S_cap = `theory.capture_action` (shooting into the basin, whose edge is the orbit grazing "
             f"the wall at phi_d). The slope -d ln P / d(1/Delta^2) by weighted least squares over the cells with "
             f"{lo:g} <= S_cap / Delta^2 <= {hi:g}.", "",
             "| omega | Delta | S_cap / Delta^2 | P | rel. error | ln P + S_cap / Delta^2 | runs' median / mean |",
             "|---|---|---|---|---|---|---|"]
    fits = []
    for w in ds.omega.values:
        d = ds.sel(omega=w)
        S = float(d.capture_action)
        P, se, D = d.capture_probability.values, d.capture_probability_se.values, d.Delta.values
        runs = d.capture_probability_run.values
        for i in range(D.size):
            if not (np.isfinite(P[i]) and P[i] > 0):
                lines.append(f"| {w:.2f} | {D[i]:g} | {S / D[i] ** 2:.1f} | {P[i]:.2e} | — | — | — |")
                continue
            lines.append(f"| {w:.2f} | {D[i]:g} | {S / D[i] ** 2:.1f} | {P[i]:.3e} | {100 * se[i] / P[i]:.0f} % | "
                         f"{math.log(P[i]) + S / D[i] ** 2:.2f} | {float(np.median(runs[i])) / P[i]:.2f} |")
        use = np.isfinite(P) & (P > 0) & (S / D ** 2 >= lo) & (S / D ** 2 <= hi)
        ((_, slope), (_, slope_se), chi2), (coef, coef_se, power_chi2) = _arrhenius(D[use], P[use], se[use])
        n = int(use.sum())
        fits += [f"| {w:.2f} | ln P = a - S / Delta^2 | {n} | {-slope:.3e} ± {slope_se:.1e} | "
                 f"{-slope / S:.3f} ± {slope_se / S:.3f} | {chi2:.2f} / {n - 2} |",
                 f"| {w:.2f} | ln P = a + b ln Delta - S / Delta^2 (b = {coef[1]:.2f} ± {coef_se[1]:.2f}) | {n} | "
                 f"{-coef[2]:.3e} ± {coef_se[2]:.1e} | {-coef[2] / S:.3f} ± {coef_se[2] / S:.3f} | "
                 f"{power_chi2:.2f} / {n - 3} |"]
    lines += ["", "| omega | fit | cells | slope | slope / S_cap | chi^2 / dof |", "|---|---|---|---|---|---|",
              *fits, "", "S_cap and S_esc (`theory.escape_action`) at the dataset's omegas, and where they are equal:", "",
              "| omega | S_cap | S_esc |", "|---|---|---|"]
    lines += [f"| {w:.2f} | {float(ds.capture_action.sel(omega=w)):.3e} | {float(ds.escape_action.sel(omega=w)):.3e} |"
              for w in ds.omega.values]
    lines += ["", f"omega* = {float(actions.omega_star):.4f}, where S_cap = S_esc = "
                  f"{float(actions.action_at_omega_star):.3e} (`theory.boundary_omega`, from "
                  f"`{_folder(actions)}/{actions.attrs['spec_name']}.nc`)."]
    return lines


@report("phase", "phase", "deterministic")
def phase_table(data):
    ds, det = data["phase"], data["deterministic"]
    tau = canonical_cf_duration(ds)
    full = float(ds.run_length.max())
    lo, hi = ds.attrs["f_CF_low"], ds.attrs["f_CF_high"]
    frac = avalanching_fraction(ds)
    others = [t for t in ds.cf_duration.values if t != tau]
    longest = int(ds.criterion.max())
    lines = [f"Regimes over (omega, Delta), seeds pooled ({ds.sizes['seed']} of {full:g}); omega_T = "
             f"{float(det.omega_T):.4f} (Delta = 0). f_CF crossings by linear interpolation; the N-avalanche "
             f"transition is the largest omega where half the runs of {full:g} hold N successive avalanches "
             f"(cf_duration {tau:g}, and {', '.join(f'{t:g}' for t in others)} for N = {longest}); renewal: the "
             "same from the renewal model. Largest |f_CF - renewal f_CF| over omega in the last column.", "",
             f"| Delta | f_CF = {lo:g} | f_CF = 0.5 | f_CF = {hi:g} | " + " | ".join(f"N = {N}" for N in ds.criterion.values)
             + " | " + " | ".join(f"N = {longest}, cf {t:g}" for t in others) + f" | N = {longest} renewal | max "
             "renewal error |", "|---|---|---|---|" + "---|" * (ds.sizes["criterion"] + len(others) + 2)]
    for D in ds.Delta.values:
        f_CF = ds.f_CF_pooled.sel(Delta=D, cf_duration=tau)
        cross = [crossing(ds.omega, f_CF, level) for level in (lo, 0.5, hi)]
        row = [f"{D:g}", *(f"{c:.3f}" if c is not None else "—" for c in cross)]
        for N in ds.criterion.values:
            row.append(f"{float(largest_avalanching_omega(frac.sel(Delta=D, cf_duration=tau, criterion=N, run_length=full))):.2f}")
        for t in others:
            row.append(f"{float(largest_avalanching_omega(frac.sel(Delta=D, cf_duration=t, criterion=longest, run_length=full))):.2f}")
        renewal = ds.renewal_avalanching.sel(Delta=D, cf_duration=tau, criterion=longest, run_length=full)
        row.append(f"{float(largest_avalanching_omega(renewal)):.2f}")
        row.append(f"{float(np.abs(f_CF - ds.renewal_f_CF.sel(Delta=D, cf_duration=tau)).max()):.3f}")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", f"The f_CF boundaries for each cf_duration (f_CF = {lo:g} / {hi:g}):", "",
              "| Delta | " + " | ".join(f"cf_duration {t:g}" for t in ds.cf_duration.values) + " |",
              "|---|" + "---|" * ds.sizes["cf_duration"]]
    for D in ds.Delta.values:
        cells = []
        for t in ds.cf_duration.values:
            f_CF = ds.f_CF_pooled.sel(Delta=D, cf_duration=t)
            cross = [crossing(ds.omega, f_CF, level) for level in (lo, hi)]
            cells.append(" / ".join(f"{c:.3f}" if c is not None else "—" for c in cross))
        lines.append(f"| {D:g} | " + " | ".join(cells) + " |")
    return lines


@report("renewal", "phase", "deterministic")
def renewal_table(data):
    ds = data["phase"]
    tau = canonical_cf_duration(ds)
    frac = avalanching_fraction(ds)
    lines = [f"The N-avalanche transition against the run length (cf_duration {tau:g}): measured / renewal model, "
             "the largest omega where half the runs hold N successive avalanches (— : at no omega).", "",
             "| Delta | N | " + " | ".join(f"run {L:g}" for L in ds.run_length.values) + " |",
             "|---|---|" + "---|" * ds.sizes["run_length"]]

    def fmt(x):
        return f"{float(x):.2f}" if np.isfinite(float(x)) else "—"

    for D in ds.Delta.values:
        for N in ds.criterion.values:
            sel = dict(Delta=D, cf_duration=tau, criterion=N)
            measured = largest_avalanching_omega(frac.sel(**sel))
            renewal = largest_avalanching_omega(ds.renewal_avalanching.sel(**sel))
            lines.append(f"| {D:g} | {N} | " + " | ".join(f"{fmt(a)} / {fmt(b)}" for a, b in zip(measured, renewal))
                         + " |")
    # The model against the direct counts cell by cell: z-scores with the binomial error of the prediction.
    predicted = ds.renewal_avalanching
    z = ((frac.transpose(*predicted.dims) - predicted)
         / np.sqrt(predicted * (1 - predicted) / (ds.sizes["seed"] * ds.n_windows))).where((predicted > 0.05)
                                                                                         & (predicted < 0.95))
    lines += ["", "Cell by cell (every omega, Delta, cf_duration, N, run length where the model's chance is in "
                  "0.05–0.95): (measured fraction - model chance) / its binomial standard error.", "",
              "| cells | mean z | RMS z | " + " | ".join(f"RMS z, run {L:g}" for L in ds.run_length.values)
              + " | " + " | ".join(f"mean z, Delta {D:g}" for D in ds.Delta.values) + " |",
              "|---|---|---|" + "---|" * (ds.sizes["run_length"] + ds.sizes["Delta"])]
    rms = lambda x: float(np.sqrt((x**2).mean()))  # noqa: E731
    lines.append(f"| {int(z.notnull().sum())} | {float(z.mean()):+.2f} | {rms(z):.2f} | "
                 + " | ".join(f"{rms(z.sel(run_length=L)):.2f}" for L in ds.run_length.values) + " | "
                 + " | ".join(f"{float(z.sel(Delta=D).mean()):+.2f}" for D in ds.Delta.values) + " |")
    # How long a run N successive avalanches need: M q p^N = ln 2 phases, the Poisson limit of
    # no_run_probability, valid while p^N << 1 (else a run of N comes within a few N phases).
    N = int(ds.criterion.max())
    above = [float(w) for w in ds.omega.values if w > float(data["deterministic"].omega_T)][:3] \
        if data.get("deterministic") is not None else []
    if above:
        lines += ["", f"The run length at which the renewal model puts the N = {N} transition at omega (half the runs "
                      f"avalanching), ln 2 x (mean time per phase) / ((1 - p_short) p_short^N), just above omega_T (— : "
                      f"no stops, or p_short^N > 0.01, where a few N phases suffice):", "",
                  "| Delta | " + " | ".join(f"omega = {w:g}: p_short | run needed" for w in above) + " |",
                  "|---|" + "---|---|" * len(above)]
        for D in ds.Delta.values:
            row = [f"{D:g}"]
            for w in above:
                c = ds.sel(Delta=D, omega=w, cf_duration=tau)
                p, cycle = float(c.p_short_pooled), float(c.renewal_cycle_time)
                need = math.log(2) * cycle / ((1 - p) * p ** N) if 0 < p < 1 and p ** N < 0.01 else math.nan
                row += [f"{p:.4f}" if math.isfinite(p) else "—", f"{need:.1e}" if math.isfinite(need) else "—"]
            lines.append("| " + " | ".join(row) + " |")
    return lines


@report("renewal_misses", "phase")
def renewal_misses_table(data):
    """Why the renewal model misses at the smallest Delta: the hazard's age, censoring and few long phases."""
    ds = data["phase"]
    tau = canonical_cf_duration(ds)
    young, old = float(ds.cf_duration.min()), float(ds.cf_duration.max())
    p = params_of(ds)
    lines = [f"Per omega of the intermittent band (0.01 < f_CF < 0.99), seeds pooled: the relaxation time 2/gamma "
             f"of the linearised flow; the escape hazard of phases older than {old:g} over that of phases older "
             f"than {young:g} (± from the Poisson errors of both); at cf_duration {tau:g}, escapes against long "
             "phases (the rest are censored: still flowing at the run's end), long phases per run and their mean "
             "duration, f_CF measured against the renewal model's, and the model's odds f/(1 - f) over the "
             "measured odds (censoring alone makes it long phases / escapes).", "",
             f"| Delta | omega | 2/gamma | hazard({old:g}) / hazard({young:g}) | escapes / long phases | "
             "long phases per run | mean long phase | f_CF / renewal | odds ratio |", "|---|---|---|---|---|---|---|---|---|"]
    pooled = ds.sum("seed", min_count=1)
    for D in sorted(ds.Delta.values)[:2]:
        for w in ds.omega.values:
            c, s = ds.sel(Delta=D, omega=w), pooled.sel(Delta=D, omega=w)
            f = float(c.f_CF_pooled.sel(cf_duration=tau))
            if not 0.01 < f < 0.99:
                continue
            gamma, _ = p.linearised(float(w))
            n_young, n_old = (float(s.n_escapes.sel(cf_duration=t)) for t in (young, old))
            h_young, h_old = (float(c.cf_hazard_rate_pooled.sel(cf_duration=t)) for t in (young, old))
            ratio = h_old / h_young if n_young > 0 and n_old > 0 else math.nan
            ratio_text = f"{ratio:.2f} ± {ratio * math.sqrt(1 / n_young + 1 / n_old):.2f}" if math.isfinite(ratio) else "—"
            at = s.sel(cf_duration=tau)
            n_long = int(at.n_decided - at.n_short)
            renewal = float(c.renewal_f_CF.sel(cf_duration=tau))
            lines.append(f"| {D:g} | {w:.2f} | {2 / gamma:.0f} | {ratio_text} | {int(at.n_escapes)} / {n_long} | "
                         f"{n_long / ds.sizes['seed']:.1f} | {float(at.cf_time) / max(n_long, 1):.0f} | "
                         f"{f:.3f} / {renewal:.3f} | {renewal / (1 - renewal) / (f / (1 - f)):.2f} |")
    return lines


@report("accuracy", "accuracy")
def accuracy_table(data):
    ds = data["accuracy"]
    canonical = {"rk4": 0.005, "siem": 1e-3, "siem_nobridge": 1e-3}
    lines = ["| scheme | observable | observed order | error at the canonical step |", "|---|---|---|---|"]
    observables = [v[len("error_"):] for v in ds.data_vars if v.startswith("error_")]   # the study's order
    for method in ds.scheme.values:
        for name in observables:
            err = ds[f"error_{name}"]
            order = err.attrs.get(f"observed_order_{method}")
            row = err.sel(scheme=method)
            at = np.isclose(ds.dt.sel(scheme=method), canonical[str(method)], rtol=1e-9)
            if order is None and not np.isfinite(row.where(at)).any():
                continue
            value = float(row.where(at).max()) if at.any() else math.nan
            lines.append(f"| {method} | {name} | {f'{order:.2f}' if order is not None else 'unresolved'} | "
                         f"{f'{value:.1e} (dt = {canonical[str(method)]:g})' if math.isfinite(value) else '—'} |")
    return lines


def blocks(results, names=None, missing_ok=False) -> dict[str, str]:
    """name -> block text for every report whose datasets exist in `results` (or the named ones; missing_ok:
    those of them whose datasets exist). A quick run's datasets may hold too few seeds or points for a table
    (a fit of 2 points, a rate of 0 escapes): the block then says so in a line instead of the table."""
    selected = names or list(REPORTS)
    unknown = [n for n in selected if n not in REPORTS]
    if unknown:
        raise UsageError(f"unknown report {unknown[0]!r} (known: {', '.join(REPORTS)})")
    out = {}
    for name in selected:
        inputs, fn = REPORTS[name]
        paths = [store.dataset_path(results, d) for d in inputs]
        if not all(p.exists() for p in paths):
            if names and not missing_ok:
                raise UsageError(f"report {name} needs {next(p for p in paths if not p.exists())}")
            continue
        data = {d: store.read(p) for d, p in zip(inputs, paths)}
        for ds in data.values():
            ds.attrs[FOLDER] = "results/full" if Path(results).name == FULL else "results"
        try:
            with np.errstate(invalid="ignore", divide="ignore"):
                table = fn(data)
        except (ArithmeticError, ValueError, IndexError, np.linalg.LinAlgError) as e:
            table = [f"Not computable from these datasets ({type(e).__name__}: {e}): too few seeds, runs or "
                     "points for this table; the full specs' datasets have them (make full)."]
        body = "\n".join([_source(data[inputs[0]]), "", *table])
        out[name] = f"<!-- report:{name} -->\n{body}\n<!-- /report -->"
    return out


def check(path, results) -> list[str]:
    """The blocks of the markdown file `path` that differ from the datasets in `results`, or in results/full
    for a block that names a full run's dataset (names); a block whose datasets are missing is not checked."""
    text = Path(path).read_text()
    found = list(BLOCK.finditer(text))
    wanted = {full: [m["name"] for m in found if in_full(m[0]) == full] for full in (False, True)}
    current = {full: blocks(Path(results) / FULL if full else results, names, missing_ok=True) if names else {}
               for full, names in wanted.items()}
    return [m["name"] for m in found
            if m["name"] in current[in_full(m[0])] and m[0] != current[in_full(m[0])][m["name"]]]


def in_full(block: str) -> bool:
    """Whether a block of the docs quotes the full run (its first line names results/full/)."""
    return "*From `results/full/" in block
