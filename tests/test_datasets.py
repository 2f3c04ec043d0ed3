"""Datasets labelled the xarray way: model parameters are coordinates, omega_T a variable, attribute
types fixed, and every figure drawn when a model parameter is swept."""
import numpy as np
import pytest

from pipeline import store
from pipeline.cli import main

from .helpers import SMALL_DETERMINISTIC, write_spec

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
