"""Study drivers: each turns a validated Spec into a labelled dataset, using one model and one set of kernels.

A driver module defines
  NUMERICS_VERSION        bumped whenever its numbers would change;
  STORES_CELLS            whether its cells go through the cell store;
  plan(spec) -> Plan      the cells of the spec, each with what determines its numbers (and whether
                          its compute takes one cell or a batch of them, as lanes of one ensemble);
  assemble(spec, plan, results, executor) -> xarray.Dataset
and may define usable(result, cell) -> bool, when a stored result serves only some requests of its
cell (a noisy cell stored without the trajectory a spec now asks for). Orchestration computes the
cells that the cell store does not have, stores each as its task ends, and assembles the dataset.
"""
from __future__ import annotations

import importlib
from typing import Any, Callable, NamedTuple


class Plan(NamedTuple):
    cells: list                 # the first argument of `compute`, one per cell, in grid order
    what: list                  # per cell: the dict its store key hashes (None: the study stores no cells)
    labels: list[str]           # per cell: how a warning names it ("omega=0.3, Delta=0.05, seed=2")
    compute: Callable           # module-level compute(cell, *const) -> result dict with a "status"
    const: tuple = ()
    label: str = "cells"        # what a cell is, for the progress line
    grid: Any = None            # the stacked cell grid, for assemble
    batched: bool = False       # compute takes a list of cells and returns their results (lockstep lanes)


def driver(study: str):
    return importlib.import_module(f"{__name__}.{study}")
