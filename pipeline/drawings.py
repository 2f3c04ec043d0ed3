"""The drawings: one function per figure, registered with figures.figure by the canonical datasets it reads.
Each takes {dataset name: Dataset} and returns a matplotlib Figure, or None when it has nothing to draw.
"""
from __future__ import annotations

import math

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from . import theory
from .analysis import (MIN_ESCAPES, avalanching, avalanching_fraction, boundary_with_error, canonical_cf_duration,
                       enough_escapes, first_noisy_Delta, hysteresis_width, largest_avalanching_omega, nearest,
                       noisy_Deltas, params_of, switch_point, transition_by_criterion)
from .figures import MODEL_KEYS, figure
from .observables import crossing, seed_mean

PAPER_OMEGA_T = 0.35   # quoted in the caption of the paper's Fig. 2

# The paper's units (docs/methods.md, "Units"): in its Eq. (2), dphi/dt = -a v + omega_bar, a is an inverse
# length, so time is in 1/sqrt(ga), rates (omega, escape and stop rates) in sqrt(ga), and the surface
# velocity v in sqrt(g/a); dimensionless, omega and v enter dphi/dt = omega - v alike. Angles in radians.
TIME = "$1/\\sqrt{ga}$"
RATE = "$\\sqrt{ga}$"
VELOCITY = "$\\sqrt{g/a}$"
# Figure text names symbols, never code: the model's parameters, the integrators, the observables.
SYMBOLS = {"phi_s": "\\varphi_s", "phi_d": "\\varphi_d", "delta": "\\delta", "Omega0sq": "\\Omega_0^2"}
SCHEMES = {"rk4": "RK4", "euler": "explicit Euler", "semi_implicit_euler": "semi-implicit Euler",
           "siem": "semi-implicit Euler-Maruyama", "siem_nobridge": "semi-implicit Euler-Maruyama, no bridge",
           "euler_maruyama": "explicit Euler-Maruyama"}
OBSERVABLES = {"T_av": "$T_{av}$", "phi_r": "$\\varphi_r$", "phi_max": "$\\varphi_{max}$",
               "phi_min": "$\\varphi_{min}$", "stop_time": "stop time", "stop_probability": "stop probability",
               "stop_rate": "stop rate", "phi_mean": "$\\langle\\varphi\\rangle$",
               "phi_strong": "$\\varphi$ (strong)", "v_strong": "$v$ (strong)",
               "phi_var": "var $\\varphi$ (relative)"}


def _omega_axis(ax, ds):
    ax.set_xlabel(f"rotation rate $\\omega$ [{RATE}]")


def _plain_log_ticks(axis, values):
    """A log axis labelled at the plotted values, in plain numbers (not 3x10^1, 4x10^1, 6x10^1)."""
    axis.set_major_locator(matplotlib.ticker.FixedLocator(sorted(set(float(v) for v in values))))
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _mark_omega_T(ax, omega_T, label=True):
    if math.isfinite(omega_T):
        ax.axvline(omega_T, color="0.4", ls=":", lw=1)
        if label:
            ax.annotate(f"$\\omega_T$ = {omega_T:.6f}", (omega_T, 0.97), xycoords=("data", "axes fraction"),
                        ha="left", va="top", fontsize=8, xytext=(3, 0), textcoords="offset points")


def _params_text(ds):
    return ", ".join(f"${SYMBOLS[k]}$ = {float(ds[k]):.4g}" for k in MODEL_KEYS if k in ds.coords and ds[k].ndim == 0)


