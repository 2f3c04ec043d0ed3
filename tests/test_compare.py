"""Multirun and runs compared across a sweep (issue 19 item 4): -m KEY=A,B as a group, hydra's ~KEY and +KEY,
`log --group`, `compare` (the keys that differ, metrics with errors), `plot`, and drumflow.compare."""
from __future__ import annotations

import math

import numpy as np
import pytest

import drumflow
from pipeline import store, tracking
from pipeline.cli import main
from pipeline.errors import SpecError
from pipeline.studies import load

from .helpers import noisy, write_spec


@pytest.fixture
def spec(project):
    return write_spec(project / "experiments", noisy(omega="[0.1, 0.3]", seeds=3, t_end=30).replace(
        'name = "noisy"', 'name = "n"'), "n.toml")


def test_a_multirun_runs_the_product_as_one_group(project, spec, capsys):
    assert main(["run", str(spec), "-m", "integrator.dt=1e-3,2e-3", "-m", "sweep.seeds=2,3", "--group", "g"]) == 0
    runs = [r for r in tracking.history(project / "results") if r["group"] == "g"]
    assert [r["name"] for r in runs] == ["g-1", "g-2", "g-3", "g-4"]
    assert [r["overrides"] for r in runs] == [["integrator.dt=1e-3", "sweep.seeds=2"], ["integrator.dt=1e-3", "sweep.seeds=3"],
                                              ["integrator.dt=2e-3", "sweep.seeds=2"], ["integrator.dt=2e-3", "sweep.seeds=3"]]
    for r in runs:   # each member is the run its overrides make, cell for cell
        ds = store.read(project / "results" / f"{r['name']}.nc")
        assert ds.sizes["seed"] == int(r["overrides"][1].split("=")[1])
    capsys.readouterr()
    assert main(["log", "--group", "g"]) == 0
    rows = capsys.readouterr().out.splitlines()[1:]
    assert [row.split()[1] for row in rows] == ["g-1", "g-2", "g-3", "g-4"]


def test_every_member_is_checked_before_any_runs(project, spec, capsys):
    """One impossible member refuses the whole group, before anything is computed."""
    assert main(["run", str(spec), "-m", "integrator.dt=1e-3,-1"]) == 2
    assert "integrator.dt" in capsys.readouterr().err
    assert not list((project / "results").glob("*.nc"))


def test_a_model_key_moves_into_the_sweep_with_hydras_delete_and_add(spec):
    moved = load(spec, ("~model.phi_s", "+sweep.phi_s=[0.85, 0.9]"))
    assert moved.param_dims == ["phi_s"] and list(moved.sweep.phi_s) == [0.85, 0.9]
    with pytest.raises(SpecError, match=r"sweep.phi_s: also given in \[model\]"):
        load(spec, ("sweep.phi_s=[0.85]",))
    with pytest.raises(SpecError, match=r"--set \+model.phi_s: is already set"):
        load(spec, ("+model.phi_s=0.9",))
    with pytest.raises(SpecError, match=r"--set ~model.nothing: is not in the spec"):
        load(spec, ("~model.nothing",))


def test_compare_shows_the_keys_that_differ_and_metrics_with_their_errors(project, spec, capsys):
    assert main(["run", str(spec), "-m", "integrator.dt=1e-3,2e-3", "--group", "g"]) == 0
    capsys.readouterr()
    assert main(["compare", "--group", "g", "--metric", "phi_mean"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["run", "integrator.dt", "phi_mean"]
    cmp = drumflow.compare(group="g", metrics=["phi_mean"], results=project / "results")
    assert list(cmp.run.values) == ["g-1", "g-2"] and list(cmp["integrator.dt"].values) == [1e-3, 2e-3]
    for i, name in enumerate(("g-1", "g-2")):   # the metric: the mean over every cell, +- the per-seed means' s.e.
        per_seed = store.read(project / "results" / f"{name}.nc").phi_mean.mean(("omega", "Delta"))
        assert cmp.phi_mean.values[i] == pytest.approx(float(per_seed.mean()), rel=1e-12)
        assert cmp.phi_mean_se.values[i] == pytest.approx(float(per_seed.std(ddof=1)) / math.sqrt(3), rel=1e-12)
        assert f"{cmp.phi_mean.values[i]:.6g} +- {cmp.phi_mean_se.values[i]:.2g}" in lines[1 + i]
    assert main(["compare", "--group", "g", "--metric", "nothing"]) == 2
    assert "--metric nothing: not a headline number or variable" in capsys.readouterr().err


def test_compare_refuses_datasets_of_different_studies_unless_forced(project, spec, capsys):
    from .helpers import SMALL_DETERMINISTIC

    write_spec(project / "experiments", SMALL_DETERMINISTIC, "det.toml")
    assert main(["run", str(spec)]) == 0 and main(["run", "experiments/det.toml"]) == 0
    capsys.readouterr()
    assert main(["compare", "n", "det_small"]) == 2
    err = capsys.readouterr().err
    assert "n is a noisy dataset and det_small a deterministic one" in err and "--force compares them anyway" in err
    assert main(["compare", "n", "det_small", "--force", "--metric", "status"]) == 0


def test_plot_draws_a_metric_against_the_varied_key(project, spec, capsys):
    assert main(["run", str(spec), "-m", "integrator.dt=1e-3,2e-3,5e-4", "--group", "g"]) == 0
    assert main(["plot", "phi_mean", "--over", "integrator.dt", "--group", "g"]) == 0
    out = project / "results" / "figures" / "plots" / "phi_mean-over-integrator.dt.png"
    assert out.exists() and f"{out.relative_to(project)}: written" in capsys.readouterr().out
    assert main(["plot", "phi_mean", "--over", "sweep.seeds", "--group", "g"]) == 2   # not varied
    assert "not a numeric spec key that differs" in capsys.readouterr().err
    mine = project / "mine.png"
    mine.write_bytes(b"\x89PNG not drumflow's")
    assert main(["plot", "phi_mean", "--over", "integrator.dt", "--group", "g", "--out", str(mine)]) == 2
    assert mine.read_bytes() == b"\x89PNG not drumflow's"
    assert np.isfinite(drumflow.compare(group="g", metrics=["phi_mean"], results=project / "results").phi_mean).all()
