"""Numba kernels for Eqs. (4)-(5): the deterministic avalanche (RK4), and the per-step physics of a noisy path.

The studies run noisy paths as lanes of ensemble.evolve_lanes; reference.evolve is the scalar reference it
is tested against. Both take every step of a noisy path through the inline helpers here (the flowing step,
the rest phase, the integrals, the bridge test, the stop and streak bookkeeping, the Schmitt tally).

The seams are typed and keep numba's cache: configurations and results are module-level
NamedTuples, the state and accumulators of a noisy path are record arrays (continued in place
across calls), outcomes are `status.Status`. The formulas come from pipeline.model, compiled
here. Kernels allocate nothing per step and release the GIL, so the dask runner can use threads.
"""
import math
import sys
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numba import njit

from . import model, rng, schemes, status
from .jitcache import track_sources
from .schemes import EULER, RK4, SchemeCode
from .status import Status

JIT = dict(cache=True, nogil=True)

# The model's formulas, compiled from their one source.
drift = njit(**JIT)(model.drift)
relaxation_rate = njit(**JIT)(model.relaxation_rate)
restoring_rate = njit(**JIT)(model.restoring_rate)
phi_CF_of = njit(**JIT)(model.phi_CF_of)
bridge_rate = njit(**JIT)(model.bridge_rate)


# ---------------------------------------------------------------------------------------------
# Deterministic avalanche: RK4 along the chi = 1 flow from (0, phi_s), events on the step length.

class RK4Config(NamedTuple):
    """How a deterministic avalanche is integrated (the name stays for RK4, the default scheme)."""

    dt: float
    t_max: float       # give up (TIME_LIMIT) when neither stop nor fixed point is reached by then
    fp_tol: float      # radius of the fixed-point ball that ends an overdamped approach
    phi_bound: float   # |phi| >= phi_bound leaves the domain (DOMAIN_EXIT)
    scheme: int = 0    # a schemes.SchemeCode: 0 rk4, 1 explicit Euler, 2 semi-implicit Euler


class Avalanche(NamedTuple):
    """What one avalanche from rest at phi_s gives (NaN where an event did not happen)."""

    status: int        # a Status
    stopped: bool      # v returned to 0 (stick-slip); False: continuous flow
    T_av: float        # time of the first v -> 0
    phi_r: float       # phi there, the minimum angle of repose
    phi_max: float     # phi at the first upward crossing v = omega (dphi/dt = 0), before the stop
    phi_min: float     # phi at the next downward crossing v = omega, before the stop
    v_min: float       # first minimum of v after its first maximum (omega if the approach is monotone)
    phi_peak: float    # largest phi on the computed path
    rho_max: float     # largest Jacobian spectral bound met: dt must stay below RK4.stability / rho_max


# Event functions g(v, phi): the event is a sign change of g along the path.
class Event(IntEnum):
    STOP = 0   # g = v: the flow stops (v -> 0 from above)
    PHI = 1    # g = v - omega: dphi/dt = 0, an extremum of phi (Eq. 5)
    VEXT = 2   # g = dv/dt: an extremum of v


EV_STOP, EV_PHI, EV_VEXT = Event.STOP, Event.PHI, Event.VEXT


@njit(**JIT)
def drift_at(v, phi, tan_phi_d, dOm):
    return drift(v, math.sin(phi), math.cos(phi), tan_phi_d, dOm)


@njit(**JIT)
def spectral_bound(v, phi, tan_phi_d, dOm):
    """Upper bound on the spectral radius of the Jacobian of Eqs. (4)-(5) at (v, phi).

    J = [[-relaxation_rate, restoring_rate], [-1, 0]]: |lambda| <= |trace| + sqrt(|det|).
    """
    s, c = math.sin(phi), math.cos(phi)
    return relaxation_rate(v, c, dOm) + math.sqrt(abs(restoring_rate(v, s, c, tan_phi_d, dOm)))