@figure("fig1", "deterministic")
def fig1(data):
    """Paper Fig. 1: (a) T_av, T_rpr, T against omega; (b) phi_r against omega."""
    ds = data["deterministic"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for name, style in (("T", "k-"), ("T_av", "C0--"), ("T_rpr", "C1-.")):
        a.plot(ds.omega, ds[name], style, label={"T": "$T = T_{av} + T_{rpr}$", "T_av": "$T_{av}$",
                                                 "T_rpr": "$T_{rpr}$"}[name])
    a.set_yscale("log")
    a.set_ylabel(f"duration [{TIME}]")
    a.legend()
    a.set_title("(a) durations of the stick-slip cycle")
    b.plot(ds.omega, ds.phi_r, "C3-", label="$\\varphi_r$")
    b.axhline(float(ds.phi_s), color="0.5", lw=0.8, ls="--", label="$\\varphi_s$")
    b.axhline(float(ds.phi_d), color="0.5", lw=0.8, ls=":", label="$\\varphi_d$")
    b.set_ylabel("minimum angle of repose $\\varphi_r$ [rad]")
    b.legend()
    b.set_title("(b) minimum angle of repose")
    for ax in (a, b):
        _omega_axis(ax, ds)
        _mark_omega_T(ax, float(ds.omega_T), label=ax is b)
    fig.suptitle(f"Deterministic stick-slip, {_params_text(ds)}", fontsize=9)
    return fig


@figure("fig2", "deterministic")
def fig2(data):
    """Paper Fig. 2: phi_max, phi_min and phi_CF against omega, omega_T marked."""
    ds = data["deterministic"]
    omega_T = float(ds.omega_T)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    ax.plot(ds.omega, ds.phi_max, "C3-", label="$\\varphi_{max}$")
    ax.plot(ds.omega, ds.phi_min, "C0-", label="$\\varphi_{min}$")
    above = ds.omega >= omega_T
    ax.plot(ds.omega.where(above), ds.phi_CF.where(above), "k-", label="$\\varphi_{CF}$, Eq. (6)")
    ax.plot(ds.omega.where(~above), ds.phi_CF.where(~above), "k:", lw=1,
            label="$\\varphi_{CF}$ below $\\omega_T$ (coexists with stick-slip)")
    ax.axhline(float(ds.phi_s), color="0.6", lw=0.8, ls="--", label="$\\varphi_s$")
    _mark_omega_T(ax, omega_T)
    ax.axvline(PAPER_OMEGA_T, color="C2", ls="--", lw=0.8, label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
    ax.set_ylabel("inclination $\\varphi$ [rad]")
    _omega_axis(ax, ds)
    ax.legend(fontsize=8)
    ax.set_title(f"Extremes of the inclination, {_params_text(ds)}", fontsize=9)
    return fig


@figure("omega_T_delta", "omega_T_delta", along=("delta",), requires=("delta",))
def fig_omega_T_delta(data):
    """omega_T against the friction nonlinearity delta: which delta the paper's omega_T needs."""
    ds = data["omega_T_delta"]
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    ax.plot(ds.delta, ds.omega_T, "k.-", label="$\\omega_T(\\delta)$, root of $v_{min}(\\omega)$")
    ax.axhline(PAPER_OMEGA_T, color="C2", ls="--", lw=0.8, label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
    delta_paper = crossing(ds.delta.values, ds.omega_T.values, PAPER_OMEGA_T, log_x=True)
    if delta_paper is not None:
        ax.axvline(delta_paper, color="C2", ls=":", lw=0.8)
        ax.annotate(f"$\\delta \\approx$ {delta_paper:.4f}", (delta_paper, PAPER_OMEGA_T), xytext=(5, 8),
                    textcoords="offset points", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("friction nonlinearity $\\delta$ [1]")
    ax.set_ylabel(f"transition rotation rate $\\omega_T$ [{RATE}]")
    ax.legend(fontsize=8)
    ax.set_title(_params_text(ds), fontsize=9)
    return fig


# ------------------------------------------------------------------------ stochastic studies

def _band(ax, x, mean, se, style, label, **kw):
    line, = ax.plot(x, mean, style, label=label, **kw)
    ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25, lw=0)


@figure("fig3", "fig3", "deterministic", per=("Delta",))
def fig3(data):
    """Paper Fig. 3: <phi_max>, <phi_min>, <phi> against omega with noise; deterministic curves beside."""
    ds, det = data["fig3"], data["deterministic"]
    D = first_noisy_Delta(ds)
    cell = ds.sel(Delta=D)
    fig, ax = plt.subplots(figsize=(7, 4.8), constrained_layout=True)
    for name, style, label in (("phi_max_mean", "C3.-", "$\\langle\\varphi_{max}\\rangle$"),
                               ("phi_min_mean", "C0.-", "$\\langle\\varphi_{min}\\rangle$"),
                               ("phi_mean", "k.-", "$\\langle\\varphi\\rangle$")):
        mean, se = seed_mean(cell[name])
        _band(ax, ds.omega, mean, se, style, f"{label}, $\\Delta$ = {D:g}", ms=3, lw=1)
    if det is not None:   # the deterministic study at the same parameters
        ax.plot(det.omega, det.phi_max, "C3--", lw=0.9, label="$\\varphi_{max}$, $\\Delta$ = 0")
        ax.plot(det.omega, det.phi_min, "C0--", lw=0.9, label="$\\varphi_{min}$, $\\Delta$ = 0")
        _mark_omega_T(ax, float(det.omega_T))
    ax.plot(ds.omega, ds.phi_CF, "k--", lw=0.9, label="$\\varphi_{CF}$, Eq. (6)")
    ax.set_ylabel("inclination $\\varphi$ [rad]")
    _omega_axis(ax, ds)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"Noisy minimal model: mean $\\pm$ s.e. over {ds.sizes['seed']} seeds, "
                 f"{ds.attrs['measured_time']:g} time units each; extrema band $\\pm${ds.attrs['extrema_band']:g}",
                 fontsize=8)
    return fig


@figure("phi_shift", "phi_shift", requires=("Delta",))
def fig_phi_shift(data):
    """Issue 12 item 2: <phi> - phi_CF in continuous flow against omega (phi_mean_cv, mean +- s.e. over
    seeds), the prediction Delta^2 / (4 omega k) beside it, and the ratio of the two."""
    ds = data["phi_shift"]
    if "phi_mean_cv" not in ds or not ds.phi_mean_cv.notnull().any():   # no path flowed throughout: nothing measured
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, constrained_layout=True,
                                      gridspec_kw={"height_ratios": [2, 1]})
    for k, D in enumerate(noisy_Deltas(ds)):
        cell = ds.sel(Delta=D)
        mean, se = seed_mean(cell.phi_mean_cv - cell.phi_CF)
        seeds = cell.phi_mean_cv.notnull().sum("seed")
        theory_line = cell.phi_shift_theory
        color = f"C{k}"
        top.errorbar(ds.omega, mean, se, fmt="none", color=color, capsize=2, lw=0.8)
        top.scatter(ds.omega, mean, s=_sized(seeds.where(mean.notnull())), color=color, zorder=3,
                    label=f"measured (control variate), $\\Delta$ = {D:g}")
        # The prediction where there is a measurement to hold it against; no extrapolation.
        top.plot(ds.omega, theory_line.where(mean.notnull()), "-", color=color, lw=1,
                 label=f"$\\Delta^2/(4\\omega k)$, $\\Delta$ = {D:g}")
        ratio = (mean / theory_line).where(se.notnull())   # a ratio is drawn with its error, or not at all
        bottom.errorbar(ds.omega, ratio, se / theory_line, fmt="none", color=color, capsize=2)
        bottom.scatter(ds.omega, ratio, s=_sized(seeds.where(ratio.notnull())), color=color, zorder=3)
    bottom.axhline(1.0, color="k", lw=0.8)
    for y in (0.98, 1.02):
        bottom.axhline(y, color="k", lw=0.6, ls=":")
    # The measurements set the range: the prediction grows like 1/omega where nothing flowed to measure it.
    measured = [seed_mean(ds.sel(Delta=D).phi_mean_cv - ds.sel(Delta=D).phi_CF) for D in noisy_Deltas(ds)]
    lo = min(float((m - e.fillna(0)).min()) for m, e in measured)
    hi = max(float((m + e.fillna(0)).max()) for m, e in measured)
    if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
        top.set_ylim(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))
    top.set_ylabel("$\\langle\\varphi\\rangle - \\varphi_{CF}$ [rad]")
    bottom.set_ylabel("measured / predicted")
    top.legend(fontsize=7)
    _omega_axis(bottom, ds)
    top.set_title(f"Noise-induced shift of $\\langle\\varphi\\rangle$ in continuous flow: up to {ds.sizes['seed']} seeds "
                  f"of {ds.attrs['measured_time']:g} {TIME}; paths that stop are left out\n(marker area grows with the "
                  f"seeds behind it; the prediction is drawn only where there is a measurement)", fontsize=8)
    return fig


def _escape_Deltas(ds, tau):
    """The Deltas with an omega whose pooled escapes number MIN_ESCAPES or more (all that the table shows)."""
    enough = enough_escapes(ds.n_escapes.sel(cf_duration=tau))
    return [float(D) for D in ds.Delta.values if int(enough.sel(Delta=D).sum()) >= 1]


def _sized(n, smallest=4.0):
    """Marker areas that grow with the events or seeds behind each point (sqrt: the error's inverse)."""
    return smallest + 3.0 * np.sqrt(np.nan_to_num(np.asarray(n, dtype=float)))


