"""The Freidlin-Wentzell shootings of theory.escape_action and theory.capture_action, as numba loops.

Each integrates a family of zero-energy trajectories of H = p_v (f + p_v / 2) + p_phi (omega - v) by RK4 in
lockstep (the steps outside, the family inside, as the numpy version did, since a shot's stopping rule reads
the whole family's best action so far) and returns each member's action where it meets its target. The
arithmetic is theory's numpy expressions written out in the same order, without contraction into FMAs, so
the actions are the same bits; numpy's per-step overhead on arrays of a few hundred made each omega cost
6-9 s of one core, holding the GIL.
"""
from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit

from .jitcache import track_sources

JIT = dict(cache=True, nogil=True)


@njit(inline="always", **JIT)
def _drift(v, phi, tan_phi_d, dOm):
    """f, df/dv, df/dphi of Eq. (4) with chi = 1 (theory's rhs, term by term)."""
    s, c = math.sin(phi), math.cos(phi)
    f = s - c * (tan_phi_d + dOm * v * v)
    return f, -2.0 * dOm * v * c, c + s * (tan_phi_d + dOm * v * v)


@njit(inline="always", **JIT)
def _escape_rhs(v, phi, pv, pphi, args):
    omega, gamma, k, phi_CF, tan_phi_d, dOm, linear = args
    if linear:
        f, f_v, f_phi = -gamma * (v - omega) + k * (phi - phi_CF), -gamma, k
    else:
        f, f_v, f_phi = _drift(v, phi, tan_phi_d, dOm)
    dv, dphi = f + pv, omega - v
    return dv, dphi, -(f_v * pv - pphi), -f_phi * pv, pv * dv + pphi * dphi


@njit(inline="always", **JIT)
def _capture_rhs(v, phi, pv, pphi, args):
    omega, tan_phi_d, dOm = args
    f, f_v, f_phi = _drift(v, phi, tan_phi_d, dOm)
    return f + pv, omega - v, -(f_v * pv - pphi), -f_phi * pv, 0.5 * pv * pv


@njit(inline="always", **JIT)
def _rk4_step(rhs, x, j, h, args):
    """One RK4 step, in place, of member j of the family x (5, n) of (v, phi, p_v, p_phi, S): rhs(v, phi,
    p_v, p_phi, args) gives all five derivatives, so that the action rides along (theory._rk4's arithmetic).
    Returns the member's v and S before the step."""
    half, sixth = 0.5 * h, h / 6
    v, phi, pv, pphi, S = x[0, j], x[1, j], x[2, j], x[3, j], x[4, j]
    a = rhs(v, phi, pv, pphi, args)
    b = rhs(v + half * a[0], phi + half * a[1], pv + half * a[2], pphi + half * a[3], args)
    c = rhs(v + half * b[0], phi + half * b[1], pv + half * b[2], pphi + half * b[3], args)
    d = rhs(v + h * c[0], phi + h * c[1], pv + h * c[2], pphi + h * c[3], args)
    x[0, j] = v + sixth * (a[0] + 2 * b[0] + 2 * c[0] + d[0])
    x[1, j] = phi + sixth * (a[1] + 2 * b[1] + 2 * c[1] + d[1])
    x[2, j] = pv + sixth * (a[2] + 2 * b[2] + 2 * c[2] + d[2])
    x[3, j] = pphi + sixth * (a[3] + 2 * b[3] + 2 * c[3] + d[3])
    x[4, j] = S + sixth * (a[4] + 2 * b[4] + 2 * c[4] + d[4])
    return v, S


@njit(**JIT)
def escape_shots(theta, omega, gamma, k, phi_CF, tan_phi_d, dOm, linear, eps, h, n_steps):
    """The action of each trajectory started at angle theta on the ellipse U = eps^2 about the focus, where it
    crosses v = 0 (linear in the last step), inf where it does not within n_steps (theory.escape_action)."""
    n = theta.shape[0]
    x = np.empty((5, n))
    best = np.full(n, np.inf)
    alive = np.ones(n, np.bool_)
    for j in range(n):
        u0, y0 = eps * math.cos(theta[j]) / math.sqrt(gamma), eps * math.sin(theta[j]) / math.sqrt(gamma * k)
        x[0, j], x[1, j], x[2, j], x[3, j], x[4, j] = omega + u0, phi_CF + y0, 2 * gamma * u0, 2 * gamma * k * y0, eps * eps
    args = (omega, gamma, k, phi_CF, tan_phi_d, dOm, linear)
    for _ in range(n_steps):
        for j in range(n):
            v, S = _rk4_step(_escape_rhs, x, j, h, args)
            v1, S1 = x[0, j], x[4, j]
            if alive[j] and v1 <= 0.0:   # S where v crosses 0, linear in the last step
                w = v / (v - v1)
                best[j] = S + w * (S1 - S)
                alive[j] = False
        # A member stops once its action is 4 times the family's best so far (or the linearised barrier).
        bound = gamma * omega * omega
        for j in range(n):
            if best[j] < bound:
                bound = best[j]
        bound = 4.0 * bound
        any_alive = False
        for j in range(n):
            alive[j] = alive[j] and np.isfinite(x[0, j]) and x[4, j] < bound
            any_alive = any_alive or alive[j]
        if not any_alive:
            break
    return best