@njit(**JIT)
def rk4_step(v, phi, h, tan_phi_d, dOm, omega, omega_mid, omega_end):
    """One classical Runge-Kutta step (order 4) of Eqs. (4)-(5) with chi = 1 and no noise.

    omega, omega_mid, omega_end: the drum's rotation rate at the start, the middle and the end of the
    step (all the same but on a continuous ramp), so a constant drum does no ramp arithmetic.
    """
    k1v = drift_at(v, phi, tan_phi_d, dOm)
    k1p = omega - v
    v2 = v + 0.5 * h * k1v
    k2v = drift_at(v2, phi + 0.5 * h * k1p, tan_phi_d, dOm)
    k2p = omega_mid - v2
    v3 = v + 0.5 * h * k2v
    k3v = drift_at(v3, phi + 0.5 * h * k2p, tan_phi_d, dOm)
    k3p = omega_mid - v3
    v4 = v + h * k3v
    k4v = drift_at(v4, phi + h * k3p, tan_phi_d, dOm)
    k4p = omega_end - v4
    return (v + h * (k1v + 2.0 * k2v + 2.0 * k3v + k4v) / 6.0,
            phi + h * (k1p + 2.0 * k2p + 2.0 * k3p + k4p) / 6.0)


@njit(inline="always", **JIT)
def step(scheme, v, phi, h, tan_phi_d, dOm, omega, t=0.0, eps=0.0):
    """One step of length h of the chosen deterministic scheme, the drum at omega + eps t; each is smooth
    in h, so events located on the step length carry the scheme's own order.

    Inlined at numba's level: holding three schemes, it was not inlined by LLVM, and the RK4 avalanche
    sweep ran 1.29x slower than before the schemes (1.09x inlined, measured side by side)."""
    w = omega
    if eps != 0.0:   # a continuous ramp: omega + eps t at the stages
        w = omega + eps * t
    if scheme == SchemeCode.RK4:
        if eps == 0.0:
            return rk4_step(v, phi, h, tan_phi_d, dOm, w, w, w)
        return rk4_step(v, phi, h, tan_phi_d, dOm, w, omega + eps * (t + 0.5 * h), omega + eps * (t + h))
    v1 = v + h * drift_at(v, phi, tan_phi_d, dOm)
    return v1, phi + h * (w - (v if scheme == SchemeCode.EULER else v1))


@njit(**JIT)
def event_value(kind, v, phi, tan_phi_d, dOm, omega):
    if kind == EV_STOP:
        return v
    if kind == EV_PHI:
        return v - omega
    return drift_at(v, phi, tan_phi_d, dOm)


@njit(**JIT)
def locate_event(kind, v0, phi0, g0, s1, g1, tan_phi_d, dOm, omega, scheme=SchemeCode.RK4, t=0.0, eps=0.0):
    """Root s in (0, s1] of g(step of length s from (v0, phi0)), given g0*g1 <= 0.

    The step is a smooth function of its length, so the root carries the scheme's own
    order (no separate interpolant). Illinois false position: superlinear and bracketing.
    Returns (s, v(s), phi(s)).
    """
    a, ga = 0.0, g0
    b, gb = s1, g1
    vb, phib = step(scheme, v0, phi0, b, tan_phi_d, dOm, omega, t, eps)
    for _ in range(80):
        if gb == 0.0 or abs(b - a) <= 1e-15 * s1:
            break
        c = b - gb * (b - a) / (gb - ga)
        vc, phic = step(scheme, v0, phi0, c, tan_phi_d, dOm, omega, t, eps)
        gc = event_value(kind, vc, phic, tan_phi_d, dOm, omega)
        if gc * gb < 0.0:
            a, ga = b, gb
        else:
            ga *= 0.5
        b, gb, vb, phib = c, gc, vc, phic
    return b, vb, phib


