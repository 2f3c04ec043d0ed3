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


# ---------------------------------------------------------------------------------------------
# Noisy kernel (Delta >= 0): one path of Eqs. (4)-(5) advanced in place, with running statistics.
#
# State st (float64[ST_SIZE]) and accumulators acc (float64[ACC_SIZE]) live in small arrays owned by
# the caller, so a path can be continued across calls (transient, then measurement; ramp steps).

ST_T, ST_V, ST_PHI, ST_FLOWING, ST_FLOW_START, ST_MODE, ST_EXT, ST_STREAK, ST_NTRAJ, ST_NEXT_SAMPLE = range(10)
ST_SIZE = 10
(ACC_TIME, ACC_PHI, ACC_PHI2, ACC_V, ACC_REST, ACC_STOPS, ACC_NMAX, ACC_SUMMAX, ACC_NMIN, ACC_SUMMIN,
 ACC_STREAK_MAX, ACC_FLOW_MAX, ACC_PHI_PEAK) = range(13)
ACC_SIZE = 13

OK = 0
NOISY_ORDER = 1        # strong order 1 (additive noise while flowing), weak order 1
EM_STABLE = 2.0        # explicit update of v: dt * 2 dOm |v| cos(phi) must stay below 2
BRIDGE_CUTOFF = 40.0   # exp(-40) ~ 4e-18: no uniform is drawn for crossing chances below it


@njit(**JIT)
def new_state(phi0, t0):
    """A pile at rest at phi0 at time t0."""
    st = np.zeros(ST_SIZE)
    st[ST_T] = t0
    st[ST_PHI] = phi0
    st[ST_NEXT_SAMPLE] = t0
    return st


@njit(**JIT)
def schmitt(mode, ext, phi, upper, lower):
    """Extremes of phi between crossings of the band [lower, upper] (a Schmitt trigger).

    Mode +1 tracks a maximum since phi rose above `upper`; it is recorded when phi falls below
    `lower`, and vice versa. Sub-band wiggles (from the rough v) never count, so the mean
    extremes converge as dt -> 0; in stick-slip each avalanche gives exactly one max and one min.
    Returns (mode, ext, recorded): recorded is +1 (a maximum ext_old), -1 (a minimum) or 0.
    """
    if mode > 0.0:
        if phi > ext:
            return mode, phi, 0, 0.0
        if phi < lower:
            return -1.0, phi, 1, ext
    elif mode < 0.0:
        if phi < ext:
            return mode, phi, 0, 0.0
        if phi > upper:
            return 1.0, phi, -1, ext
    elif phi > upper:
        return 1.0, phi, 0, 0.0
    elif phi < lower:
        return -1.0, phi, 0, 0.0
    return mode, ext, 0, 0.0


@njit(**JIT)
def _sample(st, traj, t, v, phi):
    n = int(st[ST_NTRAJ])
    if n < traj.shape[0]:
        traj[n, 0], traj[n, 1], traj[n, 2] = t, v, phi
        st[ST_NTRAJ] = n + 1


@njit(**JIT)
def _end_flow(st, acc, t, tau_cf):
    """Bookkeeping when a flowing phase ends at t (or is still running at the end of a segment).

    A flowing phase longer than tau_cf is a continuous-flow episode, not an avalanche: it breaks
    the run of successive avalanches. Returns True for an avalanche.
    """
    duration = t - st[ST_FLOW_START]
    acc[ACC_FLOW_MAX] = max(acc[ACC_FLOW_MAX], duration)
    if duration > tau_cf:
        st[ST_STREAK] = 0.0
        return False
    return True


