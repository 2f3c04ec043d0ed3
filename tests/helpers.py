"""What several test modules share: an independent scipy reference, small specs, kernel shortcuts."""
from __future__ import annotations

import hashlib
import math
import textwrap
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.integrate import solve_ivp

from pipeline.cli import main
from pipeline.model import Params
from pipeline.studies import deterministic as D
from pipeline.studies._paths import Paths, ReferencePath, streams

PAPER = Params(0.87, 0.77, 0.1)
MODEL = "[model]\nphi_s = 0.87\nphi_d = 0.77\ndelta = 0.1\n"   # PAPER as a spec section
BAND, TAU_CF = 0.01, 50.0   # the canonical observables


def reference_avalanche(omega, phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=None):
    """Independent reference: scipy DOP853 at tight tolerance with events, chi = 1 flow from (0, phi_s).

    Eq. (4) is written out here from the paper, not taken from pipeline.model. Returns a dict with
    T_av, phi_r (first v -> 0), phi_max, phi_min (v = omega crossings), v_min.
    """
    Om = 1 / math.cos(phi_d) if Omega0sq is None else Omega0sq

    def rhs(t, y):
        v, p = y
        return [math.cos(p) * (math.tan(p) - math.tan(phi_d) - delta * Om * v * v), omega - v]

    stop = lambda t, y: y[0]  # noqa: E731
    stop.direction = -1
    phi_ev = lambda t, y: y[0] - omega  # noqa: E731
    vmin = lambda t, y: rhs(t, y)[0]  # noqa: E731
    vmin.direction = 1
    vmin.terminal = True
    s = solve_ivp(rhs, (0, 200), [0.0, phi_s], method="DOP853", rtol=1e-13, atol=1e-14,
                  events=[stop, phi_ev, vmin])
    out = dict(T_av=math.nan, phi_r=math.nan, v_min=s.y_events[2][0][0])
    if s.t_events[0].size:
        out["T_av"], out["phi_r"] = s.t_events[0][0], s.y_events[0][0][1]
    phis = s.y_events[1][:, 1]
    out["phi_max"], out["phi_min"] = (phis[0], phis[1]) if len(phis) >= 2 else (math.nan, math.nan)
    return out


def avalanche(omega, dt=0.005, phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=None, t_max=1e4):
    """The deterministic study's kernel call for one omega: a kernels.Avalanche."""
    p = Params(phi_s, phi_d, delta, Omega0sq)
    return D.avalanche_cell((p.coefficients(), omega), D.rk4_config(dt, t_max))


def noisy_path(omega, Delta, seed, dt, p=PAPER, base_seed=1, m_sub=1, band=BAND, tau_cf=TAU_CF, explicit=False):
    """A path of the scalar reference kernel at rest at phi_s on the streams of cell (omega, Delta, seed),
    and its two generators."""
    g, u = streams(base_seed, omega, Delta, seed)
    return ReferencePath(p, Delta, dt, band, tau_cf, g, u, m_sub=m_sub, explicit=explicit), g, u


def noisy_lanes(omega, Delta, seeds, dt, p=PAPER, base_seed=1, m_sub=1, band=BAND, tau_cf=TAU_CF, explicit=False):
    """Lanes of the production (lockstep) kernel on the streams of cells (omega, Delta, seed) for each seed."""
    return Paths(p, Delta, dt, band, tau_cf, [(base_seed, (omega, Delta, s)) for s in seeds], m_sub=m_sub,
                 explicit=explicit)


def stored_cells(db) -> int:
    """Rows in a cell store file, read by SQLite directly (a process may be writing it): 0 before it exists."""
    import sqlite3

    if not Path(db).exists():
        return 0
    with sqlite3.connect(db, timeout=30) as c:
        try:
            return c.execute("SELECT COUNT(*) FROM cells").fetchone()[0]
        except sqlite3.OperationalError:
            return 0


def write_spec(folder, text, name="spec.toml"):
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def linearised(omega, p=PAPER, h=1e-6):
    """(gamma, k) = (-df/dv, df/dphi) at (omega, phi_CF), by central differences of Eq. (4) as printed:
    independent of the model's closed forms."""
    c = float(p.phi_CF(omega))
    f = lambda v, phi: math.cos(phi) * (math.tan(phi) - p.tan_phi_d - p.dOm * v * v)  # noqa: E731
    return -(f(omega + h, c) - f(omega - h, c)) / (2 * h), (f(omega, c + h) - f(omega, c - h)) / (2 * h)


