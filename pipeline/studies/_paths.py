"""What the stochastic drivers share: per-cell noise streams, running a path segment, its statistics.

Streams are counter-based (Philox) and keyed by the cell's values, never by its position in the
grid: the same (omega, Delta, seed) cell draws the same numbers whatever else is in the spec,
however the cells are chunked and on however many workers.
"""
from __future__ import annotations

import math

import numpy as np

from .. import kernels as K
from ..spec import SpecError

PHI_BOUND = math.pi   # as in the deterministic study: pi/2 may be passed by a fast start-up


def value_key(x: float) -> int:
    """An exact integer key for a float (its IEEE-754 bits)."""
    return int(np.float64(x).view(np.uint64))


def streams(base_seed: int, *values):
    """Two independent Philox generators for one cell: Gaussian increments and bridge uniforms.

    Separate streams keep the Gaussian sequence aligned across step sizes (the bridge test
    draws a uniform only sometimes), which is what a shared Brownian path needs.
    """
    key = tuple(value_key(v) if isinstance(v, float) else int(v) for v in values)
    gauss, unif = np.random.SeedSequence(base_seed, spawn_key=key).spawn(2)
    return np.random.Generator(np.random.Philox(gauss)), np.random.Generator(np.random.Philox(unif))


class Path:
    """One path of the noisy model: state, accumulators and the constants evolve() needs."""

    def __init__(self, params, Delta, dt, observables, gauss, unif, m_sub=1, bridge=True):
        self.p = params
        self.Delta, self.dt, self.m_sub, self.bridge = Delta, dt, m_sub, bridge
        self.band, self.tau_cf = observables["extrema_band"], observables["cf_duration"]
        self.gauss, self.unif = gauss, unif
        self.st = K.new_state(params.phi_s, 0.0)
        self.acc = np.zeros(K.ACC_SIZE)
        self.no_traj = np.zeros((0, 3))

    def set_flowing(self, v, phi):
        """Put the path in flow at (v, phi) now, instead of at rest (convergence and timing runs)."""
        self.st[K.ST_FLOWING], self.st[K.ST_V], self.st[K.ST_PHI] = 1.0, v, phi
        return self

    def run(self, omega, t_stop, level, traj=None, sample_dt=1.0):
        p = self.p
        if traj is not None:
            self.st[K.ST_NEXT_SAMPLE] = self.st[K.ST_T]   # the sample clock starts with the recording
        status = K.evolve(self.st, self.acc, self.gauss, self.unif, p.phi_s, p.tan_phi_d, p.dOm, omega,
                          self.Delta, self.dt, self.m_sub, self.bridge, t_stop, level, self.band, self.tau_cf,
                          PHI_BOUND, self.no_traj if traj is None else traj, sample_dt)
        return status

    def reset_statistics(self):
        """Start measuring afresh; the path itself (and its Schmitt state) goes on."""
        self.acc[:] = 0.0
        self.st[K.ST_STREAK] = 0.0

    def statistics(self) -> dict:
        a = self.acc
        T = a[K.ACC_TIME]
        mean = a[K.ACC_PHI] / T
        return {
            "phi_mean": mean,
            "phi_std": math.sqrt(max(a[K.ACC_PHI2] / T - mean * mean, 0.0)),
            "v_mean": a[K.ACC_V] / T,
            "stuck_fraction": a[K.ACC_REST] / T,
            "n_avalanches": a[K.ACC_STOPS],
            "phi_max_mean": a[K.ACC_SUMMAX] / a[K.ACC_NMAX] if a[K.ACC_NMAX] else math.nan,
            "phi_min_mean": a[K.ACC_SUMMIN] / a[K.ACC_NMIN] if a[K.ACC_NMIN] else math.nan,
            "n_phi_max": a[K.ACC_NMAX],
            "longest_streak": a[K.ACC_STREAK_MAX],
            "longest_flow": a[K.ACC_FLOW_MAX],
        }


def integrator_note(dt) -> str:
    return (f"semi-implicit Euler-Maruyama (strong order {K.NOISY_ORDER}) with Brownian-bridge stop "
            f"detection, dt={dt:g}")


def check_status(spec, status, where):
    if status == K.UNSTABLE:
        raise SpecError(spec.path, "integrator.dt",
                        f"dt={spec.integrator['dt']:g} is beyond the stability limit of the explicit "
                        f"velocity update {where} (dt * 2 delta Omega0sq |v| cos(phi) > {K.EM_STABLE:g}); "
                        f"reduce dt")
    if status == K.DOMAIN:
        raise SpecError(spec.path, "sweep.Delta",
                        f"phi reached {PHI_BOUND:.4g} {where}: outside the model's domain")


# CF attributes of the per-path statistics, shared by the noisy and ramp datasets.
STAT_ATTRS = {
    "phi_mean": ("rad", "time average of phi (rest phases included)"),
    "phi_std": ("rad", "standard deviation of phi in time"),
    "v_mean": ("1", "time average of v"),
    "stuck_fraction": ("1", "fraction of time at rest"),
    "n_avalanches": ("1", "number of stops"),
    "phi_max_mean": ("rad", "mean maximum of phi between crossings of the band phi_CF +- extrema_band"),
    "phi_min_mean": ("rad", "mean minimum of phi between crossings of the band phi_CF +- extrema_band"),
    "n_phi_max": ("1", "number of maxima of phi behind phi_max_mean"),
    "longest_streak": ("1", "longest run of successive avalanches (no flowing phase longer than cf_duration)"),
    "longest_flow": ("1", "longest flowing phase (time)"),
}