@njit(**JIT)
def evolve(st, acc, gauss, unif, phi_s, tan_phi_d, dOm, omega, Delta, dt, m_sub, bridge, t_stop,
           level, band, tau_cf, phi_bound, traj, sample_dt):
    """Advance one path of Eqs. (4)-(5) with Langevin force to t_stop; returns OK, UNSTABLE or DOMAIN.

    Flowing (chi = 1): semi-implicit Euler-Maruyama, v first, then phi with the new v,
        v'   = v + drift(v, phi) dt + Delta sqrt(dt) xi,     xi ~ N(0, 1) from `gauss`
        phi' = phi + (omega - v') dt
    Strong order 1 (the noise is additive while flowing). Updating phi with the new v keeps the
    weakly damped oscillation about (omega, phi_CF) damped; explicit Euler anti-damps it
    whenever dt > gamma/k. xi is the sum of m_sub standard normals over sqrt(m_sub), so coarse
    steps can share one Brownian path with a finer ladder.
    Sticking: a path with phi <= phi_s sticks when v' <= 0, or, with probability
    exp(-2 v v' / (Delta^2 dt)) (the Brownian bridge between two positive values touches 0),
    by a uniform from `unif`; bridge=False leaves that test out (only to measure what it buys:
    without it stops are missed at O(sqrt(dt))). At rest (chi = 0) phi rises rigidly at rate omega
    up to phi_s, integrated exactly. Delta = 0 draws nothing.
    Statistics of t in [start, t_stop] go into acc: time integrals of phi, phi^2, v (trapezoid),
    rest time, stops, Schmitt extremes about `level` +- `band`, the longest run of avalanches
    whose flowing phase lasts at most tau_cf.
    """
    t, v, phi = st[ST_T], st[ST_V], st[ST_PHI]
    mode, ext = st[ST_MODE], st[ST_EXT]
    # Hot accumulators in locals (arrays may alias, so numba would store them every step).
    a_time, a_phi, a_phi2, a_v, a_peak = 0.0, 0.0, 0.0, 0.0, acc[ACC_PHI_PEAK]
    n_max, sum_max, n_min, sum_min = 0.0, 0.0, 0.0, 0.0
    noise = Delta * math.sqrt(dt / m_sub)
    bridge_rate = 2.0 / (Delta * Delta * dt) if Delta > 0.0 else 0.0
    upper, lower = level + band, level - band
    record = traj.shape[0] > 0
    status = OK
    t_last = t_stop - 0.5 * dt   # end within half a step of t_stop: no extra step from round-off in t
    while t < t_last:
        if st[ST_FLOWING] == 0.0:
            # Rigid rotation at rest: phi(t) = phi + omega (t - t0), exactly.
            tau = min(max(phi_s - phi, 0.0) / omega, t_stop - t)
            phi1 = phi + omega * tau
            a_time += tau
            acc[ACC_REST] += tau
            a_phi += 0.5 * (phi + phi1) * tau
            a_phi2 += (phi * phi + phi * phi1 + phi1 * phi1) * tau / 3.0
            mode, ext, kind, value = schmitt(mode, ext, phi1, upper, lower)
            if kind < 0:
                n_min += 1.0
                sum_min += value
            if record:
                _sample(st, traj, t + tau, 0.0, phi1)
                st[ST_NEXT_SAMPLE] = t + tau + sample_dt
            t, phi = t + tau, phi1
            if phi >= phi_s:
                phi = phi_s
                st[ST_FLOWING], st[ST_FLOW_START] = 1.0, t
            continue
        s, c = math.sin(phi), math.cos(phi)
        if dt * 2.0 * dOm * abs(v) * c > EM_STABLE:
            status = UNSTABLE
            break
        v1 = v + (s - c * (tan_phi_d + dOm * v * v)) * dt
        if Delta > 0.0:
            xi = gauss.standard_normal()
            for _ in range(m_sub - 1):
                xi += gauss.standard_normal()
            v1 += noise * xi
        phi1 = phi + (omega - v1) * dt
        if not (phi1 < phi_bound):
            status = DOMAIN
            break
        stop = False
        if phi1 <= phi_s:
            if v1 <= 0.0:
                stop = True
            elif bridge and Delta > 0.0 and v > 0.0:
                a = bridge_rate * v * v1
                if a < BRIDGE_CUTOFF and unif.random() < math.exp(-a):
                    stop = True
        if stop:
            v1 = 0.0
        a_time += dt
        a_phi += 0.5 * (phi + phi1) * dt
        a_phi2 += 0.5 * (phi * phi + phi1 * phi1) * dt
        a_v += 0.5 * (v + v1) * dt
        a_peak = max(a_peak, phi1)
        mode, ext, kind, value = schmitt(mode, ext, phi1, upper, lower)
        if kind != 0:
            if kind > 0:
                n_max += 1.0
                sum_max += value
            else:
                n_min += 1.0
                sum_min += value
        t, v, phi = t + dt, v1, phi1
        if stop:
            acc[ACC_STOPS] += 1.0
            if _end_flow(st, acc, t, tau_cf):
                st[ST_STREAK] += 1.0
                acc[ACC_STREAK_MAX] = max(acc[ACC_STREAK_MAX], st[ST_STREAK])
            st[ST_FLOWING] = 0.0
        if record and t >= st[ST_NEXT_SAMPLE]:
            _sample(st, traj, t, v, phi)
            st[ST_NEXT_SAMPLE] += sample_dt
    if st[ST_FLOWING] != 0.0 and t - st[ST_FLOW_START] > tau_cf:
        _end_flow(st, acc, t, tau_cf)
    st[ST_T], st[ST_V], st[ST_PHI], st[ST_MODE], st[ST_EXT] = t, v, phi, mode, ext
    acc[ACC_TIME] += a_time
    acc[ACC_PHI] += a_phi
    acc[ACC_PHI2] += a_phi2
    acc[ACC_V] += a_v
    acc[ACC_PHI_PEAK] = a_peak
    acc[ACC_NMAX] += n_max
    acc[ACC_SUMMAX] += sum_max
    acc[ACC_NMIN] += n_min
    acc[ACC_SUMMIN] += sum_min
    return status