def linearised_variances(omega, Delta, p=PAPER):
    """Stationary (Var(phi), Var(v)) of the flow linearised about (omega, phi_CF), from the continuous
    Lyapunov equation with a finite-difference Jacobian: independent of theory.ou_variances' closed form."""
    from scipy.linalg import solve_continuous_lyapunov

    gamma, k = linearised(omega, p)
    A = np.array([[-gamma, k], [-1.0, 0.0]])         # d(v, phi)/dt, linearised
    Q = np.array([[Delta**2, 0.0], [0.0, 0.0]])      # noise enters v only
    cov = solve_continuous_lyapunov(A, -Q)
    return cov[1, 1], cov[0, 0]                      # Var(phi), Var(v)


SMALL_DETERMINISTIC = """\
name = "det_small"
study = "deterministic"
""" + MODEL + """[sweep]
omega = { start = 0.02, stop = 0.6, num = 12 }
[integrator]
dt = 0.01
"""


# ------------------------------------------------------------------------ the regression cases
# Tiny specs of every study (tests/test_regression.py records their numbers; other modules run them too).

VALUES = Path(__file__).parent / "regression" / "values.json"
TIMINGS = ("wall_time", "wall_time_flow")   # machine-dependent, not numbers of the model
# Inputs a dataset echoes as coordinates (attributes before issue 8): the spec's values, not computed ones.
ECHOED = ("phi_s", "phi_d", "delta", "Omega0sq")
INLINE = 48                                  # longer arrays are stored as a digest of their hex values

CASES = {
    # stick-slip, a near-tangential stop, continuous flow, a start-up past pi/2; omega_T from the root
    "deterministic": ("deterministic", MODEL + """
        [sweep]
        omega = [0.05, 0.2, 0.3, 1.0]
        [integrator]
        dt = 0.01
        """),
    # stick-slip with bridge stops and Schmitt extremes, continuous flow, Delta = 0, a trajectory
    "noisy": ("noisy", MODEL + """
        [sweep]
        omega = [0.1, 0.6]
        Delta = [0.0, 0.05]
        seeds = 2
        base_seed = 5
        [integrator]
        dt = 2e-3
        t_end = 60
        transient = 10
        [output]
        trajectories = [{ omega = 0.1, Delta = 0.05, seed = 1 }]
        trajectory_dt = 0.1
        trajectory_t = 10
        """),
    "ramp": ("ramp", MODEL + """
        [sweep]
        Delta = [0.0, 0.05]
        seeds = 1
        base_seed = 9
        [ramp]
        omega = { start = 0.15, stop = 0.3, num = 4 }
        time_per_step = 15
        [integrator]
        dt = 2e-3
        """),
    # omega_T of each deterministic scheme at two steps
    "schemes": ("schemes", MODEL + """
        [sweep]
        omega = { start = 0.1, stop = 0.6, num = 6 }
        [integrator]
        schemes = ["rk4", "euler", "semi_implicit_euler"]
        dt = [0.01, 0.04]
        """),
    # a continuous deterministic up-ramp, two rates
    "continuous_ramp": ("continuous_ramp", MODEL + """
        [ramp]
        epsilon = [1e-3, 3e-4]
        """),
    # intermittent and continuous flow, the phase log in segments, two definitions of continuous flow
    "phase": ("phase", MODEL + """
        [sweep]
        omega = [0.25, 0.5]
        Delta = [0.1]
        seeds = 2
        base_seed = 4
        [integrator]
        dt = 2e-3
        t_end = 700
        transient = 100
        [phases]
        cf_duration = [10, 30]
        criterion = [5, 20]
        run_length = [200, 600]
        """),
    # one short ladder of each integrator, with and without the bridge
    "accuracy": ("accuracy", MODEL + """
        [rk4]
        omega = 0.15
        dt = [0.04, 0.02]
        reference_dt = 5e-3
        repeats = 1
        [siem]
        Delta = 0.05
        base_seed = 3
        fine_dt = 1e-3
        levels = [8, 4]
        flow_seeds = 2
        flow_t = 2.048
        stop_trials = 40
        stop_t = 1.28
        variance_seeds = 2
        variance_t = 40.96
        """),
    # escape (with its flux) and capture by splitting, at a modest barrier
    "escape": ("escape", MODEL + """
        [sweep]
        omega = [0.4]
        Delta = [0.05]
        seeds = 1
        base_seed = 10
        [escape]
        replicas = 20
        killed = 4
        runs = 2
        levels = 20
        flux_lanes = 4
        flux_time = 50
        cf_duration = 20
        """),
    # capture into the basin by splitting on its depth, below omega_T
    "capture": ("capture", MODEL + """
        [sweep]
        omega = [0.2]
        Delta = [0.004]
        seeds = 1
        base_seed = 13
        [capture]
        replicas = 20
        killed = 4
        runs = 2
        levels = 50
        """),
    # continuous ramps up and back down, noiseless and noisy, at two rates: windows, switch points, loop areas
    "hysteresis": ("hysteresis", MODEL + """
        [sweep]
        Delta = [0.0, 0.05]
        seeds = 2
        base_seed = 22
        [hysteresis]
        epsilon = [2e-3, 5e-3]
        omega_low = 0.15
        omega_high = 0.35
        windows = 4
        [integrator]
        dt = 2e-3
        """),
    # the two actions on either side of omega*, and omega* between them
    "actions": ("actions", MODEL + """
        [sweep]
        omega = [0.11, 0.13]
        """),
    # the linearised flow at two Deltas: the trigger's fixed band in its extremes
    "linear_width": ("linear_width", MODEL + """
        [sweep]
        omega = [0.6, 1.0]
        Delta = [0.05, 0.1]
        seeds = 2
        base_seed = 8
        [integrator]
        t_end = 300
        transient = 50
        """),
    # both deltas, both schemes, both noise conventions: stick-slip, intermittent and continuous flow
    "readings": ("readings", """
        [model]
        phi_s = 0.87
        phi_d = 0.77
        [sweep]
        delta = [0.1, 0.0293]
        omega = [0.25, 1.0]
        Delta = [0.05]
        seeds = 2
        base_seed = 6
        [readings]
        scheme = ["siem", "euler_maruyama"]
        dt = [2e-3, 0.036]
        t_end = 300
        transient = 50
        criterion = [5, 20]
        omega_T_grid = { start = 0.1, stop = 1.0, num = 10 }
        """),
}


