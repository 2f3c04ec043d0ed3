"""What the stochastic drivers share: per-cell noise streams, ensembles of paths in lanes, their statistics.

Streams are keyed by the cell's values, never by its position in the grid: the same (omega, Delta,
seed) cell draws the same numbers whatever else is in the spec, however the cells are chunked, on
however many workers, and whichever cells share its lanes.
"""
from __future__ import annotations

import math

import numpy as np

from .. import ensemble as E
from .. import kernels as K
from .. import reference as R
from .. import rng, seeding
from ..model import PHI_BOUND
from ..status import Status


def value_key(x: float) -> int:
    """An exact integer key for a float (its IEEE-754 bits)."""
    return int(np.float64(x).view(np.uint64))


def stream_seeds(base_seed: int, *values):
    """The two SeedSequences of one cell: Gaussian increments and bridge uniforms.

    Separate streams keep the Gaussian sequence aligned across step sizes (the bridge test
    draws a uniform only sometimes), which is what a shared Brownian path needs.
    """
    key = tuple(value_key(v) if isinstance(v, float) else int(v) for v in values)
    gauss, unif = np.random.SeedSequence(base_seed, spawn_key=key).spawn(2)
    return gauss, unif


def stream_words(keys) -> np.ndarray:
    """(n, 2, 4): the SFC64 state words of stream_seeds(base_seed, *values) for each (base_seed, values) of
    `keys`, made over all of them at once (seeding.py; the same words, 4x faster than one by one)."""
    out = np.empty((len(keys), 2, rng.WORDS), dtype=np.uint64)
    by_base = {}
    for i, (base_seed, values) in enumerate(keys):
        by_base.setdefault(int(base_seed), []).append(i)
    for base_seed, rows in by_base.items():
        out[rows] = seeding.stream_states(base_seed, [tuple(value_key(v) if isinstance(v, float) else int(v)
                                                            for v in keys[i][1]) for i in rows])
    return out


def lane_words(keys) -> np.ndarray:
    """(ensemble.STREAM_WORDS, n): the streams of each (base_seed, values) of `keys` as the columns a lane
    keeps, its normals' words at ensemble.GAUSS and its uniforms' at ensemble.UNIF (the lanes, the
    splitting replicas and the linearised flow all draw from these)."""
    states = stream_words(keys)
    words = np.empty((E.STREAM_WORDS, len(keys)), dtype=np.uint64)
    words[E.GAUSS:E.GAUSS + rng.WORDS] = states[:, 0, :].T
    words[E.UNIF:E.UNIF + rng.WORDS] = states[:, 1, :].T
    return words


def streams(base_seed: int, *values):
    """The cell's two streams as numpy Generators: the very numbers its lanes draw (rng.py), for the
    scalar reference kernel in tests and the benchmark."""
    return tuple(np.random.Generator(np.random.SFC64(s)) for s in stream_seeds(base_seed, *values))


