"""Datasets labelled the xarray way: model parameters are coordinates, omega_T a variable, attribute
types fixed, and every figure drawn when a model parameter is swept."""
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipeline import store
from pipeline.cli import main

from pipeline.studies import load

from .helpers import MODEL, SMALL_DETERMINISTIC, write_spec

MODEL_SWEPT = "[model]\nphi_d = 0.77\ndelta = 0.1\n"
NOISY = """name = "fig3"
study = "noisy"
{model}
[sweep]
{swept}omega = [0.1, 0.6]
Delta = [0.05]
seeds = 2
base_seed = 4
[integrator]
dt = 2e-3
t_end = 40
transient = 10
[output]
trajectories = [{{ omega = 0.1, Delta = 0.05, seed = 0 }}]
trajectory_t = 5
"""
RAMP = """name = "ramp"
study = "ramp"
{model}
[sweep]
{swept}Delta = [0.0, 0.05]
seeds = 2
base_seed = 4
[ramp]
omega = {{ start = 0.1, stop = 0.3, num = 5 }}
time_per_step = 10
[integrator]
dt = 2e-3
"""


def det_text(swept: bool) -> str:
    text = SMALL_DETERMINISTIC.replace('name = "det_small"', 'name = "deterministic"')
    if swept:
        text = text.replace("phi_s = 0.87\n", "").replace("[sweep]\n", "[sweep]\nphi_s = [0.85, 0.87]\n")
    return text


@pytest.fixture
def swept(project):
    """The deterministic, noisy and ramp studies with phi_s swept over (0.85, 0.87)."""
    exp = project / "experiments"
    write_spec(exp, det_text(True), "deterministic.toml")
    write_spec(exp, NOISY.format(model=MODEL_SWEPT, swept="phi_s = [0.85, 0.87]\n"), "fig3.toml")
    write_spec(exp, RAMP.format(model=MODEL_SWEPT, swept="phi_s = [0.85, 0.87]\n"), "ramp.toml")
    assert main(["make", "--workers", "2"]) == 0
    return project / "results"


def test_swept_parameter_is_a_dimension_and_the_others_scalar_coordinates(swept):
    det, noisy = store.read(swept / "deterministic.nc"), store.read(swept / "fig3.nc")
    assert det.phi_r.dims == ("phi_s", "omega") and det.omega_T.dims == ("phi_s",)
    assert noisy.phi_mean.dims == ("phi_s", "omega", "Delta", "seed") and noisy.phi_CF.dims == ("phi_s", "omega")
    for ds in (det, noisy):
        assert ds.phi_s.values.tolist() == [0.85, 0.87]
        assert ds.phi_d.ndim == 0 and float(ds.phi_d) == 0.77 and float(ds.Omega0sq) == pytest.approx(1 / np.cos(0.77))
    # a lower phi_s starts the avalanche nearer phi_d: it stops at smaller omega
    assert float(det.omega_T.sel(phi_s=0.85)) < float(det.omega_T.sel(phi_s=0.87))
    assert noisy.traj_phi_s.values.tolist() == [0.85, 0.87]   # the recorded cell, once per phi_s


def test_every_figure_is_drawn_per_parameter_set(swept):
    assert main(["figures"]) == 0
    names = {p.name for p in (swept / "figures").iterdir()}
    for fig in ("fig1", "fig2", "fig3", "criterion", "trajectories", "fig4"):
        for phi_s in ("0.85", "0.87"):
            assert f"{fig}-phi_s={phi_s}.png" in names, (fig, sorted(names))


def test_a_dataset_at_other_parameters_is_left_out_of_a_figure(project):
    exp = project / "experiments"
    write_spec(exp, det_text(False).replace("phi_s = 0.87", "phi_s = 0.86"), "deterministic.toml")
    write_spec(exp, NOISY.format(model="[model]\nphi_s = 0.87\n" + MODEL_SWEPT[8:], swept=""), "fig3.toml")
    assert main(["make", "--workers", "2"]) == 0
    from pipeline import figures

    data = {"fig3": store.read(project / "results" / "fig3.nc"),
            "deterministic": store.read(project / "results" / "deterministic.nc")}
    params = figures.parameter_sets(data["fig3"])
    assert params == [{}]
    assert figures.select(data["deterministic"], {"phi_s": 0.87}) is None
    assert (project / "results" / "figures" / "fig3.png").exists()


