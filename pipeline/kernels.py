"""Numba kernels for Eqs. (4)-(5): the drift, one RK4 step, event location, the avalanche integrator.

Kernels take plain scalars (tan_phi_d = tan(phi_d), dOm = delta*Omega0sq, omega, ...) so that one
compiled signature serves every study; they allocate nothing per step and release the GIL, so the
dask runner can use threads.
"""
import math

import numpy as np
from numba import njit

JIT = dict(cache=True, nogil=True)

# Status of a deterministic avalanche run (returned as an int, as scipy's solve_ivp does).
AVALANCHE = 0      # v returned to 0: stick-slip
CONTINUOUS = 1     # v stays > 0: continuous flow
T_MAX = 2          # neither decided before t_max
UNSTABLE = 3       # dt beyond the RK4 stability limit somewhere on the path
DOMAIN = 4         # phi reached phi_bound: outside the model's domain
STATUS_MEANINGS = ("avalanching", "continuous", "t_max reached", "unstable step", "phi out of domain")

RK4_ORDER = 4
# |dt * lambda| bound inside RK4's stability region for real and imaginary eigenvalues alike
# (the region reaches 2.78 on the negative real axis and 2.83 on the imaginary one).
RK4_STABLE = 2.5

# Event functions g(v, phi): the event is a sign change of g along the path.
EV_STOP = 0   # g = v: the flow stops (v -> 0 from above)
EV_PHI = 1    # g = v - omega: dphi/dt = 0, an extremum of phi (Eq. 5)
EV_VEXT = 2   # g = dv/dt: an extremum of v


@njit(**JIT)
def drift(v, phi, tan_phi_d, dOm):
    """Deterministic part of Eq. (4) with chi = 1, finite at phi = pi/2 (no tan(phi))."""
    return math.sin(phi) - math.cos(phi) * (tan_phi_d + dOm * v * v)


@njit(**JIT)
def spectral_bound(v, phi, tan_phi_d, dOm):
    """Upper bound on the spectral radius of the Jacobian of Eqs. (4)-(5) at (v, phi).

    J = [[-2 dOm v cos(phi), d(drift)/dphi], [-1, 0]]: |lambda| <= |trace| + sqrt(|det|).
    """
    c = math.cos(phi)
    dfdphi = c + math.sin(phi) * (tan_phi_d + dOm * v * v)
    return 2.0 * dOm * abs(v) * c + math.sqrt(abs(dfdphi))


@njit(**JIT)
def rk4_step(v, phi, h, tan_phi_d, dOm, omega):
    """One classical Runge-Kutta step (order 4) of Eqs. (4)-(5) with chi = 1 and no noise."""
    k1v = drift(v, phi, tan_phi_d, dOm)
    k1p = omega - v
    v2 = v + 0.5 * h * k1v
    k2v = drift(v2, phi + 0.5 * h * k1p, tan_phi_d, dOm)
    k2p = omega - v2
    v3 = v + 0.5 * h * k2v
    k3v = drift(v3, phi + 0.5 * h * k2p, tan_phi_d, dOm)
    k3p = omega - v3
    v4 = v + h * k3v
    k4v = drift(v4, phi + h * k3p, tan_phi_d, dOm)
    k4p = omega - v4
    return (v + h * (k1v + 2.0 * k2v + 2.0 * k3v + k4v) / 6.0,
            phi + h * (k1p + 2.0 * k2p + 2.0 * k3p + k4p) / 6.0)


@njit(**JIT)
def event_value(kind, v, phi, tan_phi_d, dOm, omega):
    if kind == EV_STOP:
        return v
    if kind == EV_PHI:
        return v - omega
    return drift(v, phi, tan_phi_d, dOm)


@njit(**JIT)
def locate_event(kind, v0, phi0, g0, s1, g1, tan_phi_d, dOm, omega):
    """Root s in (0, s1] of g(RK4 step of length s from (v0, phi0)), given g0*g1 <= 0.

    The RK4 step is a smooth function of its length, so the root carries the scheme's own
    order (no separate interpolant). Illinois false position: superlinear and bracketing.
    Returns (s, v(s), phi(s)).
    """
    a, ga = 0.0, g0
    b, gb = s1, g1
    vb, phib = rk4_step(v0, phi0, b, tan_phi_d, dOm, omega)
    for _ in range(80):
        if gb == 0.0 or abs(b - a) <= 1e-15 * s1:
            break
        c = b - gb * (b - a) / (gb - ga)
        vc, phic = rk4_step(v0, phi0, c, tan_phi_d, dOm, omega)
        gc = event_value(kind, vc, phic, tan_phi_d, dOm, omega)
        if gc * gb < 0.0:
            a, ga = b, gb
        else:
            ga *= 0.5
        b, gb, vb, phib = c, gc, vc, phic
    return b, vb, phib