@njit(inline="always", **JIT)
def _remainder(a, b):
    """numpy's a % b for doubles (npy_divmod): fmod, moved to the sign of b; a zero takes b's sign."""
    mod = np.fmod(a, b)   # exact, whichever implementation
    if mod != 0.0:
        if (b < 0.0) != (mod < 0.0):
            mod += b
    else:
        mod = math.copysign(0.0, b)
    return mod


@njit(inline="always", **JIT)
def _interp(x, xp, fp):
    """numpy's np.interp(x, xp, fp) of one point inside [xp[0], xp[-1]] (arr_interp's formula and branches)."""
    lo, hi = 0, xp.shape[0] - 1
    if x >= xp[hi]:
        return fp[hi]
    while hi - lo > 1:   # xp[lo] <= x < xp[hi]
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    y = slope * (x - xp[lo]) + fp[lo]
    if np.isnan(y):
        y = slope * (x - xp[lo + 1]) + fp[lo + 1]
        if np.isnan(y) and fp[lo] == fp[lo + 1]:
            y = fp[lo]
    return y


@njit(inline="always", **JIT)
def _release(x, j, pv0, phi_s, f0, omega):
    """Member j of the family x starts at release, (0, phi_s), with momentum (pv0, p_phi) of zero energy and
    no action yet."""
    x[0, j], x[1, j], x[2, j], x[4, j] = 0.0, phi_s, pv0, 0.0
    x[3, j] = -pv0 * (f0 + 0.5 * pv0) / omega


@njit(inline="always", **JIT)
def _entered(v, phi, omega, phi_CF, xp, fp):
    """(v, phi) inside the basin: its radius about the focus below the edge's at its angle (xp, fp)."""
    angle = _remainder(math.atan2(v - omega, phi - phi_CF), 2 * math.pi)
    return math.hypot(v - omega, phi - phi_CF) < _interp(angle, xp, fp)


@njit(**JIT)
def capture_shots(pv0, omega, phi_s, f0, tan_phi_d, dOm, phi_CF, xp, fp, h, n_steps):
    """The action of each trajectory released at (0, phi_s) with momentum pv0 where it first enters the basin
    (its radius about the focus below the edge's, the edge given as theory._edge_polar's (angle, radius)
    made periodic as np.interp's period does: xp, fp), inf where it reaches the wall or does not arrive within
    n_steps (theory.capture_action)."""
    n = pv0.shape[0]
    x = np.empty((5, n))
    S_in = np.full(n, np.inf)
    alive = np.empty(n, np.bool_)
    for j in range(n):
        _release(x, j, pv0[j], phi_s, f0, omega)
        alive[j] = f0 + pv0[j] > 0.0   # else the pile does not start
    args = (omega, tan_phi_d, dOm)
    for _ in range(n_steps):
        any_alive = False
        for j in range(n):
            _rk4_step(_capture_rhs, x, j, h, args)
            v1, phi1, S1 = x[0, j], x[1, j], x[4, j]
            if alive[j]:
                alive[j] = v1 > 0.0
            if alive[j] and _entered(v1, phi1, omega, phi_CF, xp, fp):
                S_in[j] = S1
                alive[j] = False
            any_alive = any_alive or alive[j]
        if not any_alive:
            break
    return S_in


@njit(**JIT)
def capture_path(pv0, omega, phi_s, f0, tan_phi_d, dOm, phi_CF, xp, fp, h, n_steps):
    """capture_shots' trajectory for one momentum pv0, step by step: (steps + 1, 5) rows of (v, phi, p_v,
    p_phi, S) from release to the first step inside the basin, or to the wall or n_steps (the caller checks
    which: a path that entered ends inside)."""
    x = np.empty((5, 1))
    _release(x, 0, pv0, phi_s, f0, omega)
    out = np.empty((n_steps + 1, 5))
    out[0] = x[:, 0]
    args = (omega, tan_phi_d, dOm)
    for k in range(n_steps):
        _rk4_step(_capture_rhs, x, 0, h, args)
        out[k + 1] = x[:, 0]
        if x[0, 0] <= 0.0 or _entered(x[0, 0], x[1, 0], omega, phi_CF, xp, fp):
            return out[:k + 2]
    return out

track_sources(globals(), sys.modules[__name__])