@njit(**JIT)
def avalanche(p, omega, cfg):
    """One deterministic avalanche of Eqs. (4)-(5) from (v, phi) = (0, phi_s); p is model.Coefficients.

    The flow is integrated with chi = 1 (v may go negative) up to the first minimum of v.
    Up to the stop, chi = 1 is the true dynamics; past it, the minimum v_min of the
    unconstrained flow is a criterion smooth in omega: v_min < 0 exactly when the avalanche
    stops, so omega_T is the root of v_min(omega). A sign test on sampled v would miss the
    nearly tangential touch of v = 0 near omega_T.

    Starting from rest with a fast drum (omega >~ 0.9 for the paper's parameters) phi overshoots
    pi/2 before the flow settles; Eq. (4) in sin/cos form is smooth there, so the path goes on,
    phi_peak reports the overshoot, and only |phi| >= phi_bound is refused (DOMAIN_EXIT).
    Returns an Avalanche.
    """
    tan_phi_d, dOm, dt, scheme = p.tan_phi_d, p.dOm, cfg.dt, cfg.scheme
    stability = RK4.stability if scheme == SchemeCode.RK4 else EULER.stability
    phi_fp = phi_CF_of(omega, p.phi_d, tan_phi_d, p.delta, p.Omega0sq)
    nan = np.nan
    T_av = nan
    phi_r = nan
    phi_max = nan
    phi_min = nan
    stopped = False
    past_vmax = False
    v_low = omega  # lowest v after the first maximum of v, for the overdamped exit
    v, phi, t = 0.0, p.phi_s, 0.0
    f0 = drift_at(v, phi, tan_phi_d, dOm)
    rho_max = 0.0
    phi_peak = phi
    while t < cfg.t_max:
        rho = spectral_bound(v, phi, tan_phi_d, dOm)
        rho_max = max(rho_max, rho)
        if dt * rho > stability:
            return Avalanche(Status.UNSTABLE, stopped, T_av, phi_r, phi_max, phi_min, nan, phi_peak, rho_max)
        v1, phi1 = step(scheme, v, phi, dt, tan_phi_d, dOm, omega)
        if not (-cfg.phi_bound < phi1 < cfg.phi_bound):  # also catches NaN
            return Avalanche(Status.DOMAIN_EXIT, stopped, T_av, phi_r, phi_max, phi_min, nan, phi1, rho_max)
        phi_peak = max(phi_peak, phi1)
        f1 = drift_at(v1, phi1, tan_phi_d, dOm)
        # Does the step contain the first minimum of v? Then it ends there.
        s_end, v_end, phi_end, at_min = dt, v1, phi1, False
        if past_vmax and f0 < 0.0 and f1 >= 0.0:
            s_end, v_end, phi_end = locate_event(EV_VEXT, v, phi, f0, dt, f1, tan_phi_d, dOm, omega, scheme)
            at_min = True
        elif f0 > 0.0 and f1 <= 0.0:
            past_vmax = True
        if not stopped:
            g0, g1 = v - omega, v_end - omega
            if g0 < 0.0 and g1 >= 0.0 and math.isnan(phi_max):
                s, vs, phis = locate_event(EV_PHI, v, phi, g0, s_end, g1, tan_phi_d, dOm, omega, scheme)
                phi_max = phis
            elif g0 > 0.0 and g1 <= 0.0 and not math.isnan(phi_max) and math.isnan(phi_min):
                s, vs, phis = locate_event(EV_PHI, v, phi, g0, s_end, g1, tan_phi_d, dOm, omega, scheme)
                phi_min = phis
            if v > 0.0 and v_end <= 0.0:
                s, vs, phis = locate_event(EV_STOP, v, phi, v, s_end, v_end, tan_phi_d, dOm, omega, scheme)
                T_av, phi_r, stopped = t + s, phis, True
        if at_min:
            return Avalanche(Status.OK, stopped, T_av, phi_r, phi_max, phi_min, v_end, phi_peak, rho_max)
        if past_vmax:
            v_low = min(v_low, v1)
        v, phi, f0 = v1, phi1, f1
        t += dt
        if not stopped and abs(v - omega) < cfg.fp_tol and abs(phi - phi_fp) < cfg.fp_tol:
            # Inside a small ball around the stable fixed point (overdamped approach).
            return Avalanche(Status.OK, stopped, T_av, phi_r, phi_max, phi_min, v_low, phi_peak, rho_max)
    return Avalanche(Status.TIME_LIMIT, stopped, T_av, phi_r, phi_max, phi_min, nan, phi_peak, rho_max)


class RampSwitch(NamedTuple):
    """Where a continuous deterministic up-ramp leaves stick-slip."""

    status: int           # a Status
    switch_omega: float   # omega + eps t at the last stop: the avalanche after it never stops
    avalanches: int       # stops on the way