@njit(**JIT)
def phi_CF(omega, phi_d, tan_phi_d, delta, Omega0sq):
    """Eq. (6)."""
    dw2 = delta * omega * omega
    return phi_d + math.atan(dw2 / (Omega0sq + dw2 * tan_phi_d))


@njit(**JIT)
def avalanche(phi_s, phi_d, delta, Omega0sq, omega, dt, t_max, fp_tol, phi_bound):
    """One deterministic avalanche of Eqs. (4)-(5) from (v, phi) = (0, phi_s).

    The flow is integrated with chi = 1 (v may go negative) up to the first minimum of v.
    Up to the stop, chi = 1 is the true dynamics; past it, the minimum v_min of the
    unconstrained flow is a criterion smooth in omega: v_min < 0 exactly when the avalanche
    stops, so omega_T is the root of v_min(omega). A sign test on sampled v would miss the
    nearly tangential touch of v = 0 near omega_T.

    Starting from rest with a fast drum (omega >~ 0.9 for the paper's parameters) phi overshoots
    pi/2 before the flow settles; Eq. (4) in sin/cos form is smooth there, so the path goes on,
    phi_peak reports the overshoot, and only phi >= phi_bound is refused (DOMAIN).

    Returns (status, T_av, phi_r, phi_max, phi_min, v_min, phi_peak, rho_max):
      T_av, phi_r    time and angle of the first v -> 0 (NaN if v never stops)
      phi_max        phi at the first upward crossing v = omega (dphi/dt = 0), before the stop
      phi_min        phi at the next downward crossing v = omega, before the stop
      v_min          first minimum of v after its first maximum (omega if the approach to
                     the fixed point is monotone, i.e. overdamped)
      phi_peak       largest phi on the computed path
      rho_max        largest Jacobian spectral bound met: dt must stay below RK4_STABLE/rho_max
    """
    tan_phi_d = math.tan(phi_d)
    dOm = delta * Omega0sq
    phi_fp = phi_CF(omega, phi_d, tan_phi_d, delta, Omega0sq)
    nan = np.nan
    T_av = nan
    phi_r = nan
    phi_max = nan
    phi_min = nan
    stopped = False
    past_vmax = False
    v_low = omega  # lowest v after the first maximum of v, for the overdamped exit
    v, phi, t = 0.0, phi_s, 0.0
    f0 = drift(v, phi, tan_phi_d, dOm)
    rho_max = 0.0
    phi_peak = phi
    while t < t_max:
        rho = spectral_bound(v, phi, tan_phi_d, dOm)
        rho_max = max(rho_max, rho)
        if dt * rho > RK4_STABLE:
            return UNSTABLE, T_av, phi_r, phi_max, phi_min, nan, phi_peak, rho_max
        v1, phi1 = rk4_step(v, phi, dt, tan_phi_d, dOm, omega)
        if not (phi1 < phi_bound):  # also catches NaN
            return DOMAIN, T_av, phi_r, phi_max, phi_min, nan, phi1, rho_max
        phi_peak = max(phi_peak, phi1)
        f1 = drift(v1, phi1, tan_phi_d, dOm)
        # Does the step contain the first minimum of v? Then it ends there.
        s_end, v_end, phi_end, at_min = dt, v1, phi1, False
        if past_vmax and f0 < 0.0 and f1 >= 0.0:
            s_end, v_end, phi_end = locate_event(EV_VEXT, v, phi, f0, dt, f1, tan_phi_d, dOm, omega)
            at_min = True
        elif f0 > 0.0 and f1 <= 0.0:
            past_vmax = True
        if not stopped:
            g0, g1 = v - omega, v_end - omega
            if g0 < 0.0 and g1 >= 0.0 and math.isnan(phi_max):
                s, vs, phis = locate_event(EV_PHI, v, phi, g0, s_end, g1, tan_phi_d, dOm, omega)
                phi_max = phis
            elif g0 > 0.0 and g1 <= 0.0 and not math.isnan(phi_max) and math.isnan(phi_min):
                s, vs, phis = locate_event(EV_PHI, v, phi, g0, s_end, g1, tan_phi_d, dOm, omega)
                phi_min = phis
            if v > 0.0 and v_end <= 0.0:
                s, vs, phis = locate_event(EV_STOP, v, phi, v, s_end, v_end, tan_phi_d, dOm, omega)
                T_av, phi_r, stopped = t + s, phis, True
        if at_min:
            return (AVALANCHE if stopped else CONTINUOUS), T_av, phi_r, phi_max, phi_min, v_end, phi_peak, rho_max
        if past_vmax:
            v_low = min(v_low, v1)
        v, phi, f0 = v1, phi1, f1
        t += dt
        if not stopped and abs(v - omega) < fp_tol and abs(phi - phi_fp) < fp_tol:
            # Inside a small ball around the stable fixed point (overdamped approach).
            return CONTINUOUS, T_av, phi_r, phi_max, phi_min, v_low, phi_peak, rho_max
    return T_MAX, T_av, phi_r, phi_max, phi_min, nan, phi_peak, rho_max