@figure("stop_rate", "phase")
def fig_stop_rate(data):
    """Issue 12 item 4: the escape rate out of continuous flow against omega, measured (seeds pooled, Poisson
    error bars) with the Kramers, energy-diffusion and Mel'nikov-Meshkov predictions; below, their ratios."""
    ds = data["phase"]
    tau = canonical_cf_duration(ds)
    Deltas = _escape_Deltas(ds, tau)
    if not Deltas:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7), sharex=True, constrained_layout=True,
                                      gridspec_kw={"height_ratios": [2, 1]})
    styles = (("rate_kramers", ":", "Kramers low friction"), ("rate_energy_diffusion", "--", "energy diffusion"),
              ("rate_melnikov_meshkov", "-", "Mel'nikov-Meshkov"))
    for k, D in enumerate(Deltas):
        cell, color = ds.sel(Delta=D, cf_duration=tau), f"C{k}"
        enough = enough_escapes(cell.n_escapes)
        rate, se = cell.cf_hazard_rate_pooled.where(enough), cell.cf_hazard_rate_se_pooled.where(enough)
        top.errorbar(ds.omega, rate, se, fmt="none", color=color, capsize=2, lw=0.8)
        top.scatter(ds.omega, rate, s=_sized(cell.n_escapes.sum("seed").where(enough)), color=color, zorder=3,
                    label=f"measured, $\\Delta$ = {D:g}")
        drawn = enough & (cell.escape_barrier > 1)   # the theories beside the measurement only
        for j, (name, ls, label) in enumerate(styles):
            top.plot(ds.omega, cell[name].where(drawn), ls, color=color, lw=1, label=f"{label}" if k == 0 else None)
            # Each ratio with the measurement's error (the theories have none); nudged apart to be read.
            shift = (j - 1) * 0.002
            bottom.errorbar(ds.omega + shift, (rate / cell[name]).where(drawn), (se / cell[name]).where(drawn),
                            fmt=ls, marker=".", ms=3, color=color, lw=0.8, elinewidth=0.6, capsize=1.5)
    top.set_yscale("log")
    bottom.set_yscale("log")
    # A ratio within about a decade: plain ticks at 1, 2, 5 times powers of ten (0.5, not 5x10^-1).
    bottom.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    bottom.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
    bottom.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    bottom.axhline(1.0, color="k", lw=0.8)
    top.set_ylabel(f"escape rate $h$ from continuous flow [{RATE}]")
    bottom.set_ylabel("measured / predicted")
    top.legend(fontsize=7, ncol=2)
    _omega_axis(bottom, ds)
    top.set_title(f"Escapes from continuous flow (phases longer than $\\tau_{{CF}}$ = {tau:g}): {ds.sizes['seed']} "
                  f"seeds of {ds.attrs['measured_time']:g} pooled;\nmarker area grows with the escapes behind it; "
                  f"drawn where $\\geq${MIN_ESCAPES} escapes,\nthe theories where also $E_b/T$ > 1; ratios $\\pm$ the "
                  f"measurement's s.e.", fontsize=8)
    return fig