class Paths:
    """n paths of the noisy model in the lanes of one ensemble (ensemble.evolve_lanes).

    params, Delta: one model.Params and one noise strength per path (or one for all); keys: per path,
    (base_seed, values) of its streams (stream_seeds); explicit: explicit Euler-Maruyama instead of siem.
    Every path starts at rest at its phi_s, t = 0.
    """

    def __init__(self, params, Delta, dt, band, tau_cf, keys, m_sub=1, bridge=True, explicit=False):
        n = len(keys)
        params = params if isinstance(params, (list, tuple)) else [params] * n
        Delta = np.broadcast_to(np.asarray(Delta, dtype=float), (n,))
        self.params = params
        self.cfg = E.EnsembleConfig(dt, m_sub, bridge, band, tau_cf, PHI_BOUND, explicit)
        self.states, self.accs, self.lanes, self.words = E.new_lanes(n)
        self.lanes["traj_row"] = self.lanes["phase_row"] = -1
        for i, (p, D) in enumerate(zip(params, Delta)):
            E.lane_constants(self.lanes, i, p, float(D), dt, m_sub)
            self.states[i]["phi"] = p.phi_s
        self.words[:] = lane_words(keys)   # the streams of stream_seeds, for all lanes at once
        self.traj, self.sample_dt = np.zeros((0, 0, 3)), 1.0
        self.phases = np.zeros((0, 0, 2))

    def __len__(self):
        return len(self.states)

    def set_flowing(self, v, phi):
        """Put every path in flow at (v, phi) now, instead of at rest (convergence and timing runs)."""
        self.states["flowing"], self.states["v"], self.states["phi"] = True, v, phi
        return self

    def record(self, rows, n_samples, sample_dt):
        """Paths `rows` (indices) sample (t, v, phi) every sample_dt from now, up to n_samples each."""
        self.traj = np.full((len(rows), n_samples, 3), np.nan)
        self.sample_dt = sample_dt
        for r, i in enumerate(rows):
            self.lanes[i]["traj_row"] = r
            self.states[i]["next_sample"] = self.states[i]["t"]   # the sample clock starts with the recording
        return self.traj

    def log_phases(self, capacity):
        """Every path logs the (start, end) times of its flowing phases that end in a stop, up to
        `capacity` per run (Paths.run returns them); the phase still flowing at the end is in the state."""
        self.phases = np.zeros((len(self), capacity, 2))
        self.lanes["phase_row"] = np.arange(len(self))
        return self

    def take_phases(self) -> list[np.ndarray]:
        """The phases logged since the last call, per path, and the log emptied; refuses (RuntimeError) if a
        path had more than the capacity, since its log would be incomplete."""
        n = self.lanes["n_phases"]
        if np.any(n > self.phases.shape[1]):
            raise RuntimeError(f"a path ended {int(n.max())} flowing phases in one run, more than the log holds "
                               f"({self.phases.shape[1]}); run shorter segments")
        out = [self.phases[i, :k].copy() for i, k in enumerate(n)]
        self.lanes["n_phases"] = 0
        return out

    def run(self, omega, t_stop, level, omega_rate=0.0) -> np.ndarray:
        """Advance every path still OK to t_stop at drum rate omega + omega_rate t (t the paths' time: a
        constant drum by default, a ramp otherwise), extremes about level (scalars or one per path); returns
        each path's Status as an array."""
        self.lanes["omega"], self.lanes["omega_rate"] = omega, omega_rate
        self.lanes["t_stop"], self.lanes["level"] = t_stop, level
        E.evolve_lanes(self.states, self.accs, self.lanes, self.words, self.cfg, self.traj, self.sample_dt,
                       self.phases)
        return self.lanes["status"].copy()

    @property
    def status(self) -> np.ndarray:
        return self.lanes["status"]

    @property
    def t(self) -> np.ndarray:
        return self.states["t"]

    @property
    def v(self) -> np.ndarray:
        return self.states["v"]

    @property
    def phi(self) -> np.ndarray:
        return self.states["phi"]

    @property
    def stops(self) -> np.ndarray:
        return self.accs["stops"]

    def reset_statistics(self):
        """Start measuring afresh; the paths themselves (and their Schmitt states) go on."""
        self.accs[:] = np.zeros(1, K.ACCUMULATORS)[0]
        self.states["streak"] = 0

    def statistics(self) -> list[dict]:
        return [statistics(a) for a in self.accs]


def statistics(a) -> dict:
    """The per-path statistics of one ACCUMULATORS record."""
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
        "bridge_stops_expected": a["bridge"],
    }


class ReferencePath:
    """One path on the scalar kernel (reference.evolve): the reference the ensemble is tested against,
    and the previous kernel the benchmark compares with. No study uses it."""

    def __init__(self, params, Delta, dt, band, tau_cf, gauss, unif, m_sub=1, bridge=True, explicit=False):
        self.p = params
        self.cfg = R.NoisyConfig(params.phi_s, params.tan_phi_d, params.dOm, Delta,
                                 K.PathConfig(dt, m_sub, bridge, band, tau_cf, PHI_BOUND, explicit))
        self.gauss, self.unif = gauss, unif
        self.state = R.new_state(params.phi_s)
        self.acc = R.new_accumulators()
        self.traj, self.sample_dt = K.NO_TRAJECTORY, 1.0

    def set_flowing(self, v, phi):
        self.state["flowing"], self.state["v"], self.state["phi"] = True, v, phi
        return self

    def record(self, n_samples, sample_dt):
        """Sample (t, v, phi) every sample_dt from now, up to n_samples (as Paths.record, for one path)."""
        self.traj, self.sample_dt = np.full((n_samples, 3), np.nan), sample_dt
        self.state["next_sample"] = self.state["t"]
        return self.traj

    def run(self, omega, t_stop, level, omega_rate=0.0) -> Status:
        return Status(R.evolve(self.state, self.acc, self.gauss, self.unif, self.cfg, omega, t_stop, level,
                               self.traj, self.sample_dt, omega_rate))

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
        self.acc[0] = np.zeros(1, K.ACCUMULATORS)[0]
        self.state["streak"] = 0

    def statistics(self) -> dict:
        return statistics(self.acc[0])
