"""Observables derived from kernel output: regimes, the transition omega_T, periods.

Pure numpy (and a labelled array's own methods): small functions a study driver composes (find the
bracket, solve for the root, a crossing, a mean over seeds).
"""
from __future__ import annotations

import math

import numpy as np

REGIME_FLAGS = {"avalanching": 0, "continuous": 1}


def rigid_rotation_time(phi_s, phi_r, omega):
    """T_rpr = (phi_s - phi_r)/omega: the pile rotates rigidly from phi_r back to phi_s."""
    return (phi_s - phi_r) / omega


def sign_change_brackets(x, y):
    """Consecutive pairs (x[i], x[i+1]) where y changes sign (zeros included at the left end)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    idx = np.nonzero(np.sign(y[:-1]) * np.sign(y[1:]) <= 0)[0]
    return [(x[i], x[i + 1]) for i in idx]


def find_root(fun, a, b, fa=None, fb=None, xtol=1e-12, maxiter=200):
    """Root of fun in [a, b] (fun(a) fun(b) <= 0) by the Illinois method.

    Returns (root, iterations). Bracketing, so it converges whatever fun's curvature;
    superlinear near a simple root.
    """
    fa = fun(a) if fa is None else fa
    fb = fun(b) if fb is None else fb
    if fa == 0.0:
        return a, 0
    if fb == 0.0:
        return b, 0
    if fa * fb > 0:
        raise ValueError(f"root not bracketed: f({a})={fa}, f({b})={fb}")
    for it in range(1, maxiter + 1):
        c = b - fb * (b - a) / (fb - fa)
        if not (min(a, b) < c < max(a, b)):  # round-off at the end of a converged bracket
            c = 0.5 * (a + b)
        fc = fun(c)
        if fc == 0.0:
            return c, it
        if fc * fb < 0:
            a, fa = b, fb
        else:
            fa *= 0.5
        b, fb = c, fc
        if abs(b - a) <= xtol:
            return b, it
    raise RuntimeError(f"no convergence in {maxiter} iterations, bracket [{a}, {b}]")


def transition_point(criterion, omega, values, omega_max=1e3, xtol=1e-12):
    """omega_T: the root of the smooth criterion v_min(omega) (v_min < 0: avalanches stop).

    `values` are the criterion on the sweep grid `omega`; the bracket comes from their sign
    change, or, if the sweep does not contain the transition, from doubling the upper end
    towards omega_max. Returns NaN when there is none (e.g. delta = 0: the avalanche always stops).
    """
    brackets = sign_change_brackets(omega, values)
    if brackets:
        a, b = brackets[0]
        return find_root(criterion, a, b, xtol=xtol)[0]
    finite = np.isfinite(values)
    if not finite.any():
        return math.nan
    if np.all(np.asarray(values)[finite] > 0):
        a = float(np.min(np.asarray(omega)[finite]))
        fa = criterion(a)
        while fa > 0 and a > 1e-6:
            b, a = a, a / 2
            fa = criterion(a)
        if fa > 0:
            return math.nan
        return find_root(criterion, a, 2 * a, fa=fa, xtol=xtol)[0]
    b = float(np.max(np.asarray(omega)[finite]))
    fb = criterion(b)
    while fb < 0 and b < omega_max:
        a, b = b, 2 * b
        fb = criterion(b)
    if fb < 0:
        return math.nan
    return find_root(criterion, b / 2, b, fb=fb, xtol=xtol)[0]


def observed_order(dt, error, floor=0.0):
    """Slope of log(error) against log(dt), fitted where the error is resolved (error > floor); NaN if < 2.

    floor is a number or one per step: round-off for a deterministic error, twice the standard
    error for a statistical one.
    """
    dt, error = np.asarray(dt, float), np.asarray(error, float)
    ok = np.isfinite(error) & (error > np.asarray(floor, float))
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(dt[ok]), np.log(error[ok]), 1)[0])


def seed_mean(da):
    """(mean, standard error) of a DataArray over its dimension "seed" and its standard error, NaN-aware: a seed without a value (no extremes) is left out."""
    n = da.notnull().sum("seed")
    mean = da.mean("seed")
    se = da.std("seed", ddof=1) / np.sqrt(n.where(n > 1))
    return mean, se


def crossing(x, y, level, log_x=False) -> float | None:
    """x where y first crosses `level`, by linear interpolation (in log x if asked); None without a crossing."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    s = np.sign(y - level)
    idx = np.nonzero(s[:-1] * s[1:] <= 0)[0]
    if not idx.size:
        return None
    i = idx[0]
    u = np.log(x) if log_x else x
    ux = u[i] + (level - y[i]) * (u[i + 1] - u[i]) / (y[i + 1] - y[i])
    return float(np.exp(ux) if log_x else ux)