@figure("escape_rates", "escape", "phase", "escape_delta")
def fig_escape_rates(data):
    """Issue 21: the escape rate over the Mel'nikov-Meshkov and energy-diffusion rates against the barrier
    E_b/T, by splitting (AMS) and by brute force (the phase study, every Delta with enough escapes), each
    with its error: does measured / MM tend to a constant at large barriers?"""
    ams, phase = data["escape"], data.get("phase")   # and escape_delta: the same barriers by Delta at one omega
    ams = ams.isel(seed=0) if "seed" in ams.dims else ams
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True, sharey=True)
    for ax, (name, label) in zip(axes, (("rate_melnikov_meshkov", "Mel'nikov-Meshkov"),
                                        ("rate_energy_diffusion", "energy diffusion"))):
        if phase is not None:
            tau = canonical_cf_duration(phase)
            for k, D in enumerate(_escape_Deltas(phase, tau)):
                cell = phase.sel(Delta=D, cf_duration=tau)
                ok = enough_escapes(cell.n_escapes) & (cell.escape_barrier > 1)
                rate, se = cell.cf_hazard_rate_pooled.where(ok), cell.cf_hazard_rate_se_pooled.where(ok)
                ax.errorbar(cell.escape_barrier.where(ok), rate / cell[name], se / cell[name], fmt="o", ms=3,
                            color=f"C{k}", mfc="none", lw=0.8, capsize=1.5, label=f"brute force, $\\Delta$ = {D:g}")
        for D in ams.Delta.values:
            a = ams.sel(Delta=D)
            ax.errorbar(a.escape_barrier, a.escape_rate / a[name], a.escape_rate_se / a[name], fmt="s-", ms=5,
                        color="k", lw=1, capsize=2.5, label=f"splitting (AMS), $\\Delta$ = {float(D):g}")
        by_Delta = data.get("escape_delta")
        if by_Delta is not None:
            for w in by_Delta.omega.values:
                a = by_Delta.isel(seed=0).sel(omega=w)
                ax.errorbar(a.escape_barrier, a.escape_rate / a[name], a.escape_rate_se / a[name], fmt="D--", ms=5,
                            color="C9", lw=1, capsize=2.5,
                            label=f"splitting, $\\omega$ = {float(w):g}, $\\Delta$ = {float(a.Delta.min()):g}–"
                                  f"{float(a.Delta.max()):g}")
        ax.axhline(1.0, color="0.5", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
        ax.set_xlabel("barrier over temperature $E_b/T = \\gamma\\omega^2/\\Delta^2$")
        ax.set_title(f"measured escape rate / {label} rate", fontsize=9)
    axes[0].set_ylabel("measured / predicted (± the measurement's s.e.)")
    axes[1].legend(fontsize=7, loc="upper left")
    return fig


BOUNDARY_DELTA_MAX = 0.03   # the phase boundary panel: the Deltas nearest the limit (beyond, f_CF = 1/2 is at 0.26+)


@figure("phase_boundary", "actions", "phase", "capture_delta", "boundary_escape", "boundary_capture", "deterministic")
def fig_phase_boundary(data):
    """Issue 21, items 4-5: (a) the actions of escape and capture against omega, and omega* where they are equal;
    (b) the phase boundary f_CF = 1/2 (and the band 0.1-0.9) by brute force against Delta^2, and from the splitting
    rates through the renewal model where the full run has them, beside omega* at Delta = 0; (c) the capture
    probabilities by splitting against 1/Delta^2, beside the slope S_cap."""
    from .analysis import ams_boundary

    actions, phase, capture = data["actions"], data.get("phase"), data.get("capture_delta")
    rates = [data.get(name) for name in ("boundary_escape", "boundary_capture", "deterministic")]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    star = float(actions.omega_star)
    a.plot(actions.omega, actions.escape_action, "o-", color="C0", ms=4, label="$S_{esc}$: escape from continuous flow")
    a.plot(actions.omega, actions.capture_action, "s-", color="C3", ms=4, label="$S_{cap}$: capture of an avalanche")
    a.axvline(star, color="k", lw=0.8, ls="--")
    a.annotate(f"$\\omega^*$ = {star:.4f}", (star, 0.97), xycoords=("data", "axes fraction"), ha="left", va="top",
               fontsize=8, xytext=(3, 0), textcoords="offset points")
    a.set_xlabel("rotation rate $\\omega$")
    a.set_ylabel("Freidlin-Wentzell action (rate $\\sim e^{-S/\\Delta^2}$)")
    a.legend(fontsize=7, loc="center left")
    a.set_title("the two actions (theory, shooting)", fontsize=9)
    b.errorbar([0.0], [star], fmt="*", ms=11, color="k", label="$\\omega^*$ ($S_{cap} = S_{esc}$), $\\Delta \\to 0$")
    small = [float(D) for D in phase.Delta.values if 0 < D <= BOUNDARY_DELTA_MAX] if phase is not None else []
    if small:
        tau = canonical_cf_duration(phase)
        for level, fmt, color, label in ((0.5, "o", "C2", "$f_{CF}$ = 1/2"), (0.1, "v", "C0", "$f_{CF}$ = 0.1"),
                                         (0.9, "^", "C3", "$f_{CF}$ = 0.9")):
            points = [(D * D, *boundary_with_error(phase, D, tau, level)) for D in small]
            x, y, e = (np.array(v) for v in zip(*points))
            b.errorbar(x, y, e, fmt=fmt, color=color, ms=5, capsize=2, mfc="none" if level != 0.5 else color,
                       label=f"brute force, {label} (± jackknife over seeds)")
            if level == 0.5:   # what a boundary shifted by c Delta^2 from omega* would do, through the smallest Delta
                guide = np.linspace(0.0, x.max(), 50)
                b.plot(guide, star + (y[0] - star) / x[0] * guide, ":", color="C2", lw=1,
                       label="$\\omega^* + c\\,\\Delta^2$ through the smallest $\\Delta$")
    if all(d is not None for d in rates) and phase is not None:
        by_ams = ams_boundary(*rates, canonical_cf_duration(phase))
        b.errorbar(by_ams.Delta ** 2, by_ams.omega_boundary, by_ams.omega_boundary_se, fmt="D", ms=5, color="C4",
                   capsize=2, label="splitting rates + renewal model, $f_{CF}$ = 1/2")
        spread = np.isfinite(by_ams.omega_boundary_spread.values)
        if spread.any():   # next to a cell whose runs spread: open, taken with its mean all the same
            b.errorbar(by_ams.Delta[spread] ** 2, by_ams.omega_boundary_spread[spread],
                       by_ams.omega_boundary_spread_se[spread], fmt="D", ms=5, color="C4", mfc="none", capsize=2,
                       label="the same, next to a cell whose runs spread")
        # The approach to omega*, magnified: the shift over Delta^2 against ln(1/Delta), constant if the width
        # were Delta^2 alone (docs/results.md: the prefactors' powers of Delta add the logarithm).
        known = np.isfinite(by_ams.omega_boundary.values)
        if known.sum() >= 2:
            ins = b.inset_axes([0.2, 0.67, 0.3, 0.3])
            for which, value, se, mfc in ((known, by_ams.omega_boundary, by_ams.omega_boundary_se, "C4"),
                                          (spread, by_ams.omega_boundary_spread, by_ams.omega_boundary_spread_se, "none")):
                D = by_ams.Delta.values[which]
                ins.errorbar(np.log(1 / D), (value.values[which] - star) / D ** 2, se.values[which] / D ** 2, fmt="D",
                             ms=3, color="C4", mfc=mfc, capsize=1.5)
            ins.set_xlabel("ln(1/$\\Delta$)", fontsize=6, labelpad=1)
            ins.set_ylabel("($\\omega_b - \\omega^*$)/$\\Delta^2$", fontsize=6, labelpad=1)
            ins.tick_params(labelsize=6)
    b.set_xlim(-0.05 * max(D * D for D in small or [1e-3]), None)
    b.set_xlabel(f"noise strength $\\Delta^2$ ($\\Delta$ <= {BOUNDARY_DELTA_MAX:g})")
    b.set_ylabel("rotation rate $\\omega$ of the boundary")
    b.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)   # below: the inset takes the corner
    b.set_title("the phase boundary as $\\Delta \\to 0$", fontsize=9)
    if capture is not None:
        cap = capture.isel(seed=0) if "seed" in capture.dims else capture
        for k, w in enumerate(cap.omega.values):
            d = cap.sel(omega=w)
            ok = (d.capture_probability > 0).values
            P, se, x = d.capture_probability.values[ok], d.capture_probability_se.values[ok], 1 / d.Delta.values[ok] ** 2
            lower = np.minimum(se, 0.999 * P)   # a log axis: clip the bar at the value's 1/1000
            c.errorbar(x, P, [lower, se], fmt="o", color=f"C{k}", ms=4, capsize=2,
                       label=f"splitting, $\\omega$ = {float(w):g}")
            S = float(d.capture_action)
            ref = int(np.argmin(np.abs(S * x - 6.0)))   # the line through the cell nearest S_cap / Delta^2 = 6
            line = P[ref] * np.exp(-S * (x - x[ref]))
            c.plot(x, line, "--", color=f"C{k}", lw=1, label=f"slope $S_{{cap}}$ = {S:.3g} (theory)")
        c.set_yscale("log")
        low, high = c.get_ylim()   # over many decades the log locator also labels a decade beyond the axis
        c.set_yticks([t for t in c.get_yticks() if low <= t <= high])
        c.set_ylim(low, high)
        c.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(5))
        c.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
        c.set_xlabel("$1/\\Delta^2$ (Arrhenius: a straight line of slope $-S_{cap}$)")
        c.set_ylabel("capture probability (± s.e. of the runs)")
        c.legend(fontsize=7, loc="lower left")
        c.set_title("capture below $\\omega_T$: splitting against $S_{cap}$", fontsize=9)
    else:
        c.set_visible(False)
    return fig