@njit(**JIT)
def ramp_switch(p, omega0, eps, cfg, omega_max):
    """An up-ramp omega(t) = omega0 + eps t from rest at phi_s, integrated with RK4 (deterministic).

    Each avalanche starts at rest at phi_s and runs until v returns to 0 (located on the step length)
    or passes its first minimum with v > 0: then, the drum only turning faster, it flows on, and the
    omega of the last stop is the switching point. Rest phases are exact: phi rises by the integral
    of omega(t) up to phi_s.
    """
    tan_phi_d, dOm, dt = p.tan_phi_d, p.dOm, cfg.dt
    t, last, n = 0.0, np.nan, 0
    while omega0 + eps * t < omega_max and t < cfg.t_max:
        v, phi = 0.0, p.phi_s
        past_max, f0 = False, drift_at(v, phi, tan_phi_d, dOm)
        while True:
            if dt * spectral_bound(v, phi, tan_phi_d, dOm) > RK4.stability:
                return RampSwitch(Status.UNSTABLE, last, n)
            v1, phi1 = step(0, v, phi, dt, tan_phi_d, dOm, omega0, t, eps)
            if not (-cfg.phi_bound < phi1 < cfg.phi_bound):
                return RampSwitch(Status.DOMAIN_EXIT, last, n)
            f1 = drift_at(v1, phi1, tan_phi_d, dOm)
            if v > 0.0 and v1 <= 0.0:   # the stop, on the step length
                s, _, phi = locate_event(EV_STOP, v, phi, v, dt, v1, tan_phi_d, dOm, omega0, SchemeCode.RK4, t, eps)
                t += s
                last, n = omega0 + eps * t, n + 1
                break
            if past_max and f0 < 0.0 and f1 >= 0.0 and v1 > 0.0:
                return RampSwitch(Status.OK, last, n)
            if f0 > 0.0 and f1 <= 0.0:
                past_max = True
            v, phi, f0 = v1, phi1, f1
            t += dt
            if omega0 + eps * t >= omega_max or t >= cfg.t_max:
                return RampSwitch(Status.TIME_LIMIT, last, n)
        w = omega0 + eps * t   # rest: phi + w tau + eps tau^2 / 2 = phi_s
        tau = (p.phi_s - phi) * 2.0 / (w + math.sqrt(w * w + 2.0 * eps * (p.phi_s - phi)))
        t += tau
    return RampSwitch(Status.TIME_LIMIT, last, n)


# ---------------------------------------------------------------------------------------------
# Noisy kernel (Delta >= 0): one path of Eqs. (4)-(5) advanced in place, with running statistics.
#
# State and accumulators are one-element record arrays owned by the caller, so that a path can be
# continued across calls (transient, then measurement; ramp steps).

STATE = np.dtype([
    ("t", "f8"), ("v", "f8"), ("phi", "f8"),
    ("flowing", "b1"), ("flow_start", "f8"),   # in a flowing phase (chi = 1), since flow_start
    ("mode", "i8"), ("ext", "f8"),             # Schmitt trigger: +1 tracks a maximum, -1 a minimum
    ("streak", "i8"),                          # successive avalanches so far
    ("n_traj", "i8"), ("next_sample", "f8"),   # trajectory samples written, time of the next one
])
ACCUMULATORS = np.dtype([
    ("time", "f8"), ("phi", "f8"), ("phi2", "f8"), ("v", "f8"),   # time and time integrals (trapezoid)
    ("rest", "f8"), ("stops", "i8"),                               # time at rest, number of stops
    ("n_max", "i8"), ("sum_max", "f8"), ("n_min", "i8"), ("sum_min", "f8"),   # Schmitt extremes
    ("streak_max", "i8"), ("flow_max", "f8"),   # longest run of avalanches, longest flowing phase
    ("phi_peak", "f8"),
    ("noise", "f8"),   # the noise sum: Delta W, the sum of noise * xi over the flowing steps
    # The sum of the bridge's crossing chances exp(-a) over the steps that test it: the expected number of
    # bridge stops, an estimator of their rate without the uniforms' noise. It also puts the chance itself
    # into every dataset's numbers, so the regression test sees any change to it (a flipped stop is rare).
    ("bridge", "f8"),
])
NO_TRAJECTORY = np.zeros((0, 3))

BRIDGE_CUTOFF = 40.0   # exp(-40) ~ 4e-18: no uniform is drawn for crossing chances below it


@njit(**JIT)
def schmitt(mode, ext, phi, upper, lower):
    """Extremes of phi between crossings of the band [lower, upper] (a Schmitt trigger).

    Mode +1 tracks a maximum since phi rose above `upper`; it is recorded when phi falls below
    `lower`, and vice versa. Sub-band wiggles (from the rough v) never count, so the mean
    extremes converge as dt -> 0; in stick-slip each avalanche gives exactly one max and one min.
    Returns (mode, ext, recorded, value): recorded is +1 (a maximum `value`), -1 (a minimum) or 0.
    """
    if mode > 0:
        if phi > ext:
            return mode, phi, 0, 0.0
        if phi < lower:
            return -1, phi, 1, ext
    elif mode < 0:
        if phi < ext:
            return mode, phi, 0, 0.0
        if phi > upper:
            return 1, phi, -1, ext
    elif phi > upper:
        return 1, phi, 0, 0.0
    elif phi < lower:
        return -1, phi, 0, 0.0
    return mode, ext, 0, 0.0


