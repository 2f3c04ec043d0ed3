"""Studies: each turns a validated Spec into a labelled dataset, using one model and one set of kernels.

A study is one module, studies/NAME.py, that declares everything about itself in one object,
``STUDY = Study(...)``. As scipy's OdeSolver lists what a subclass must provide, a study provides:

    name              the `study = "NAME"` of its specs (the module's name)
    sections          {section: (dataclass, required)}: the spec sections it takes, each a frozen dataclass
                      of spec.key(...) fields (default, kind, units, meaning, declared once); docs/spec-keys.md
                      is generated from them. The generic [model] and [sweep] axes come from spec.py.
    numerics_version  bumped whenever its numbers would change; part of every dataset's hash and cell key
    layout            optional: bumped when its dataset's layout changes and its numbers do not (the hash
                      changes, the cells' keys do not)
    stores_cells      whether its cells go through the cell store
    plan(spec) -> Plan                      the cells, what determines each one's numbers, its compute
    assemble(spec, plan, results, executor) -> xarray.Dataset
    estimate(spec) -> budget.Estimate       cells, steps, core seconds and bytes, before anything runs
    check(spec)                             its cross-key physics checks, raising SpecError (optional; the
                                            model, stability-independent and size checks are generic)
    precheck(spec)                          optional: checks that need the kernels (so not run when a spec is
                                            only read), made before a run opens a file or computes a cell
    advice(spec) -> [str]                   optional: warnings for a spec that runs but will be inaccurate (a
                                            step beyond the measured bias), printed before it runs
    headline(dataset) -> {name: float}      optional: the study's few headline numbers (omega_T, a transition,
                                            an observed order), kept with each run in the history
    datasets          canonical dataset names it makes, as the figure registry names them (figures.py)
    usable(result, cell) -> bool            optional: a stored result that serves only some requests of its
                                            cell (a noisy cell stored without the trajectory a spec now asks for)
    cell              optional: the NamedTuple type of its cells
    outputs           {name: labels.Variable}: every data variable of its dataset (dimensions, units,
                      long_name, encoding), declared once; its assembly labels with labels.declare, and
                      docs/datasets.md is generated from them

Orchestration plans a spec's cells, takes the stored ones, computes the others (storing each chunk as its
task ends) and assembles the dataset; nothing outside a study's module branches on its name.

Study modules are found in this package (every module whose name does not start with '_'), and in the
modules named by the environment variable DRUMFLOW_STUDIES (comma-separated import names), for a study
kept outside the package (docs/extending.md). A study module imports no numba at import time: the kernels
are imported inside the functions that compute, so that reading specs, status and figures stay light.
"""
from __future__ import annotations

import importlib
import os
import pkgutil
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Sequence

from .. import budget
from .. import spec as _spec
from ..errors import SpecError


class Plan(NamedTuple):
    cells: list                 # the first argument of `compute`, one per cell, in grid order
    what: list                  # per cell: the canonical JSON text (cells.canonical) of everything that determines
                                # its numbers, which its store key hashes (None: the study stores no cells)
    labels: Sequence[str]       # per cell: how a warning names it ("omega=0.3, Delta=0.05, seed=2")
    compute: Callable           # module-level compute(cell, *const) -> result dict with a "status"
    const: tuple = ()
    label: str = "cells"        # what a cell is, for the progress line
    grid: Any = None            # the stacked cell grid, for assemble
    batched: bool = False       # compute takes a list of cells and returns their results (lockstep lanes)
    cost: Any = None            # optional, per cell: its relative cost (path-steps, say), which the progress line's
                                # estimate of the time left weighs cells by (None: all alike)


def _no_check(spec) -> None:
    return None


def _always(result, cell) -> bool:
    return True


@dataclass(frozen=True)
class Study:
    """A study's declaration (see the module docstring for what each field must be)."""

    name: str
    sections: dict
    numerics_version: str
    stores_cells: bool
    plan: Callable
    assemble: Callable
    estimate: Callable
    check: Callable = _no_check
    precheck: Callable = _no_check   # checks that need the kernels: before a run opens or computes anything
    advice: Callable = None   # spec -> [warning lines]: a spec that runs, but not as accurately as it may think
    headline: Callable = None   # dataset -> {name: number}: the few numbers the run history keeps of a run
    datasets: tuple = ()
    usable: Callable = _always
    cell: type | None = None
    doc: str = ""
    outputs: dict = None   # name -> labels.Variable: every data variable of its dataset, declared once
    layout: str = ""   # bumped when the dataset's layout changes but not its numbers (a renamed dimension)

    @property
    def version(self) -> str:
        """What a dataset's hash and its `numerics_version` attribute carry: the numerics, and the layout."""
        return self.numerics_version + (f"+layout-{self.layout}" if self.layout else "")


_REGISTRY: dict[str, Study] = {}


def _modules():
    names = [f"{__name__}.{m.name}" for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")]
    extra = [n.strip() for n in os.environ.get("DRUMFLOW_STUDIES", "").split(",") if n.strip()]
    return names + extra


def registry() -> dict[str, Study]:
    """name -> Study of every study module (imported once)."""
    if not _REGISTRY:
        found = {}
        for module_name in _modules():
            module = importlib.import_module(module_name)
            study = getattr(module, "STUDY", None)
            if not isinstance(study, Study):
                raise TypeError(f"{module_name}: a study module declares STUDY = Study(...)")
            if study.name in found:
                raise TypeError(f"{module_name}: study {study.name!r} is also declared by another module")
            found[study.name] = study
        _REGISTRY.update(found)
    return _REGISTRY


def study(name: str) -> Study:
    return registry()[name]


driver = study   # the name orchestration, the bench and the tests have used


def schemas() -> dict:
    """name -> sections, the schema the spec reader takes."""
    return {name: s.sections for name, s in registry().items()}


def parse(text: str, path="<spec>", overrides=()) -> _spec.Spec:
    """A validated Spec from TOML text: the generic reader with the studies' sections, then the generic
    checks and the study's own."""
    spec = _spec.read(text, path, overrides, schemas())
    _spec.check_model(spec)
    study(spec.study).check(spec)
    budget.check(spec, study(spec.study).estimate(spec))
    return spec


def load(path, overrides=()) -> _spec.Spec:
    """Parse and validate a spec file, with dotted-key overrides ["integrator.dt=5e-4", ...]; raises SpecError."""
    return parse(_spec.read_text(path), path, overrides)


def named(spec: _spec.Spec, name: str | None = None) -> _spec.Spec:
    return _spec.named(spec, name)


__all__ = ["Plan", "SpecError", "Study", "load", "parse", "registry", "schemas", "study"]