@figure("phase_diagram", "phase", "deterministic")
def fig_phase_diagram(data):
    """Issue 12 item 5: (a) the (omega, Delta) plane by f_CF (seeds pooled) with the regime thresholds, the
    deterministic omega_T and the N-avalanche transitions (N at the canonical cf_duration; N = the largest at
    the other cf_durations); (b) f_CF measured and from the renewal model; (c) the transition against the
    run length, measured and from the renewal model."""
    ds, det = data["phase"], data["deterministic"]
    tau = canonical_cf_duration(ds)
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 6), constrained_layout=True)
    f_CF = ds.f_CF_pooled.sel(cf_duration=tau).transpose("Delta", "omega")
    mesh = a.pcolormesh(ds.omega, ds.Delta, f_CF, shading="nearest", cmap="Greys", vmin=0, vmax=1)
    fig.colorbar(mesh, ax=a, label="$f_{CF}$: fraction of time in continuous flow")
    lo, hi = ds.attrs["f_CF_low"], ds.attrs["f_CF_high"]
    if ds.sizes["Delta"] > 1 and ds.sizes["omega"] > 1:
        a.contour(ds.omega, ds.Delta, f_CF, levels=[lo, hi], colors=["C0", "C3"], linewidths=1.2)
    a.plot([], [], "C0-", label=f"$f_{{CF}}$ = {lo:g} (avalanching below)")
    a.plot([], [], "C3-", label=f"$f_{{CF}}$ = {hi:g} (continuous above)")
    if det is not None:
        a.axvline(float(det.omega_T), color="C2", ls=":", lw=1.2, label=f"$\\omega_T$ = {float(det.omega_T):.4f}")
    longest = int(ds.criterion.max())
    frac = avalanching_fraction(ds)
    full = float(ds.run_length.max())
    for k, N in enumerate(ds.criterion.values):
        omega_N = largest_avalanching_omega(frac.sel(cf_duration=tau, criterion=N, run_length=full))
        a.plot(omega_N, ds.Delta, "o-", ms=3, lw=0.9, color=f"C{4 + k}", label=f"N = {N}, $\\tau_{{CF}}$ = {tau:g}")
    for ls, other in zip(("--", "-."), [t for t in ds.cf_duration.values if t != tau]):
        omega_N = largest_avalanching_omega(frac.sel(cf_duration=other, criterion=longest, run_length=full))
        a.plot(omega_N, ds.Delta, ls, color=f"C{4 + ds.sizes['criterion'] - 1}", lw=0.9,
               label=f"N = {longest}, $\\tau_{{CF}}$ = {other:g}")
    settled = ds.omega.where((f_CF > 0.99).all("Delta")).min()   # beyond it, continuous flow at every Delta
    if np.isfinite(float(settled)):
        a.set_xlim(float(ds.omega.min()) - 0.01, min(float(settled) + 0.1, float(ds.omega.max())))
    a.set_yscale("log")
    a.set_ylabel("noise strength $\\Delta$")
    _omega_axis(a, ds)
    a.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    a.set_title(f"runs of {full:g}: half the runs hold $\\geq$ N successive avalanches left of each line", fontsize=8)
    for k, D in enumerate(ds.Delta.values):
        cell = ds.sel(Delta=D, cf_duration=tau)
        b.plot(ds.omega, cell.f_CF_pooled, "o", ms=3, color=f"C{k}", label=f"measured, $\\Delta$ = {D:g}")
        b.plot(ds.omega, cell.renewal_f_CF, "-", color=f"C{k}", lw=1, label="renewal model" if k == 0 else None)
    b.set_ylabel("$f_{CF}$")
    _omega_axis(b, ds)
    b.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    b.set_title(f"renewal model from the measured $p_{{short}}$, $h$ and phase times ($\\tau_{{CF}}$ = {tau:g}):\n"
                f"an identity of the time shares, not a test of the model (docs/results.md)", fontsize=9)
    D = nearest(ds.Delta, 0.05)
    for k, N in enumerate(ds.criterion.values):
        sel = dict(Delta=D, cf_duration=tau, criterion=N)
        measured = largest_avalanching_omega(frac.sel(**sel))
        renewal = largest_avalanching_omega(ds.renewal_avalanching.sel(**sel))
        c.plot(ds.run_length, measured, "o", color=f"C{4 + k}", label=f"N = {N}: measured")
        c.plot(ds.run_length, renewal, "x-", ms=7, color=f"C{4 + k}", lw=1, label="renewal model" if k == 0 else None)
    if det is not None:
        c.axhline(float(det.omega_T), color="C2", ls=":", lw=1.2)
    c.set_xscale("log")
    _plain_log_ticks(c.xaxis, ds.run_length.values)
    c.set_xlabel(f"run length [{TIME}]")
    c.set_ylabel("transition: largest $\\omega$ with half the runs avalanching")
    c.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    c.set_title(f"$\\Delta$ = {D:g}, $\\tau_{{CF}}$ = {tau:g}", fontsize=9)
    return fig


@figure("criterion", "fig3", per=("Delta",))
def fig_criterion(data):
    """How the noisy transition point moves with the avalanching criterion."""
    ds = data["fig3"]
    D = first_noisy_Delta(ds)
    cell = ds.sel(Delta=D)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    crits = sorted({25, 50, 100, int(ds.attrs["avalanche_criterion"])})
    points = []
    for N in crits:
        frac = avalanching(cell, N).mean("seed")
        a.plot(ds.omega, frac, ".-", ms=3, label=f"N = {N}")
        points.append(float(transition_by_criterion(cell, N)))
    a.axhline(0.5, color="0.6", lw=0.8)
    a.set_ylabel("fraction of seeds with $\\geq N$ successive avalanches")
    _omega_axis(a, ds)
    a.legend(fontsize=8)
    a.set_title(f"$\\Delta$ = {D:g}; 'successive': no flowing phase longer than {ds.attrs['cf_duration']:g} {TIME}",
                fontsize=8)
    # The transition lies between the omega found and the next one of the sweep: drawn as that interval.
    # At the sweep's last omega it is only a lower bound (a triangle up), below the first none is found.
    omegas = np.sort(ds.omega.values)
    for N, w in zip(crits, points):
        if not np.isfinite(w):
            b.plot([N], [omegas[0]], "kv", ms=7)
            continue
        above = omegas[omegas > w + 1e-12]
        if above.size:
            b.errorbar([N], [w], yerr=[[0.0], [above[0] - w]], fmt="ko", capsize=3)
        else:
            b.plot([N], [w], "k^", ms=7)
    b.plot(crits, points, "k-", lw=0.8)
    b.text(0.02, 0.02, "bar: up to the next omega of the sweep; $\\blacktriangle$: at its last omega (a lower bound); "
                       "$\\blacktriangledown$: below its first", transform=b.transAxes, fontsize=6, va="bottom")
    b.set_xscale("log")
    _plain_log_ticks(b.xaxis, crits)
    b.set_xlabel("criterion N (successive avalanches)")
    b.set_ylabel("transition: largest $\\omega$ with half the seeds avalanching")
    b.set_title(f"measured time {ds.attrs['measured_time']:g} {TIME} per path", fontsize=8)
    return fig


