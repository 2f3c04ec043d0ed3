"""Figure stages: read datasets from results/, write PNGs to results/figures/. No simulation, no numba.

Each figure is registered with the datasets it reads; `make` regenerates a figure when it is
missing or older than one of them.
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import store  # noqa: E402

PAPER_OMEGA_T = 0.35   # quoted in the caption of the paper's Fig. 2
FIGURES = {}           # name -> (dataset names, function(datasets, path))


def figure(name, *inputs):
    def register(fn):
        FIGURES[name] = (inputs, fn)
        return fn
    return register


def _label(da):
    units = da.attrs.get("units", "")
    return da.attrs.get("long_name", da.name) + ("" if units in ("", "1") else f" [{units}]")


def _omega_axis(ax, ds):
    ax.set_xlabel(f"rotation rate $\\omega$ [{ds.omega.attrs.get('units', '1')}, units of $\\sqrt{{ga}}$]")


def _mark_omega_T(ax, omega_T, label=True):
    if math.isfinite(omega_T):
        ax.axvline(omega_T, color="0.4", ls=":", lw=1)
        if label:
            ax.annotate(f"$\\omega_T$ = {omega_T:.6f}", (omega_T, 0.97), xycoords=("data", "axes fraction"),
                        ha="left", va="top", fontsize=8, xytext=(3, 0), textcoords="offset points")


def _params_text(ds):
    keys = [k for k in ("phi_s", "phi_d", "delta", "Omega0sq_resolved") if k in ds.attrs]
    return ", ".join(f"{k.replace('_resolved', '')}={float(ds.attrs[k]):.4g}" for k in keys)


@figure("fig1", "deterministic")
def fig1(data, path):
    """Paper Fig. 1: (a) T_av, T_rpr, T against omega; (b) phi_r against omega."""
    ds = data["deterministic"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for name, style in (("T", "k-"), ("T_av", "C0--"), ("T_rpr", "C1-.")):
        a.plot(ds.omega, ds[name], style, label={"T": "$T = T_{av} + T_{rpr}$", "T_av": "$T_{av}$",
                                                 "T_rpr": "$T_{rpr}$"}[name])
    a.set_yscale("log")
    a.set_ylabel("duration [units of $1/\\sqrt{ga}$]")
    a.legend()
    a.set_title("(a) durations of the stick-slip cycle")
    b.plot(ds.omega, ds.phi_r, "C3-", label="$\\varphi_r$")
    b.axhline(ds.attrs["phi_s"], color="0.5", lw=0.8, ls="--", label="$\\varphi_s$")
    b.axhline(ds.attrs["phi_d"], color="0.5", lw=0.8, ls=":", label="$\\varphi_d$")
    b.set_ylabel("minimum angle of repose $\\varphi_r$ [rad]")
    b.legend()
    b.set_title("(b) minimum angle of repose")
    for ax in (a, b):
        _omega_axis(ax, ds)
        _mark_omega_T(ax, ds.attrs["omega_T"], label=ax is b)
    fig.suptitle(f"Deterministic stick-slip, {_params_text(ds)}", fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)


@figure("fig2", "deterministic")
def fig2(data, path):
    """Paper Fig. 2: phi_max, phi_min and phi_CF against omega, omega_T marked."""
    ds = data["deterministic"]
    omega_T = ds.attrs["omega_T"]
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    ax.plot(ds.omega, ds.phi_max, "C3-", label="$\\varphi_{max}$")
    ax.plot(ds.omega, ds.phi_min, "C0-", label="$\\varphi_{min}$")
    above = ds.omega >= omega_T
    ax.plot(ds.omega.where(above), ds.phi_CF.where(above), "k-", label="$\\varphi_{CF}$, Eq. (6)")
    ax.plot(ds.omega.where(~above), ds.phi_CF.where(~above), "k:", lw=1,
            label="$\\varphi_{CF}$ below $\\omega_T$ (coexists with stick-slip)")
    ax.axhline(ds.attrs["phi_s"], color="0.6", lw=0.8, ls="--", label="$\\varphi_s$")
    _mark_omega_T(ax, omega_T)
    ax.axvline(PAPER_OMEGA_T, color="C2", ls="--", lw=0.8, label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
    ax.set_ylabel("inclination $\\varphi$ [rad]")
    _omega_axis(ax, ds)
    ax.legend(fontsize=8)
    ax.set_title(f"Extremes of the inclination, {_params_text(ds)}", fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)


@figure("omega_T_delta", "omega_T_delta")
def fig_omega_T_delta(data, path):
    """omega_T against the friction nonlinearity delta: which delta the paper's omega_T needs."""
    ds = data["omega_T_delta"]
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    ax.plot(ds.delta, ds.omega_T, "k.-", label="$\\omega_T(\\delta)$, root of $v_{min}(\\omega)$")
    ax.axhline(PAPER_OMEGA_T, color="C2", ls="--", lw=0.8, label=f"paper's $\\omega_T \\simeq$ {PAPER_OMEGA_T}")
    crossing = _interp_crossing(ds.delta.values, ds.omega_T.values, PAPER_OMEGA_T)
    if crossing is not None:
        ax.axvline(crossing, color="C2", ls=":", lw=0.8)
        ax.annotate(f"$\\delta \\approx$ {crossing:.4f}", (crossing, PAPER_OMEGA_T), xytext=(5, 8),
                    textcoords="offset points", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("friction nonlinearity $\\delta$ [1]")
    ax.set_ylabel("transition rotation rate $\\omega_T$ [1]")
    ax.legend(fontsize=8)
    ax.set_title(f"phi_s={ds.attrs['phi_s']:.4g}, phi_d={ds.attrs['phi_d']:.4g}, Omega0sq=1/cos(phi_d)",
                 fontsize=9)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _interp_crossing(x, y, level):
    """x where y (monotone in the bracket) crosses level, by linear interpolation in log x."""
    s = np.sign(y - level)
    idx = np.nonzero(s[:-1] * s[1:] <= 0)[0]
    if not idx.size:
        return None
    i = idx[0]
    lx = np.log(x[i]) + (level - y[i]) * (np.log(x[i + 1]) - np.log(x[i])) / (y[i + 1] - y[i])
    return float(np.exp(lx))


def make(results: Path, names=None, only_stale=True) -> list[Path]:
    """Write the named figures (default: all whose datasets exist). Returns the paths written."""
    from .cli import UsageError

    results = Path(results)
    outdir = results / "figures"
    selected = names or list(FIGURES)
    unknown = [n for n in selected if n not in FIGURES]
    if unknown:
        raise UsageError(f"unknown figure {unknown[0]!r} (known: {', '.join(FIGURES)})")
    written = []
    for name in selected:
        inputs, fn = FIGURES[name]
        paths = [results / f"{d}.nc" for d in inputs]
        missing = [p for p in paths if not p.exists()]
        if missing:
            if names:
                raise UsageError(f"figure {name} needs {missing[0]}: run its spec first (drumflow make)")
            continue
        out = outdir / f"{name}.png"
        if only_stale and out.exists() and all(out.stat().st_mtime >= p.stat().st_mtime for p in paths):
            continue
        outdir.mkdir(parents=True, exist_ok=True)
        fn({d: store.read(p) for d, p in zip(inputs, paths)}, out)
        written.append(out)
    return written