def _hex(values) -> list[str]:
    return [float(x).hex() for x in np.asarray(values, dtype=float).ravel()]


def numbers(ds: xr.Dataset) -> dict:
    """Every number of a dataset by name: its values as float.hex (or their digest), coordinates included."""
    out = {}
    for name in sorted(ds.variables):
        var = ds[name]
        if name in TIMINGS or var.dtype.kind not in "fiub" or (name in ECHOED + ("time_per_step",)
                                                                 and name not in ds.dims):
            continue
        # One canonical order whatever the dimension order: sorted dimension names.
        values = _hex(var.transpose(*sorted(var.dims)).values)
        out[name] = values if len(values) <= INLINE else "sha256:" + hashlib.sha256(
            " ".join(values).encode()).hexdigest()
    return out


def run_case(case, folder, cache=False) -> dict:
    """The numbers of a case's dataset, run through the CLI in `folder` (its own results folder); without
    the cell store unless `cache`, so that the numbers are always computed by the code under test."""
    study, body = CASES[case]
    spec = folder / f"{case}.toml"
    spec.write_text(f'name = "{case}"\nstudy = "{study}"\n' + textwrap.dedent(body))
    out = folder / f"{case}.nc"
    args = ["--results", str(folder / "results"), "run", str(spec), "--out", str(out), "--workers", "2", "--force"]
    assert main(args + ([] if cache else ["--no-cache"])) == 0
    with xr.open_dataset(out) as ds:
        return numbers(ds.load())




# A small variant of experiments/accuracy.toml: steps 0.016 .. 0.002 against 2.5e-4.
ACCURACY_SMALL = """\
name = "accuracy"
study = "accuracy"
""" + MODEL + """[rk4]
omega = 0.15
dt = [0.04, 0.02, 0.01, 0.005]
reference_dt = 5e-4
repeats = 2
[siem]
Delta = 0.05
base_seed = 3
fine_dt = 2.5e-4
levels = [64, 32, 16, 8]
flow_seeds = 64
flow_t = 10.24
stop_trials = 8000
stop_t = 1.28
variance_seeds = 2
variance_t = 160.0
"""


# ------------------------------------------------------------------------ a small noisy spec, to format

NOISY = """name = "noisy"
study = "noisy"
""" + MODEL + """[sweep]
omega = {omega}
Delta = {Delta}
seeds = {seeds}
base_seed = 3
[integrator]
dt = {dt}
t_end = {t_end}
transient = 10
[observables]
avalanche_criterion = {criterion}
[output]
trajectories = {trajectories}
trajectory_t = 5
"""


def noisy(omega="[0.1, 0.3]", Delta="[0.05]", seeds=3, t_end=40, criterion=200, trajectories="[]", dt=2e-3):
    return NOISY.format(omega=omega, Delta=Delta, seeds=seeds, t_end=t_end, criterion=criterion,
                        trajectories=trajectories, dt=dt)