@figure("trajectories", "fig3", wants=lambda spec: bool(spec.output is not None and spec.output.trajectories))
def fig_trajectories(data):
    """The trajectories a spec asked for: phi(t) and v(t)."""
    ds = data["fig3"]
    if "traj_t" not in ds:
        return None
    n = ds.sizes["trajectory"]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n), constrained_layout=True, squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        tr = ds.isel(trajectory=k)
        ax.plot(tr.traj_t, tr.traj_phi, "k-", lw=0.8, label="$\\varphi$ [rad]")
        ax.axhline(float(ds.phi_s), color="0.6", ls="--", lw=0.7)
        ax2 = ax.twinx()
        ax2.plot(tr.traj_t, tr.traj_v, "C1-", lw=0.6, label="v")
        ax2.set_ylabel(f"$v$ [{VELOCITY}]", color="C1")
        ax.set_ylabel("$\\varphi$ [rad]")
        ax.set_title(f"$\\omega$ = {float(tr.traj_omega):g}, $\\Delta$ = {float(tr.traj_Delta):g}, "
                     f"seed {int(tr.traj_seed)}", fontsize=8)
    axes[-1, 0].set_xlabel(f"time [{TIME}]")
    return fig


@figure("fig4", "ramp", "deterministic")
def fig4(data):
    """Hysteresis ramps: omega up then down, with and without noise; measured width."""
    ramp, det = data["ramp"], data["deterministic"]
    if "time_per_step" in ramp.dims:   # a ramp-rate sweep: show its slowest ramp
        ramp = ramp.isel(time_per_step=-1)
    omega_T = float(det.omega_T) if det is not None else math.nan
    Deltas = list(ramp.Delta.values)
    width, width_se, sw = hysteresis_width(ramp)
    tau = float(ramp.time_per_step)
    fig, axes = plt.subplots(2, len(Deltas), figsize=(5 * len(Deltas), 6.5), constrained_layout=True,
                             squeeze=False, sharex=True)
    for j, D in enumerate(Deltas):
        cell = ramp.sel(Delta=D)
        top, bottom = axes[0, j], axes[1, j]
        for direction, style in (("up", "C3-"), ("down", "C0-")):
            c = cell.sel(direction=direction)
            m, se = seed_mean(c.phi_mean)
            _band(top, ramp.omega, m, se, style, f"$\\langle\\varphi\\rangle$ {direction}", lw=1)
            m, se = seed_mean(c.n_avalanches / float(tau))
            _band(bottom, ramp.omega, m, se, style, f"avalanches per unit time, {direction}", lw=1)
        if det is not None:
            shown = det.omega <= float(ramp.omega.max())
            top.plot(det.omega.where(shown), det.phi_CF.where(shown), "k:", lw=0.8, label="$\\varphi_{CF}$")
        w, e = float(width.sel(Delta=D)), float(width_se.sel(Delta=D))
        up = sw.sel(Delta=D, direction="up")
        if np.isfinite(w):
            text = f"width {w:.4f} $\\pm$ {e if np.isfinite(e) else 0:.4f}"
        else:
            text = (f"down ramp never avalanches: width > {float(up.mean()) - float(ramp.omega.min()):.3f}")
        top.set_title(f"$\\Delta$ = {D:g}: {text}", fontsize=9)
        for ax in (top, bottom):
            _mark_omega_T(ax, omega_T, label=ax is top)
            ax.legend(fontsize=7)
        top.set_xlim(float(ramp.omega.min()) - 0.01, float(ramp.omega.max()) + 0.01)
        top.set_ylabel("$\\langle\\varphi\\rangle$ per step [rad]")
        bottom.set_ylabel(f"stop rate [{RATE}]")
        _omega_axis(bottom, ramp)
    fig.suptitle(f"Ramps: {tau:g} time units per step of {ramp.attrs['omega_step']:.4g}, "
                 f"{ramp.sizes['seed']} seeds; mean $\\pm$ s.e.", fontsize=9)
    return fig


@figure("hysteresis_map", "hysteresis", "phase")
def fig_hysteresis_map(data):
    """Issue 22: (a) the loop area of f_CF against the ramp rate per Delta, measured and from the two-state master
    equation, the regime where the latter must fail shaded; (b, c) the windowed f_CF up and down at one Delta, at
    a slow and a fast ramp, beside the prediction."""
    from .analysis import loop_area, ramp_prediction, renewal_ramp

    hy, phase = data["hysteresis"], data.get("phase")
    pred = ramp_prediction(hy, phase) if phase is not None else None
    renewal = renewal_ramp(hy, phase) if phase is not None else None
    area, area_se = loop_area(hy, "f_CF")
    eps = np.sort(hy.epsilon.values)
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    # The master equation needs the phases to relax within a window: a ramp that crosses the window in less than
    # one relaxation time 2/gamma (at the window's middle omega of the range) is beyond it.
    p = params_of(hy)
    middle = 0.5 * (float(hy.attrs["omega_low"]) + float(hy.attrs["omega_high"]))
    fast = float(hy.attrs["window_width"]) * p.linearised(middle)[0] / 2.0
    a.axvspan(fast, eps.max() * 2, color="0.92", zorder=0)
    a.annotate("ramp crosses a window\nfaster than $2/\\gamma$", (fast, 0.62), xycoords=("data", "axes fraction"),
               fontsize=7, xytext=(3, 0), textcoords="offset points")
    for k, D in enumerate(hy.Delta.values):
        y, e = -area.sel(Delta=D, epsilon=eps).values, area_se.sel(Delta=D, epsilon=eps).values
        label = "$\\Delta$ = 0 (noiseless loop)" if D == 0 else f"$\\Delta$ = {D:g}"
        a.errorbar(eps, y, e, fmt="o" if D > 0 else "s", color="k" if D == 0 else f"C{k}", ms=5, capsize=2,
                   label=label + ", measured")
        if pred is not None and D > 0 and np.isclose(pred.Delta.values, D).any():
            q = pred.sel(Delta=D, method="nearest").sel(epsilon=eps)
            m, s_ = -q.loop_area_f_CF_predicted.values, q.loop_area_f_CF_predicted_se.values
            a.plot(eps, m, "--", color=f"C{k}", lw=1)
            a.fill_between(eps, m - s_, m + s_, color=f"C{k}", alpha=0.2, lw=0)
            r = renewal.sel(Delta=D, method="nearest").sel(epsilon=eps)
            a.plot(eps, -r.loop_area_f_CF_renewal.values, ":", color=f"C{k}", lw=1.2)
    a.plot([], [], "--", color="0.4", lw=1, label="master equation (phase study's rates, ± propagated)")
    a.plot([], [], ":", color="0.4", lw=1.2, label="renewal picture along the ramp (same rates)")
    a.axhline(0.0, color="0.5", lw=0.6)
    a.set_xscale("log")
    a.set_xlim(eps.min() / 1.5, eps.max() * 1.5)
    a.set_xlabel(f"ramp rate $\\epsilon = |d\\omega/dt|$ ({RATE} per {TIME})")
    a.set_ylabel("loop area $-A = \\int (f_{CF}^{down} - f_{CF}^{up})\\, d\\omega$ (± s.e. over seeds)")
    a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)   # below: data fill the axes
    a.set_title("hysteresis loop of $f_{CF}$ against the ramp rate", fontsize=9)
    D = max(noisy_Deltas(hy)) if noisy_Deltas(hy) else float(hy.Delta.values[0])
    for ax, e in ((b, eps.min()), (c, eps.max())):
        d = hy.sel(Delta=D, epsilon=e)
        for direction, color in (("up", "C3"), ("down", "C0")):
            f = d.f_CF.sel(direction=direction)
            m, s_ = seed_mean(f)
            ax.errorbar(d.omega, m, s_, fmt="o", ms=3, color=color, capsize=1.5, label=f"{direction}, measured")
            if pred is not None and np.isclose(pred.Delta.values, D).any():
                q = pred.f_CF_predicted.sel(Delta=D, method="nearest").sel(epsilon=e, direction=direction)
                ax.plot(pred.omega, q, "-", color=color, lw=1, label=f"{direction}, master equation")
                r = renewal.f_CF_renewal.sel(Delta=D, method="nearest").sel(epsilon=e, direction=direction)
                ax.plot(renewal.omega, r, ":", color=color, lw=1.2, label=f"{direction}, renewal picture")
        ax.set_xlabel("rotation rate $\\omega$ (the window's middle)")
        ax.set_ylabel("$f_{CF}$ in the window (± s.e. over seeds)")
        ax.set_ylim(-0.03, 1.03)
        ax.legend(fontsize=7, loc="upper left")
        ax.set_title(f"$\\Delta$ = {D:g}, $\\epsilon$ = {e:g}", fontsize=9)
    return fig


