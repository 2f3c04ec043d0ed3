"""Flowing phases of a noisy path and what they say about intermittency (issue 12, items 4 and 5).

Pure numpy, from a path's log of flowing phases (ensemble.evolve_lanes logs the (start, end) time of
each phase that ends in a stop; the phase still flowing at the end is open). Measured over a window
[a, b] for a definition tau of continuous flow (a phase longer than tau, the spec's cf_duration):

  stop_rate       stops in the window per unit time
  cf_hazard_rate  escapes from continuous flow per unit time spent in it beyond tau: n_escapes /
                  cf_exposure, the maximum-likelihood rate of an exponential tail (the open phase
                  enters the exposure, censored)
  p_short         of the phases that start in the window and whose fate is known, the fraction that
                  end within tau (every phase starts from rest, at phi_s, with v = 0)
  f_CF            fraction of the window's time inside phases longer than tau
  longest_streak  longest run of successive avalanches (phases ending within tau), as reference.evolve
                  counts it; per sub-window of length L for the run-length study
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class PhaseLog(NamedTuple):
    """A path's flowing phases from t = 0: ended ones (start, end) in time order, and the open one."""

    start: np.ndarray   # (k,) release times
    end: np.ndarray     # (k,) stop times
    open_start: float   # start of the phase flowing at t_end; NaN if the path is at rest there
    t_end: float        # the path's time at the end (within half a step of the nominal end)


def overlap(lo, hi, a, b):
    """Length of [lo, hi] inside [a, b], elementwise (0 for an empty intersection)."""
    return np.clip(np.minimum(hi, b) - np.maximum(lo, a), 0.0, None)


def _with_open(log: PhaseLog):
    """(start, end, ended) of every phase, the open one last (ended False)."""
    if np.isnan(log.open_start):
        return log.start, log.end, np.ones(len(log.start), bool)
    return (np.append(log.start, log.open_start), np.append(log.end, log.t_end),
            np.append(np.ones(len(log.start), bool), False))


def counts(log: PhaseLog, a: float, b: float, tau: float) -> dict:
    """The additive counts behind the rates over the window [a, b], so that seeds can be pooled:
    n_stops, n_escapes, cf_exposure, cf_time, n_short, n_decided, short_flow_time."""
    start, end, ended = _with_open(log)
    duration = end - start
    long = duration > tau
    stopped_inside = ended & (end > a) & (end <= b)
    began_inside = start >= a
    short = ended & ~long
    return {
        "n_stops": int(np.sum(stopped_inside)),
        "n_escapes": int(np.sum(stopped_inside & long)),
        "cf_exposure": float(np.sum(overlap(start + tau, end, a, b))),
        "cf_time": float(np.sum(overlap(start, end, a, b)[long])),
        "n_short": int(np.sum(began_inside & short & (end <= b))),
        "n_decided": int(np.sum(began_inside & (short | long) & (start + np.minimum(duration, tau) <= b))),
        "short_flow_time": float(np.sum(duration[began_inside & short & (end <= b)])),
    }


def longest_streaks(log: PhaseLog, a: float, b: float, tau: float, run_length: float) -> np.ndarray:
    """The longest run of successive avalanches in each window [a + j L, a + (j + 1) L] that fits in [a, b]
    (L = run_length): phases that end in the window, a run broken by any phase longer than tau. As in the
    kernel, a run counts from the window's start; the open phase ends no run."""
    n_windows = int(np.floor((b - a) / run_length + 1e-9))
    inside = (log.end > a) & (log.end <= a + n_windows * run_length)
    end, short = log.end[inside], (log.end - log.start)[inside] <= tau
    window = np.minimum(((end - a) / run_length).astype(np.int64), n_windows - 1)
    # Runs: a new one at every long phase and every window change; its length is its number of short phases.
    new_run = np.ones(len(end), bool)
    new_run[1:] = ~short[1:] | ~short[:-1] | (window[1:] != window[:-1])
    run_id = np.cumsum(new_run) - 1
    lengths = np.bincount(run_id, weights=short.astype(float)).astype(np.int64) if len(end) else np.zeros(0, np.int64)
    best = np.zeros(n_windows, np.int64)
    if len(end):
        np.maximum.at(best, window[new_run], lengths)
    return best


def rates(c: dict, measured_time: float) -> dict:
    """stop_rate, cf_hazard_rate (and its Poisson standard error), p_short and f_CF from counts(...) (or
    their sums over seeds, with measured_time summed too); NaN where the denominator is empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        exposure, escapes = np.asarray(c["cf_exposure"], float), np.asarray(c["n_escapes"], float)
        decided = np.asarray(c["n_decided"], float)
        return {
            "stop_rate": np.asarray(c["n_stops"]) / measured_time,
            "cf_hazard_rate": np.where(exposure > 0, escapes / exposure, np.nan),
            "cf_hazard_rate_se": np.where(exposure > 0, np.sqrt(escapes) / exposure, np.nan),
            "p_short": np.where(decided > 0, np.asarray(c["n_short"]) / decided, np.nan),
            "f_CF": np.asarray(c["cf_time"]) / measured_time,
        }
