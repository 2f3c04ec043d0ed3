"""The study contract (studies/__init__.py): every study module declares itself once, and the store key of a
lane study's cell hashes exactly what its compute reads (issue 17)."""
from __future__ import annotations

import inspect
import textwrap

import pytest
import xarray as xr

from pipeline import cells as cellstore
from pipeline import studies
from pipeline.studies import Study

from .helpers import MODEL
from .helpers import CASES, run_case

# The store keys of the regression cases' first cells: value-keyed, so a refactoring of the plans that keeps
# them keeps every stored cell valid (recorded before the lane plans were shared, at noisy-lanes-7; ramp anew at
# ramp-lanes-4, whose numerics version is in the key).
FIRST_KEYS = {"noisy": "61da61a8acedec3b79f52d23476e8476", "ramp": "4064b7c713a19af8d8c3a4cf3228bdaf", "phase": "d89a4b5136c6f61e8dac62606bdf36f8",
              "readings": "8c01b7e9341f446d34379738d457e753"}   # readings anew at readings-1


def case_spec(case, *overrides):
    study, body = CASES[case]
    return studies.parse(f'name = "{case}"\nstudy = "{study}"\n' + textwrap.dedent(body), f"{case}.toml", overrides)


def keys(spec):
    return [cellstore.key_of(w) for w in studies.study(spec.study).plan(spec).what]


def test_every_study_module_declares_itself():
    registry = studies.registry()
    assert set(registry) == {"deterministic", "noisy", "ramp", "accuracy", "schemes", "continuous_ramp", "phase",
                             "readings", "linear_width", "escape", "capture", "actions", "hysteresis"}
    datasets = [d for s in registry.values() for d in s.datasets]
    assert len(datasets) == len(set(datasets)), "a canonical dataset belongs to one study"
    for name, s in registry.items():
        assert isinstance(s, Study) and s.name == name and s.numerics_version
        assert {"model", "sweep"} <= set(s.sections)


@pytest.mark.parametrize("case", sorted(FIRST_KEYS))
def test_store_keys_are_the_ones_recorded(case):
    assert keys(case_spec(case))[0] == FIRST_KEYS[case]


# (case, an undeclared key and a new value, a declared key and a new value)
LANES = [
    ("noisy", "observables.avalanche_criterion=7", "observables.cf_duration=40"),
    ("noisy", "output.trajectory_t=5", "integrator.t_end=61"),
    ("ramp", "observables.avalanche_criterion=7", "observables.extrema_band=0.02"),
    ("phase", "phases.f_CF_regimes=[0.2, 0.8]", "phases.criterion=[5, 21]"),
    ("readings", "readings.width_omega=0.25", "readings.cf_duration=40"),
    ("hysteresis", "observables.avalanche_criterion=7", "hysteresis.windows=6"),
]


@pytest.mark.parametrize("case, undeclared, declared", LANES)
def test_a_cells_key_changes_with_what_its_compute_reads_and_nothing_else(case, undeclared, declared):
    base = keys(case_spec(case))
    assert keys(case_spec(case, undeclared)) == base, f"{undeclared} is not read by the compute"
    changed = keys(case_spec(case, declared))
    assert all(a != b for a, b in zip(base, changed)), f"{declared} is read: every key must change"


@pytest.mark.parametrize("case", ["noisy", "ramp", "phase", "readings", "hysteresis"])
def test_compute_is_handed_only_the_declared_keys(case):
    spec = case_spec(case)
    plan = studies.study(spec.study).plan(spec)
    module = __import__(f"pipeline.studies.{spec.study}", fromlist=["READS"])
    for section, keys_ in module.READS.sections.items():
        view = module.READS.view(spec)[section]
        assert set(vars(view)) == set(keys_)
        undeclared = [f for f in vars(getattr(spec, section)) if f not in keys_]
        for name in undeclared:
            with pytest.raises(AttributeError):
                getattr(view, name)
    assert all(hasattr(c, "identity") and hasattr(c, "streams") for c in plan.cells)


def test_a_spec_section_of_a_study_is_read_by_name():
    spec = studies.parse('name = "d"\nstudy = "phase"\n' + MODEL + """
[sweep]
omega = [0.3]
Delta = [0.05]
seeds = 1
base_seed = 1
""")
    assert list(spec.phases.cf_duration) == [30.0, 50.0, 100.0] and spec.sections()["phases"] is spec.phases


SEL_KEYWORDS = {p for f in (xr.Dataset.sel, xr.Dataset.isel) for p in inspect.signature(f).parameters} - {"self"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_no_dimension_or_coordinate_is_named_like_a_keyword_of_sel(case, tmp_path):
    """ds.sel(method="rk4") passes "rk4" as sel's lookup method and selects nothing, without an error: no
    study may name a dimension or coordinate like sel's or isel's keywords."""
    run_case(case, tmp_path)
    with xr.open_dataset(tmp_path / f"{case}.nc") as ds:
        clash = (set(ds.dims) | set(ds.coords)) & SEL_KEYWORDS
    assert not clash and "method" in SEL_KEYWORDS, clash


def test_every_study_declares_its_outputs_and_the_docs_are_generated_from_them():
    from pathlib import Path

    from pipeline.labels import Variable, outputs_markdown

    for name, s in studies.registry().items():
        assert s.outputs and all(isinstance(v, Variable) and v.units and v.long_name for v in s.outputs.values()), name
    text = (Path(__file__).parents[1] / "docs" / "datasets.md").read_text()
    assert text[text.index("<!-- generated"):] == outputs_markdown(studies.registry()), (
        "docs/datasets.md is out of date with the studies' OUTPUTS: regenerate the part below the marker")


def test_an_undeclared_output_is_refused_naming_it():
    import numpy as np

    from pipeline.labels import declare

    spec = case_spec("schemes")
    ds = xr.Dataset({"omega_T": (("scheme", "dt"), np.zeros((1, 1))), "extra": ((), 1.0)})
    with pytest.raises(RuntimeError, match="'extra' is not declared"):
        declare(ds, studies.study("schemes").outputs, spec)
    with pytest.raises(RuntimeError, match="'omega_T' has dimensions"):
        declare(xr.Dataset({"omega_T": (("dt", "scheme"), np.zeros((1, 1)))}), studies.study("schemes").outputs, spec)