@figure("ramp_rate", "ramp_rate", "deterministic", requires=("time_per_step",))
def fig_ramp_rate(data):
    """The deterministic up-ramp switching point against the ramp's slowness."""
    rr, det = data["ramp_rate"], data["deterministic"]
    omega_T = float(det.omega_T) if det is not None else math.nan
    up = switch_point(rr.sel(Delta=0.0).isel(seed=0).sel(direction="up"))
    dw = float(rr.attrs["omega_step"])
    step = dw  # the switch is resolved to one ramp step
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    ax.errorbar(rr.time_per_step, up + step / 2, yerr=step / 2, fmt="ko-", ms=4, capsize=2,
                label="last up-ramp step with a stop (+ half a step)")
    if math.isfinite(omega_T):
        ax.axhline(omega_T, color="C3", ls="--", label=f"$\\omega_T$ = {omega_T:.6f}")
    ax.set_xscale("log")
    ax.set_xlabel(f"time per step of $\\Delta\\omega$ = {dw:g}  (ramp rate = $\\Delta\\omega$ / time)")
    ax.set_ylabel("up-ramp switching point $\\omega$")
    ax.legend(fontsize=8)
    ax.set_title("$\\Delta$ = 0: up-ramp switching point against the time per ramp step\n"
                 "(limited by the step height and by the O(dt) error of the first-order kernel)", fontsize=8)
    return fig


