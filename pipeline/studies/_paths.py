"""What the stochastic drivers share: per-cell noise streams, running a path segment, its statistics.

Streams are counter-based (Philox) and keyed by the cell's values, never by its position in the
grid: the same (omega, Delta, seed) cell draws the same numbers whatever else is in the spec,
however the cells are chunked and on however many workers.
"""
from __future__ import annotations

import math

import numpy as np
import xarray as xr

from .. import kernels as K
from ..model import PHI_BOUND
from ..schemes import SIEM
from ..status import Status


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


def noisy_config(p, Delta, dt, band, tau_cf, m_sub=1, bridge=True) -> K.NoisyConfig:
    return K.NoisyConfig(p.phi_s, p.tan_phi_d, p.dOm, Delta, dt, m_sub, bridge, band, tau_cf, PHI_BOUND)


class Path:
    """One path of the noisy model: its state and accumulators (records), its streams and configuration."""

    def __init__(self, params, Delta, dt, band, tau_cf, gauss, unif, m_sub=1, bridge=True):
        self.p = params
        self.cfg = noisy_config(params, Delta, dt, band, tau_cf, m_sub, bridge)
        self.gauss, self.unif = gauss, unif
        self.state = K.new_state(params.phi_s)
        self.acc = K.new_accumulators()

    def set_flowing(self, v, phi):
        """Put the path in flow at (v, phi) now, instead of at rest (convergence and timing runs)."""
        self.state["flowing"], self.state["v"], self.state["phi"] = True, v, phi
        return self

    def run(self, omega, t_stop, level, traj=None, sample_dt=1.0) -> Status:
        if traj is not None:
            self.state["next_sample"] = self.state["t"]   # the sample clock starts with the recording
        return Status(K.evolve(self.state, self.acc, self.gauss, self.unif, self.cfg, omega, t_stop, level,
                               K.NO_TRAJECTORY if traj is None else traj, sample_dt))

    @property
    def t(self) -> float:
        return float(self.state["t"][0])

    @property
    def v(self) -> float:
        return float(self.state["v"][0])

    @property
    def phi(self) -> float:
        return float(self.state["phi"][0])

    @property
    def stops(self) -> int:
        return int(self.acc["stops"][0])

    def reset_statistics(self):
        """Start measuring afresh; the path itself (and its Schmitt state) goes on."""
        self.acc[0] = np.zeros(1, K.ACCUMULATORS)[0]
        self.state["streak"] = 0

    def statistics(self) -> dict:
        a = self.acc[0]
        T = a["time"] if a["time"] > 0 else math.nan   # nothing measured yet: a path that failed in its transient
        mean = a["phi"] / T
        return {
            "phi_mean": mean,
            "phi_std": math.sqrt(max(a["phi2"] / T - mean * mean, 0.0)),
            "v_mean": a["v"] / T,
            "stuck_fraction": a["rest"] / T,
            "n_avalanches": float(a["stops"]),
            "phi_max_mean": a["sum_max"] / a["n_max"] if a["n_max"] else math.nan,
            "phi_min_mean": a["sum_min"] / a["n_min"] if a["n_min"] else math.nan,
            "n_phi_max": float(a["n_max"]),
            "longest_streak": float(a["streak_max"]),
            "longest_flow": a["flow_max"],
        }


def integrator_note(dt) -> str:
    return f"{SIEM.summary} (strong order {SIEM.order:g}), dt={dt:g}"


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
COUNTS = ("n_avalanches", "n_phi_max", "longest_streak")   # integers on disk; -1 marks a failed cell


def statistics_variables(results, names, extra_dims=(), suffix="") -> dict:
    """Per-path statistics over 'cell' (and `extra_dims`), NaN where a cell failed; counts encoded as integers."""
    out = {}
    failed = np.array([r["status"] != Status.OK for r in results])
    for name in names:
        values = np.array([r[name] for r in results], dtype=float)
        values[failed] = np.nan
        units, long_name = STAT_ATTRS[name]
        da = xr.DataArray(values, dims=("cell", *extra_dims), attrs={"units": units, "long_name": long_name + suffix})
        if name in COUNTS:
            da.encoding.update(dtype="int32", _FillValue=np.int32(-1))
        out[name] = da
    return out
