"""Deterministic study (Delta = 0, paper section 3): Figs. 1 and 2 and omega_T.

Per (model parameters, omega) cell one avalanche from (0, phi_s) is integrated (kernels.avalanche);
the stick-slip cycle is periodic, so one avalanche and the analytic rigid rotation
T_rpr = (phi_s - phi_r)/omega describe it entirely. No seed or Delta dimension: nothing is random.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import kernels as K
from ..errors import SpecError
from ..model import PHI_BOUND
from ..observables import REGIME_FLAGS, rigid_rotation_time, transition_point
from ..schemes import RK4
from ..spec import round_down
from ..status import Status, message
from ..store import cf, label_params

NUMERICS_VERSION = "deterministic-rk4-1"
FP_TOL = 1e-7           # radius of the fixed-point ball that ends an overdamped approach
OMEGA_T_XTOL = 1e-10    # root-finding tolerance on omega_T (well below its step error)


def rk4_config(dt, t_max) -> K.RK4Config:
    return K.RK4Config(dt, t_max, FP_TOL, PHI_BOUND)


def avalanche_cell(cell, cfg: K.RK4Config) -> K.Avalanche:
    """One avalanche of a (model.Coefficients, omega) cell."""
    coefficients, omega = cell
    return K.avalanche(coefficients, omega, cfg)


def omega_T_cell(cell, cfg: K.RK4Config):
    """omega_T for one parameter set, from the sweep's criterion values (cell = coefficients, omega, v_min)."""
    coefficients, omega, v_min = cell

    def criterion(w):
        out = avalanche_cell((coefficients, w), cfg)
        return out.v_min if out.status == Status.OK else np.nan

    return transition_point(criterion, omega, v_min, xtol=OMEGA_T_XTOL)


def check_status(spec, cell, out: K.Avalanche):
    """Turn a kernel failure into a refusal naming the key to change."""
    coefficients, omega = cell
    where = f"at omega={omega:g}, delta={coefficients.delta:g}"
    dt = spec.integrator.dt
    if out.status == Status.UNSTABLE:
        raise SpecError(spec.path, "integrator.dt",
                        f"{message(out.status)} (RK4) {where}: dt={dt:g}, "
                        f"largest stable step is {round_down(RK4.stability / out.rho_max):g}")
    if out.status == Status.DOMAIN_EXIT:
        raise SpecError(spec.path, "sweep.omega",
                        f"{message(out.status)} {where}: phi reaches {PHI_BOUND:.4g} on the start-up from rest")
    if out.status == Status.TIME_LIMIT:
        raise SpecError(spec.path, "integrator.t_max",
                        f"{message(out.status)} {where} (t_max={spec.integrator.t_max:g}); raise t_max")


def build(spec, executor) -> xr.Dataset:
    grid = spec.param_grid()
    omega = spec.sweep.omega
    dt = spec.integrator.dt
    cfg = rk4_config(dt, spec.integrator.t_max)
    cells = [(p.coefficients(), float(w)) for _, p in grid for w in omega]
    outs = executor.map(avalanche_cell, cells, cfg, label="avalanches")
    for cell, out in zip(cells, outs):
        check_status(spec, cell, out)

    shape = tuple(len(getattr(spec.sweep, d)) for d in spec.param_dims) + (len(omega),)
    field = lambda name: np.array([getattr(o, name) for o in outs], dtype=float).reshape(shape)  # noqa: E731
    T_av, phi_r, phi_max, phi_min, v_min, phi_peak = map(field, ("T_av", "phi_r", "phi_max", "phi_min", "v_min",
                                                                 "phi_peak"))
    avalanching = field("stopped").astype(bool)
    for a in (T_av, phi_r, phi_max, phi_min):
        a[~avalanching] = np.nan

    phi_s = np.array([p.phi_s for _, p in grid]).reshape(shape[:-1] + (1,))
    T_rpr = rigid_rotation_time(phi_s, phi_r, omega)
    phi_cf = np.array([p.phi_CF(omega) for _, p in grid]).reshape(shape)

    omega_T = np.array(executor.map(
        omega_T_cell, [(p.coefficients(), omega, v_min.reshape(-1, len(omega))[k])
                       for k, (_, p) in enumerate(grid)], cfg, label="omega_T roots"))

    dims = (*spec.param_dims, "omega")
    ds = xr.Dataset(
        {
            "T_av": cf(T_av, dims, "1", "avalanche duration", comment="time in units of 1/sqrt(g a)"),
            "T_rpr": cf(T_rpr, dims, "1", "duration of the rigid pile rotation"),
            "T": cf(T_av + T_rpr, dims, "1", "period of the stick-slip cycle, T_av + T_rpr"),
            "phi_r": cf(phi_r, dims, "rad", "minimum angle of repose (angle where the avalanche stops)"),
            "phi_max": cf(phi_max, dims, "rad", "maximum inclination during an avalanche"),
            "phi_min": cf(phi_min, dims, "rad", "minimum inclination during an avalanche"),
            "phi_CF": cf(phi_cf, dims, "rad", "continuous-flow inclination, Eq. (6)"),
            "regime": cf(np.where(avalanching, REGIME_FLAGS["avalanching"], REGIME_FLAGS["continuous"])
                         .astype(np.int8), dims, "1", "flow regime from rest at phi_s",
                         flag_values=np.array(list(REGIME_FLAGS.values()), dtype=np.int8),
                         flag_meanings=" ".join(REGIME_FLAGS)),
            "v_min": cf(v_min, dims, "1", "first minimum of v with chi = 1 (omega_T criterion: < 0 stops)",
                        comment="velocity in units of sqrt(g/a)"),
            "phi_peak": cf(phi_peak, dims, "rad", "largest inclination on the path from rest at phi_s",
                           comment="above pi/2 the start-up transient of a fast drum leaves the physical "
                                   "domain; regime, phi_CF and the stick-slip observables are unaffected"),
        },
        coords={"omega": cf(omega, ("omega",), "1", "dimensionless rotation rate of the drum")},
    )
    label_params(ds, spec)
    omega_T_attrs = dict(units="1", long_name="transition rotation rate to continuous flow",
                         comment=f"root of v_min(omega), tolerance {OMEGA_T_XTOL:g}; NaN: no transition")
    if spec.param_dims:
        ds["omega_T"] = xr.DataArray(omega_T.reshape(shape[:-1]), dims=spec.param_dims, attrs=omega_T_attrs)
    else:
        ds.attrs["omega_T"] = float(omega_T[0])
    ds.attrs["Omega0sq_resolved"] = float(grid[0][1].Omega0sq) if len(grid) == 1 else "per parameter set"
    ds.attrs["integrator"] = f"RK4 (order {RK4.order:g}), dt={dt:g}, events located on the step length"
    return ds