def attribute_types(path):
    ds = store.read(path)
    return {k: np.asarray(v).dtype.kind for k, v in ds.attrs.items()}, ds   # 'f' number, 'U' text


@pytest.mark.parametrize("swept_spec", [False, True])
def test_omega_T_is_a_variable_and_attribute_types_do_not_depend_on_the_spec(project, swept_spec):
    path = write_spec(project / "experiments", det_text(swept_spec), "deterministic.toml")
    assert main(["run", str(path)]) == 0
    types, ds = attribute_types(project / "results" / "deterministic.nc")
    assert "omega_T" in ds.data_vars and "omega_T" not in ds.attrs
    assert float(ds.omega_T.max()) == pytest.approx(0.2271484, abs=1e-6)
    assert types == REFERENCE_TYPES


TEXT = ("integrator", "Conventions", "title", "institution", "source", "history", "references", "study",
        "spec_effective", "spec_overrides", "spec_canonical", "integrator_scheme", "spec_name", "spec_path", "spec_text", "spec_hash",
        "numerics_version", "drumflow_version", "git_commit", "created")
REFERENCE_TYPES = {**dict.fromkeys(TEXT, "U"), **dict.fromkeys(("wall_time_s", "integrator_dt", "integrator_t_max"), "f")}


# ------------------------------------------------ coordinates that select (issue 19 item 3)

def _ranges(doc, prefix=""):
    """(dotted key, start, stop, num) of every range table {start, stop, num} in a spec's TOML."""
    for key, value in doc.items():
        if isinstance(value, dict) and {"start", "stop", "num"} <= set(value):
            yield f"{prefix}{key}", value["start"], value["stop"], value["num"]
        elif isinstance(value, dict):
            yield from _ranges(value, f"{prefix}{key}.")


def test_a_range_axis_is_the_decimal_values_a_person_types(tmp_path):
    from pipeline.studies import parse

    text = ('name = "r"\nstudy = "deterministic"\n' + MODEL
            + "[sweep]\nomega = { start = 0.05, stop = 1.0, num = 20 }\n[integrator]\ndt = 0.005\n")
    spec = parse(text, tmp_path / "r.toml")
    assert list(spec.sweep.omega) == [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7,
                                      0.75, 0.8, 0.85, 0.9, 0.95, 1.0]   # linspace gave 0.15000000000000002, ...


def test_every_range_axis_of_every_canonical_dataset_selects_by_its_decimal_values():
    """`xr.open_dataset("results/fig3.nc").phi_mean.sel(omega=0.06)` raised KeyError: the stored value was
    0.060000000000000005. Each range of each canonical spec, at each of its values written in decimals
    (round(start + i step, 10)), selects in the dataset where this checkout has it."""
    import tomllib

    root = Path(__file__).parents[1]
    checked = 0
    for path in sorted((root / "experiments").glob("*.toml")) + sorted((root / "experiments" / "full").glob("*.toml")):
        doc = tomllib.loads(path.read_text())
        dataset = root / "results" / ("full" if path.parent.name == "full" else "") / f"{doc['name']}.nc"
        for key, start, stop, num in _ranges(doc):
            typed = [round(start + i * (stop - start) / (num - 1), 10) for i in range(num)] if num > 1 else [start]
            assert list(load(path).sweep.omega if key == "sweep.omega" else typed) == typed, key
            if dataset.exists():
                with xr.open_dataset(dataset) as ds:
                    dim = key.rsplit(".", 1)[1]
                    if dim not in ds.dims:   # a grid the study reduces (omega_T_scheme's root brackets)
                        continue
                    for value in typed:
                        ds.sel({dim: value})   # a KeyError fails the test
                    checked += 1
    assert checked >= 2   # a clone has deterministic.nc and omega_T_delta.nc
