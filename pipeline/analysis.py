"""Dataset-level analysis behind the figures and the results: seed statistics, the avalanching
criterion, ramp switch points, and where a curve crosses a level.

Pure xarray/numpy functions of stored datasets (no numba, no simulation), each tested on small
synthetic cases in tests/test_analysis.py.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .observables import seed_mean


def noisy_Deltas(ds: xr.Dataset) -> list[float]:
    """The dataset's noise strengths above zero, in order (Delta = 0 is the deterministic reference)."""
    return [float(D) for D in ds.Delta.values if D > 0]


def first_noisy_Delta(ds: xr.Dataset) -> float:
    """The Delta a single-noise figure or table shows: the first above zero, else the only one there is."""
    positive = noisy_Deltas(ds)
    return positive[0] if positive else float(ds.Delta.values[0])


def avalanching(ds: xr.Dataset, criterion: int) -> xr.DataArray:
    """Per path: at least `criterion` successive avalanches (the paper's classification, section 4)."""
    return ds.longest_streak >= criterion


def transition_by_criterion(ds: xr.Dataset, criterion: int) -> xr.DataArray:
    """The noisy transition: the largest omega at which at least half of the seeds are avalanching."""
    ok = avalanching(ds, criterion).mean("seed") >= 0.5
    return ds.omega.where(ok).max("omega")


def switch_point(ramp: xr.Dataset) -> xr.DataArray:
    """Where a ramp path leaves (up) or enters (down) stick-slip: the largest ramp omega whose step holds
    at least one stop. NaN where no step does (a down ramp that never leaves continuous flow).

    One stop is the least a step can show: a deterministic ramp with short steps holds at most one
    avalanche per step, and a noise-induced escape from continuous flow sets off a burst of stops, so a
    higher threshold would not separate the two either.
    """
    return ramp.omega.where(ramp.n_avalanches >= 1).max("omega")


def hysteresis_width(ramp: xr.Dataset):
    """Switch-point difference up - down per path, its mean and standard error over seeds, per Delta.

    Returns (mean, se, switch points). NaN where the down ramp never enters stick-slip: then the width
    exceeds up - min(omega).
    """
    sw = switch_point(ramp)
    width = sw.sel(direction="up") - sw.sel(direction="down")
    mean, se = seed_mean(width)
    return mean, se, sw


def avalanching_fraction(ds: xr.Dataset) -> xr.DataArray:
    """Phase study: the fraction of windows of each run_length, pooled over seeds, that hold at least
    `criterion` successive avalanches (failed seeds left out)."""
    windows = ds.avalanching_windows
    return windows.sum("seed", min_count=1) / (ds.n_windows * windows.notnull().sum("seed"))


def largest_avalanching_omega(fraction: xr.DataArray) -> xr.DataArray:
    """The transition by a criterion: the largest omega at which at least half the runs are avalanching
    (as transition_by_criterion for the noisy study)."""
    return fraction.omega.where(fraction >= 0.5).max("omega")


CF_DURATION = 50.0   # the phase study's canonical definition of continuous flow, for its figures and tables
MIN_ESCAPES = 5      # a pooled escape rate from fewer escapes is neither drawn nor tabulated


def canonical_cf_duration(ds: xr.Dataset) -> float:
    """The stored cf_duration nearest CF_DURATION: the one the phase figures and tables show."""
    return nearest(ds.cf_duration, CF_DURATION)


def enough_escapes(n_escapes: xr.DataArray) -> xr.DataArray:
    """Where the seeds' pooled escapes are enough to give an escape rate (MIN_ESCAPES)."""
    return n_escapes.sum("seed") >= MIN_ESCAPES


def nearest(values, target: float) -> float:
    """The value of a coordinate nearest to target (the canonical cf_duration, say)."""
    values = np.asarray(values, float)
    return float(values[np.argmin(np.abs(values - target))])
