"""What the lane-based studies (noisy, ramp, phase) share without their kernels: the integrator's note and
the per-path statistics as labelled variables. Light to import (no numba): a study module imports it at
the top, and the lanes (_paths) only inside its compute.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from ..schemes import SIEM
from ..status import Status


def integrator_note(dt) -> str:
    return f"{SIEM.summary} (strong order {SIEM.order:g}), dt={dt:g}, lockstep lanes, SFC64 streams"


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
    "bridge_stops_expected": ("1", "sum of the Brownian-bridge crossing chances over the steps that test "
                                   "one: the expected number of bridge stops"),
}
COUNTS = ("n_avalanches", "n_phi_max", "longest_streak")   # integers on disk; -1 marks a failed cell


def statistics_variables(results, names, extra_dims=(), suffix="", attrs=STAT_ATTRS) -> dict:
    """Per-path statistics over 'cell' (and `extra_dims`), NaN where a cell failed; counts encoded as integers.
    attrs: name -> (units, long_name)."""
    out = {}
    failed = np.array([r["status"] != Status.OK for r in results])
    for name in names:
        values = np.array([r[name] for r in results], dtype=float)
        values[failed] = np.nan
        units, long_name = attrs[name]
        da = xr.DataArray(values, dims=("cell", *extra_dims), attrs={"units": units, "long_name": long_name + suffix})
        if name in COUNTS:
            da.encoding.update(dtype="int32", _FillValue=np.int32(-1))
        out[name] = da
    return out