@njit(**JIT)
def record_sample(st, traj, t, v, phi):
    """Append (t, v, phi) to the path's trajectory rows while there is room."""
    n = st.n_traj
    if n < traj.shape[0]:
        traj[n, 0], traj[n, 1], traj[n, 2] = t, v, phi
        st.n_traj = n + 1


@njit(**JIT)
def _flow_ended(acc, duration, tau_cf):
    """Bookkeeping of a flowing phase that ended (or is still running at the end of a segment).

    A phase longer than tau_cf is a continuous-flow episode, not an avalanche: it breaks the run
    of successive avalanches. Returns True for an avalanche.
    """
    acc.flow_max = max(acc.flow_max, duration)
    return duration <= tau_cf




class PathConfig(NamedTuple):
    """What every noisy path of a call shares: the step and the definitions of the observables (the lanes'
    ensemble.EnsembleConfig, and part of the scalar reference's reference.NoisyConfig)."""

    dt: float
    m_sub: int         # normals summed per step (a coarse step of a shared Brownian path)
    bridge: bool       # Brownian-bridge stop test (False only to measure what it buys)
    band: float        # Schmitt band half-width about each path's level
    tau_cf: float      # a flowing phase longer than this is continuous flow, not an avalanche
    phi_bound: float   # |phi| >= phi_bound leaves the domain (DOMAIN_EXIT)
    explicit: bool = False   # explicit Euler-Maruyama (phi with the old v) instead of siem: a reading of
    #                          the paper (the readings study), never the production scheme


# ------------------------------------------------------------------------ the per-step physics, once
# The scalar reference (reference.evolve) and the lanes (ensemble) take every step through these, inlined
# at numba's level as flow_step is, so the two cannot drift apart and neither pays a call.

GL3 = math.sqrt(0.6)   # the outer nodes of three-point Gauss-Legendre on [-1, 1]


@njit(inline="always", **JIT)
def drum_rate(omega, omega_rate, t):
    """The drum's rate at time t, omega(t) = omega + omega_rate t (a ramp; omega_rate = 0 leaves omega's
    bits as they are, so a constant drum's numbers do not depend on ramps existing)."""
    return omega + omega_rate * t


@njit(inline="always", **JIT)
def rest_phase(phi, phi_s, omega, omega_rate, t, t_stop):
    """Rigid rotation at rest (Eq. 5 with v = 0) up to phi_s or t_stop, exactly: (its length, phi at its end).
    On a ramp, phi(t + s) = phi + w s + omega_rate s^2 / 2 with w = drum_rate(omega, omega_rate, t), and
    phi_s is reached at s = 2 d / (w + sqrt(w^2 + 2 omega_rate d)), d = phi_s - phi (the root that does not
    cancel); a drum slowing to a halt first (w^2 + 2 omega_rate d < 0) never releases the pile."""
    d = max(phi_s - phi, 0.0)
    if omega_rate == 0.0:
        h = min(d / omega, t_stop - t)
        return h, phi + omega * h
    w = drum_rate(omega, omega_rate, t)
    disc = w * w + 2.0 * omega_rate * d
    release = 2.0 * d / (w + math.sqrt(disc)) if disc >= 0.0 and w + math.sqrt(disc) > 0.0 else np.inf
    h = min(release, t_stop - t)
    return h, phi + (w + 0.5 * omega_rate * h) * h


@njit(inline="always", **JIT)
def rest_integrals(phi, phi1, h, w, omega_rate):
    """The exact integrals of phi and phi^2 over a rest phase of length h: phi linear in t on a constant drum
    (omega_rate = 0), quadratic on a ramp (phi + w s + omega_rate s^2 / 2, w the drum's rate at its start),
    where three-point Gauss-Legendre is exact for both (phi^2 is of degree 4)."""
    if omega_rate == 0.0:
        return 0.5 * (phi + phi1) * h, (phi * phi + phi * phi1 + phi1 * phi1) * h / 3.0
    c = 0.5 * omega_rate
    s0, s1, s2 = 0.5 * h * (1.0 - GL3), 0.5 * h, 0.5 * h * (1.0 + GL3)
    p0, p1, p2 = phi + (w + c * s0) * s0, phi + (w + c * s1) * s1, phi + (w + c * s2) * s2
    return (5.0 * (p0 + p2) + 8.0 * p1) * h / 18.0, (5.0 * (p0 * p0 + p2 * p2) + 8.0 * p1 * p1) * h / 18.0


