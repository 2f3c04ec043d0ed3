"""The scalar reference kernel: one noisy path of Eqs. (4)-(5) with numpy Generators for its streams.

No study runs it. The lanes (ensemble.evolve_lanes) are tested against it on the same streams, and the
benchmark times it as the previous production kernel. Every step goes through the same inline helpers
as the lanes (kernels.py), so what differs between the two is only the order of work: one path at a
time, the hot values in locals, libm's sin and cos, numpy's own generators.
"""
import math
import sys
from typing import NamedTuple

import numpy as np
from numba import njit

from . import kernels, model, schemes, status
from .jitcache import track_sources
from .kernels import (ACCUMULATORS, BRIDGE_CUTOFF, JIT, STATE, PathConfig, bridge_crossed, bridge_rate, drift, drum_rate,
                      end_flowing_phase, flow_integrals, flowing_at_end, record_sample, relaxation_rate,
                      rest_integrals, rest_phase, schmitt, tally_extreme)
from .schemes import SIEM
from .status import Status


class NoisyConfig(NamedTuple):
    """What stays fixed along one path: its model coefficients and noise, and what every path shares."""

    phi_s: float
    tan_phi_d: float
    dOm: float
    Delta: float
    path: PathConfig


def new_state(phi0, t0=0.0):
    """A pile at rest at phi0 at time t0 (a one-element STATE array)."""
    st = np.zeros(1, STATE)
    st["t"], st["phi"], st["next_sample"] = t0, phi0, t0
    return st


def new_accumulators():
    return np.zeros(1, ACCUMULATORS)