@njit(**JIT)
def first_stops(out, gauss, unif, phi_s, tan_phi_d, dOm, omega, Delta, dt, m_sub, bridge, v0, phi0,
                t_stop, phi_bound, aligned):
    """An ensemble of first stops, one row of out per trial; returns OK, UNSTABLE or DOMAIN.

    Each trial flows from (v0, phi0) at t = 0 and is run to t_stop by evolve();
    out[k] = (stopped, min(tau, t_stop), time average of phi over [0, t_stop]). tau is read off the
    rest time, so omega * t_stop must stay below phi_s - phi0 (a stopped pile stays at rest).
    With `aligned`, every trial consumes the normals of round(t_stop / dt) steps (those a stopped path
    no longer needs are drawn and dropped), so trial k sees the same Brownian increments at every step
    size of a shared-path ladder. One call for the whole ensemble: no per-trial dispatch.
    """
    st = np.zeros(ST_SIZE)
    acc = np.zeros(ACC_SIZE)
    no_traj = np.zeros((0, 3))
    n_steps = int(round(t_stop / dt))
    for k in range(out.shape[0]):
        st[:] = 0.0
        st[ST_FLOWING], st[ST_V], st[ST_PHI] = 1.0, v0, phi0
        acc[:] = 0.0
        status = evolve(st, acc, gauss, unif, phi_s, tan_phi_d, dOm, omega, Delta, dt, m_sub, bridge,
                        t_stop, phi0, 0.01, math.inf, phi_bound, no_traj, 1.0)
        if status != OK:
            return status
        flowed = acc[ACC_TIME] - acc[ACC_REST]
        out[k, 0] = 1.0 if acc[ACC_STOPS] > 0.0 else 0.0
        out[k, 1] = flowed
        out[k, 2] = acc[ACC_PHI] / acc[ACC_TIME]
        if aligned and Delta > 0.0:
            for _ in range((n_steps - int(round(flowed / dt))) * m_sub):
                gauss.standard_normal()
    return OK