@njit(inline="always", **JIT)
def flow_integrals(phi, phi1, v, v1, dt):
    """The trapezoid integrals of phi, phi^2 and v over a flowing step."""
    return 0.5 * (phi + phi1) * dt, 0.5 * (phi * phi + phi1 * phi1) * dt, 0.5 * (v + v1) * dt


@njit(inline="always", **JIT)
def bridge_crossed(u, a):
    """The Brownian-bridge stop test between two samples v, v' > 0: the path touched v = 0 with chance
    exp(-a), a = bridge_rate v v' (tested only for a < BRIDGE_CUTOFF); u is the step's uniform.
    Returns (stopped, the chance), the chance for the expected number of bridge stops."""
    chance = math.exp(-a)
    return u < chance, chance


@njit(inline="always", **JIT)
def tally_extreme(kind, value, n_max, sum_max, n_min, sum_min):
    """The Schmitt trigger's record (kernels.schmitt's `kind`, `value`) added to the counts and sums."""
    if kind > 0:
        return n_max + 1, sum_max + value, n_min, sum_min
    if kind < 0:
        return n_max, sum_max, n_min + 1, sum_min + value
    return n_max, sum_max, n_min, sum_min


@njit(inline="always", **JIT)
def end_flowing_phase(st, acc, duration, tau_cf):
    """A stop ends a flowing phase of length `duration`: one more stop, and an avalanche (at most tau_cf)
    extends the run of successive avalanches, which a continuous-flow episode breaks."""
    acc.stops += 1
    if _flow_ended(acc, duration, tau_cf):
        st.streak += 1
        acc.streak_max = max(acc.streak_max, st.streak)
    else:
        st.streak = 0
    st.flowing = False


@njit(inline="always", **JIT)
def flowing_at_end(st, acc, t, tau_cf):
    """A continuous-flow episode still running at the end of a call counts as one (longest flow, the run
    of avalanches broken)."""
    if st.flowing and t - st.flow_start > tau_cf:
        _flow_ended(acc, t - st.flow_start, tau_cf)
        st.streak = 0


# ------------------------------------------------------------------------ the linearised flow

class LinearExtremes(NamedTuple):
    """The Schmitt extremes and moments of y = phi - phi_CF of the linearised flow over the measured window."""

    n_max: int
    sum_max: float
    n_min: int
    sum_min: float
    y_mean: float
    y_var: float


@njit(**JIT)
def linearised_extremes(gamma, k, Delta, dt, n_transient, n_measured, band, words):
    """The linearised flow about (omega, phi_CF) with siem's step, and its extremes by the same Schmitt trigger
    as the full model's (schmitt, about y = 0 with half-width band): the reference that is scale-free in Delta
    except through band / sigma_y (theory.extremes_width; the linear_width study).

    u = v - omega, y = phi - phi_CF; with the drift linearised, f = -gamma u + k y (Params.linearised):
        u' = u + (-gamma u + k y) dt + Delta sqrt(dt) xi,   y' = y - u' dt,
    xi ~ N(0, 1) from the SFC64 stream in words[0:4, 0] (a lane's normals, _paths.lane_words; numpy's ziggurat).
    Starts at the stationary state's centre (0, 0) and discards n_transient steps."""
    noise = Delta * math.sqrt(dt)
    u, y = 0.0, 0.0
    mode, ext = 0, 0.0
    n_max, sum_max, n_min, sum_min = 0, 0.0, 0, 0.0
    s1, s2 = 0.0, 0.0
    for n in range(n_transient + n_measured):
        u = u + (-gamma * u + k * y) * dt + noise * rng.normal(words, 0, 0)
        y = y - u * dt
        mode, ext, kind, value = schmitt(mode, ext, y, band, -band)
        if n >= n_transient:
            n_max, sum_max, n_min, sum_min = tally_extreme(kind, value, n_max, sum_max, n_min, sum_min)
            s1 += y
            s2 += y * y
    mean = s1 / n_measured
    return LinearExtremes(n_max, sum_max, n_min, sum_min, mean, s2 / n_measured - mean * mean)


SOURCES = (sys.modules[__name__], model, rng, schemes, status)
track_sources(globals(), *SOURCES)