@njit(**JIT)
def evolve(state, accumulators, gauss, unif, cfg, omega, t_stop, level, traj, sample_dt, omega_rate=0.0):
    """Advance one path of Eqs. (4)-(5) with Langevin force to t_stop; returns a Status.

    state, accumulators: one-element STATE and ACCUMULATORS arrays, updated in place;
    gauss, unif: numpy Generators for the normals and the bridge uniforms; cfg: NoisyConfig;
    traj: (n, 3) array of (t, v, phi) samples every sample_dt (NO_TRAJECTORY: none). The drum turns at
    kernels.drum_rate(omega, omega_rate, t) = omega + omega_rate t: constant by default, a ramp otherwise.

    Flowing (chi = 1): semi-implicit Euler-Maruyama, v first, then phi with the new v,
        v'   = v + drift(v, phi) dt + Delta sqrt(dt) xi,     xi ~ N(0, 1) from `gauss`
        phi' = phi + (omega(t + dt/2) - v') dt      (on a ramp omega's exact mean over the step)
    With cfg.path.explicit, explicit Euler-Maruyama instead: phi' = phi + (omega - v) dt (a reading of
    the paper, studies/readings.py).
    Strong order 1 (the noise is additive while flowing). Updating phi with the new v keeps the
    weakly damped oscillation about (omega, phi_CF) damped; explicit Euler anti-damps it
    whenever dt > gamma/k. xi is the sum of m_sub standard normals over sqrt(m_sub), so coarse
    steps can share one Brownian path with a finer ladder.
    Sticking: a path with phi <= phi_s sticks when v' <= 0, or, with the Brownian-bridge
    probability exp(-bridge_rate v v') that v touched 0 in between, by a uniform from `unif`
    (without cfg.bridge stops are missed at O(sqrt(dt))). At rest (chi = 0) phi rises rigidly at
    rate omega up to phi_s, integrated exactly. Delta = 0 draws nothing.
    Statistics of t in [start, t_stop] go into the accumulators: time integrals of phi, phi^2, v
    (trapezoid), rest time, stops, Schmitt extremes about `level` +- cfg.band, the longest run of
    avalanches whose flowing phase lasts at most cfg.tau_cf.
    """
    st = state[0]
    acc = accumulators[0]
    run = cfg.path
    phi_s, tan_phi_d, dOm, Delta, dt, m_sub = cfg.phi_s, cfg.tan_phi_d, cfg.dOm, cfg.Delta, run.dt, run.m_sub
    bridge, tau_cf, phi_bound, explicit = run.bridge, run.tau_cf, run.phi_bound, run.explicit
    t, v, phi = st.t, st.v, st.phi
    mode, ext = st.mode, st.ext
    # Hot accumulators in locals (records may alias, so numba would store them every step).
    a_time, a_phi, a_phi2, a_v, a_peak, a_noise = 0.0, 0.0, 0.0, 0.0, acc.phi_peak, 0.0
    n_max, sum_max, n_min, sum_min = 0, 0.0, 0, 0.0
    noise = Delta * math.sqrt(dt / m_sub)
    rate = bridge_rate(Delta, dt) if Delta > 0.0 else 0.0
    upper, lower = level + run.band, level - run.band
    record = traj.shape[0] > 0
    status = Status.OK
    t_last = t_stop - 0.5 * dt   # end within half a step of t_stop: no extra step from round-off in t
    while t < t_last:
        if not st.flowing:
            # Rigid rotation at rest: phi(t) = phi + the drum's turn since t0, exactly.
            tau, phi1 = rest_phase(phi, phi_s, omega, omega_rate, t, t_stop)
            dphi, dphi2 = rest_integrals(phi, phi1, tau, drum_rate(omega, omega_rate, t), omega_rate)
            a_time += tau
            acc.rest += tau
            a_phi += dphi
            a_phi2 += dphi2
            mode, ext, kind, value = schmitt(mode, ext, phi1, upper, lower)
            n_max, sum_max, n_min, sum_min = tally_extreme(kind, value, n_max, sum_max, n_min, sum_min)
            if record:
                record_sample(st, traj, t + tau, 0.0, phi1)
                st.next_sample = t + tau + sample_dt
            t, phi = t + tau, phi1
            if phi >= phi_s:
                phi = phi_s
                st.flowing, st.flow_start = True, t
            continue
        s, c = math.sin(phi), math.cos(phi)
        if dt * relaxation_rate(v, c, dOm) > SIEM.stability:
            status = Status.UNSTABLE
            break
        v1 = v + drift(v, s, c, tan_phi_d, dOm) * dt
        if Delta > 0.0:
            xi = gauss.standard_normal()
            for _ in range(m_sub - 1):
                xi += gauss.standard_normal()
            v1 += noise * xi
            a_noise += noise * xi
        phi1 = phi + (drum_rate(omega, omega_rate, t + 0.5 * dt) - (v if explicit else v1)) * dt
        if not (-phi_bound < phi1 < phi_bound):   # also catches NaN
            status = Status.DOMAIN_EXIT
            break
        stop = False
        if phi1 <= phi_s:
            if v1 <= 0.0:
                stop = True
            elif bridge and Delta > 0.0 and v > 0.0:
                a = rate * v * v1
                if a < BRIDGE_CUTOFF:
                    stop, chance = bridge_crossed(unif.random(), a)
                    acc.bridge += chance
        if stop:
            v1 = 0.0
        dphi, dphi2, dv = flow_integrals(phi, phi1, v, v1, dt)
        a_time += dt
        a_phi += dphi
        a_phi2 += dphi2
        a_v += dv
        a_peak = max(a_peak, phi1)
        mode, ext, kind, value = schmitt(mode, ext, phi1, upper, lower)
        n_max, sum_max, n_min, sum_min = tally_extreme(kind, value, n_max, sum_max, n_min, sum_min)
        t, v, phi = t + dt, v1, phi1
        if stop:
            end_flowing_phase(st, acc, t - st.flow_start, tau_cf)
        if record and t >= st.next_sample:
            record_sample(st, traj, t, v, phi)
            st.next_sample += sample_dt
    flowing_at_end(st, acc, t, tau_cf)
    st.t, st.v, st.phi, st.mode, st.ext = t, v, phi, mode, ext
    acc.time += a_time
    acc.phi += a_phi
    acc.phi2 += a_phi2
    acc.v += a_v
    acc.phi_peak = a_peak
    acc.noise += a_noise
    acc.n_max += n_max
    acc.sum_max += sum_max
    acc.n_min += n_min
    acc.sum_min += sum_min
    return status


SOURCES = (sys.modules[__name__], kernels, model, schemes, status)
track_sources(globals(), *SOURCES)