@figure("omega_T_scheme", "omega_T_scheme", "omega_T_delta")
def fig_omega_T_scheme(data):
    """omega_T against the step for each deterministic scheme: which one gives the paper's 0.35, and where;
    beside explicit Euler, the exact omega_T(delta) at the delta whose damping matches Euler's
    (theory.euler_omega_T, from the omega_T_delta dataset when there is one)."""
    ds, exact = data["omega_T_scheme"], data.get("omega_T_delta")
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    for k, scheme in enumerate(ds.scheme.values):
        w = ds.omega_T.sel(scheme=scheme)
        ax.plot(ds.dt, w, "o-", color=f"C{k}", ms=4, label=SCHEMES.get(str(scheme), str(scheme)))
        if scheme == "euler" and exact is not None and "delta" in exact.dims:
            p = params_of(ds)
            mapped = [theory.euler_omega_T(p, float(dt), exact.delta.values, exact.omega_T.values) for dt in ds.dt.values]
            ax.plot(ds.dt, mapped, "--", color=f"C{k}", lw=1.2,
                    label="exact flow at $\\delta_{eff} = \\delta\\,(1 - k\\,dt/\\gamma)$ (Euler's damping)")
        at = crossing(ds.dt.values, w.values, PAPER_OMEGA_T, log_x=True)
        if at is not None:
            ax.axvline(at, color=f"C{k}", ls=":", lw=0.8)
            ax.annotate(f"dt $\\approx$ {at:.3f}", (at, PAPER_OMEGA_T), xytext=(4, -14), textcoords="offset points",
                        fontsize=8, color=f"C{k}")
    ax.axhline(PAPER_OMEGA_T, color="0.4", ls="--", lw=0.8, label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
    ax.set_xscale("log")
    ax.set_xlabel(f"time step $dt$ [{TIME}]")
    ax.set_ylabel(f"transition rotation rate $\\omega_T$ [{RATE}]")
    ax.legend(fontsize=8)
    ax.set_title(f"$\\omega_T$ of each integrator against its step; {_params_text(ds)}", fontsize=9)
    return fig


NOISE = {"langevin": "$\\langle\\zeta\\zeta\\rangle = \\Delta^2\\delta(t-t')$",
         "per_step": "$\\zeta \\sim N(0, \\Delta^2)$ per step: $\\Delta\\sqrt{dt}$"}


@figure("readings", "readings", along=("delta",), per=("Delta",))
def fig_readings(data):
    """Issue 20, item 3: per (delta, scheme at its step), f_CF against omega for each noise convention, the
    N-avalanche transitions, the scheme's deterministic omega_T and the paper's 0.35: which reading puts a
    narrow noisy transition slightly above an omega_T of 0.35?"""
    ds = data["readings"]
    ds = ds.isel(Delta=0) if "Delta" in ds.dims else ds
    deltas = ds.delta.values if "delta" in ds.dims else [float(ds.delta)]
    fig, axes = plt.subplots(len(deltas), ds.sizes["scheme"], figsize=(5.2 * ds.sizes["scheme"], 3.6 * len(deltas)),
                             constrained_layout=True, squeeze=False, sharex=True, sharey=True)
    N = int(ds.criterion.max())
    for r, delta in enumerate(deltas):
        for c, scheme in enumerate(ds.scheme.values):
            ax, cell = axes[r, c], ds.sel(scheme=scheme, **({"delta": delta} if "delta" in ds.dims else {}))
            ax.axvspan(PAPER_OMEGA_T - 0.005, PAPER_OMEGA_T + 0.005, color="0.85", lw=0,
                       label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
            omega_T = float(cell.omega_T)
            if math.isfinite(omega_T):
                ax.axvline(omega_T, color="k", ls=":", lw=1.2, label="$\\omega_T$ of the scheme at its step")
            for k, noise in enumerate(ds.noise.values):
                one = cell.sel(noise=noise)
                ax.plot(ds.omega, one.f_CF, "o-", ms=3, lw=1, color=f"C{k}", label=f"$f_{{CF}}$, {NOISE.get(str(noise), noise)}")
                at = float(one.transition.sel(criterion=N))
                if math.isfinite(at):
                    ax.plot([at], [1.06], "v", ms=7, color=f"C{k}",
                            label=f"N = {N} transition" if k == 0 else None)
            ax.set_ylim(-0.02, 1.1)
            ax.set_title(f"$\\delta$ = {delta:g}, {SCHEMES.get(str(scheme), scheme)}, dt = {float(cell.dt):g}: "
                         f"$\\omega_T$ = {omega_T:.3f}", fontsize=8)
            if r == len(deltas) - 1:
                _omega_axis(ax, ds)
            if c == 0:
                ax.set_ylabel("$f_{CF}$: time in continuous flow")
    axes[0, 0].legend(fontsize=7, loc="center right")
    fig.suptitle(f"The readings of the paper's 0.35 at $\\Delta$ = {float(ds.Delta):g} ({ds.sizes['seed']} seeds of "
                 f"{ds.attrs['measured_time']:g}; triangles: the largest $\\omega$ where half the seeds hold "
                 f"{N} successive avalanches)", fontsize=9)
    return fig


@figure("ramp_continuous", "ramp_continuous")
def fig_ramp_continuous(data):
    """The continuous deterministic up-ramp: omega_T minus the switching point against the ramp rate."""
    ds = data["ramp_continuous"]
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    ax.loglog(ds.epsilon, ds.gap, "ko", ms=5, label="$\\omega_T$ - switching point (RK4, continuous ramp)")
    power = ds.gap.attrs.get("fitted_power")
    if power is not None:
        e = ds.epsilon.values
        slope, intercept = np.polyfit(np.log(e), np.log(ds.gap.values), 1)
        ax.loglog(e, np.exp(intercept) * e ** slope, "C3-", lw=0.9, label=f"fit: $\\propto \\epsilon^{{{power:.2f}}}$")
    ax.set_xlabel("ramp rate $\\epsilon = d\\omega/dt$ [$ga$]")
    ax.set_ylabel("$\\omega_T$ - switching point")
    ax.legend(fontsize=8)
    ax.set_title(f"$\\omega(t) = {ds.attrs['omega0']:g} + \\epsilon t$, $\\Delta$ = 0; $\\omega_T$ = "
                 f"{float(ds.omega_T):.6f}", fontsize=9)
    return fig


# ------------------------------------------------------------------------ accuracy study

def _work_precision(ax, ds, method, names, wall, style, label_suffix=""):
    """Error against kernel time for one method, one line per observable, with the fitted order."""
    i = list(ds.scheme.values).index(method)
    for k, name in enumerate(names):
        err = ds[f"error_{name}"].values[i]
        ok = np.isfinite(err) & (err > 0)
        if not ok.any():
            continue
        order = ds[f"error_{name}"].attrs.get(f"observed_order_{method}")
        label = f"{OBSERVABLES.get(name, name)}{label_suffix}" + (f" (order {order:.2f})" if order is not None
                                                                   else " (unresolved)")
        se = ds[f"stderr_{name}"].values[i] if f"stderr_{name}" in ds else None
        x, y = ds[wall].values[i][ok], err[ok]
        yerr = None
        if se is not None:
            # On a log axis a bar down to zero or below is no bar: it is clipped at a tenth of the error,
            # and the clipped ones are marked (a triangle pointing down): consistent with zero there.
            lower = np.minimum(se[ok], 0.9 * y)
            yerr = np.vstack([lower, se[ok]])
            clipped = se[ok] >= 0.9 * y
            ax.plot(x[clipped], (y - lower)[clipped], "v", color=f"C{k}", ms=4)
        ax.errorbar(x, y, yerr=yerr, fmt=style, color=f"C{k}", ms=4, capsize=2, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    lo, hi = ax.get_xlim()   # whole decades, so that at least two are labelled
    ax.set_xlim(10 ** math.floor(math.log10(lo)), 10 ** math.ceil(math.log10(hi)))
    ax.set_xlabel("kernel time [s]")
    ax.set_ylabel("error")
    ax.grid(True, which="major", lw=0.3)


def _reference_text(note: str) -> str:
    """The accuracy study's note on its RK4 reference ("kernels.avalanche, omega=0.15, reference dt=0.00025, ...")
    in words and symbols."""
    import re

    omega, dt = re.search(r"omega=([0-9.eE+-]+)", note), re.search(r"reference dt=([0-9.eE+-]+)", note)
    if omega is None or dt is None:
        return "errors against a finer-step reference"
    return f"errors at $\\omega$ = {float(omega.group(1)):g} against a reference at $dt$ = {float(dt.group(1)):g}"


@figure("accuracy", "accuracy")
def fig_accuracy(data):
    """Work-precision diagrams: error against run time for every integrator, with observed orders."""
    ds = data["accuracy"]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
    _work_precision(a, ds, "rk4", ("T_av", "phi_r", "phi_max", "phi_min"), "wall_time", "o-")
    a.set_xlabel("kernel time per avalanche [s]")
    a.set_title(f"(a) deterministic RK4 with event location:\n{_reference_text(ds.attrs.get('rk4', ''))}", fontsize=8)
    stops = ("stop_time", "stop_probability", "stop_rate", "phi_mean")
    _work_precision(b, ds, "siem", stops, "wall_time", "o-")
    _work_precision(b, ds, "siem_nobridge", stops, "wall_time", "s--", " no bridge")
    b.set_xlabel("kernel time of the stop ensemble [s]")
    b.set_title("(b) noisy kernel: first stop from $(v_0, \\varphi_d)$, weak errors $\\pm$ s.e. ($\\triangledown$: "
                "bar clipped)\nBrownian-bridge stops (solid), without the bridge (dashed)", fontsize=8)
    _work_precision(c, ds, "siem", ("phi_strong", "v_strong", "phi_var"), "wall_time_flow", "o-")
    c.set_xlabel("kernel time of the continuous-flow ensemble [s]")
    c.set_title("(c) noisy kernel in continuous flow: strong errors on a shared Brownian path;\n"
                "var $\\varphi$: relative error against the Ornstein-Uhlenbeck variance", fontsize=8)
    for ax in (a, b, c):
        ax.legend(fontsize=7)
    return fig
