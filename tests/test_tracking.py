"""Experiment tracking: run history, show, why stale, dry run, overrides, diff, the Python API, figures."""
import json
import subprocess
import sys

import matplotlib
import pytest
import xarray as xr

import drumflow
from pipeline import figures, store, tracking
from pipeline.cli import main

from .helpers import SMALL_DETERMINISTIC, write_spec
from .helpers import noisy


@pytest.fixture
def noisy_spec(project):
    return write_spec(project / "experiments", noisy(seeds=2), "noisy.toml")


def history(project):
    path = project / "results" / "runs.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_every_run_is_recorded_and_logged_oldest_first(project, noisy_spec, capsys, monkeypatch):
    assert main(["run", str(noisy_spec), "--workers", "2"]) == 0
    assert main(["run", str(noisy_spec), "--force", "--workers", "2"]) == 0
    runs = history(project)
    assert len(runs) == 2 and runs[0]["time"] <= runs[1]["time"]
    keys = {"time", "name", "spec_path", "spec_hash", "git_commit", "numerics_version", "cells_total", "cells_cached",
            "cells_computed", "cells_failed", "wall_time_s", "workers", "scheduler", "exit_status", "overrides"}
    assert keys <= set(runs[0]) and runs[0]["cells_computed"] == 4 and runs[1]["cells_cached"] == 4
    assert (runs[0]["exit_status"], runs[0]["workers"]) == (0, 2)
    from pipeline import cells as cellstore

    def interrupt(self, entries):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:
        m.setattr(cellstore.CellStore, "put", interrupt)
        assert main(["run", str(noisy_spec).replace("noisy.toml", "noisy.toml"), "--force", "--set", "seeds=1",
                     "--workers", "1"]) == 2   # a bad override is refused before anything runs
        assert main(["run", str(noisy_spec), "--force", "--set", "sweep.seeds=3", "--workers", "1"]) == 130
    assert history(project)[-1]["exit_status"] == 130 and history(project)[-1]["overrides"] == ["sweep.seeds=3"]
    assert history(project)[-1]["wall_time_s"] >= 0   # an interrupted run keeps its wall time too
    capsys.readouterr()
    assert main(["log"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 + 3 and lines[1].split()[1] == "noisy" and lines[3].split()[2] == "130"
    assert main(["log", "nothing-of-that-name"]) == 0 and "no runs" in capsys.readouterr().out
    assert list((project / "results" / "logs").glob("noisy-*.log"))   # each run's output, kept


def test_show_prints_provenance_spec_dimensions_and_units(project, noisy_spec, capsys):
    main(["run", str(noisy_spec)])
    capsys.readouterr()
    assert main(["show", "noisy"]) == 0
    out = capsys.readouterr().out
    for words in ("study noisy", "numerics noisy-", "dimensions: omega=2, Delta=1, seed=2",
                  "phi_mean", "[rad]", "effective spec:", "[integrator]", "t_end = 40.0"):
        assert words in out, words


def test_status_says_why_stale_and_check_exits_1(project, noisy_spec, capsys):
    assert main(["status", "--check"]) == 1          # missing
    main(["run", str(noisy_spec)])
    capsys.readouterr()
    assert main(["status", "--check"]) == 1 and "figures/noisy/fig3.png: missing" in capsys.readouterr().out
    main(["make"])   # the dataset is up to date; make draws its figures
    capsys.readouterr()
    assert main(["status", "--check"]) == 0
    noisy_spec.write_text(noisy(seeds=3, t_end=50))
    assert main(["status", "-v", "--check"]) == 1
    out = capsys.readouterr().out
    assert "    sweep.seeds: 2 -> 3" in out and "    integrator.t_end: 40.0 -> 50.0" in out


def test_dry_run_says_what_and_why_and_writes_nothing(project, noisy_spec, capsys):
    main(["run", str(noisy_spec)])
    noisy_spec.write_text(noisy(seeds=3))
    before = sorted((p, p.stat().st_mtime_ns, p.stat().st_size) for p in project.rglob("*") if p.is_file())
    capsys.readouterr()
    assert main(["make", "-n"]) == 0
    out = capsys.readouterr().out
    assert "6 cells, 4 cached, 2 to compute" in out and "from the run history" in out and "sweep.seeds: 2 -> 3" in out
    after = sorted((p, p.stat().st_mtime_ns, p.stat().st_size) for p in project.rglob("*") if p.is_file())
    assert after == before
    write_spec(project / "experiments", SMALL_DETERMINISTIC.replace("det_small", "det"), "det.toml")
    assert main(["make", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "det.nc: 12 cells, 0 cached, 12 to compute, no estimate" in out
    assert "would write results/figures/det/fig1.png" in out


def test_overrides_are_validated_like_the_file_and_get_their_own_name(project, noisy_spec, capsys):
    assert main(["run", str(noisy_spec), "--set", "integrator.t_end=30", "--set", "sweep.omega=[0.1]"]) == 0
    made = [p.name for p in (project / "results").glob("*.nc")]
    assert len(made) == 1 and made[0].startswith("noisy-set-") and not (project / "results" / "noisy.nc").exists()
    ds = xr.open_dataset(project / "results" / made[0])
    assert ds.attrs["spec_overrides"] == "integrator.t_end=30; sweep.omega=[0.1]"
    assert "t_end = 30.0" in ds.attrs["spec_effective"] and ds.sizes["omega"] == 1
    assert main(["run", str(noisy_spec), "--set", "integrator.t_end=30", "--name", "short"]) == 0
    assert (project / "results" / "short.nc").exists()
    capsys.readouterr()
    for override, key in (("integrator.dt=-1", "integrator.dt"), ("integrator.dt=abc", "--set integrator.dt"),
                          ("integrator.colour=1", "integrator.colour"), ("dt", "--set dt")):
        assert main(["run", str(noisy_spec), "--set", override]) == 2, override
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and key in err, err


def test_diff_names_spec_keys_and_differences_in_standard_errors(project, capsys):
    a = write_spec(project / "experiments", noisy(seeds=3), "noisy.toml")
    main(["run", str(a)])
    main(["run", str(a), "--set", "integrator.dt=1e-3", "--name", "fine"])
    capsys.readouterr()
    assert main(["diff", "noisy", "fine"]) == 0
    out = capsys.readouterr().out
    assert "integrator.dt: 0.002 -> 0.001" in out
    line = next(line for line in out.splitlines() if line.strip().startswith("phi_mean"))
    assert "s.e. at most" in line


def test_the_python_api(project, noisy_spec):
    spec = drumflow.load_spec(noisy_spec, set=["sweep.seeds=1"])
    assert spec.sweep.seeds == 1 and spec.overrides == ("sweep.seeds=1",)
    ds = drumflow.run(spec, workers=1)
    assert isinstance(ds, xr.Dataset) and ds.sizes["seed"] == 1
    assert not list((project / "results").glob("*.nc"))          # nothing written without out=
    again = drumflow.run(noisy_spec, set=["sweep.seeds=1"], out=project / "results" / "api.nc")
    xr.testing.assert_identical(drumflow.open("api").drop_attrs(), again.drop_attrs())
    assert again.phi_mean.equals(ds.phi_mean)
    fig = drumflow.figure("fig3", {"fig3": ds})
    assert isinstance(fig, matplotlib.figure.Figure) and not (project / "results" / "figures").exists()
    assert drumflow.__version__


def test_the_python_api_on_an_existing_client(project, noisy_spec):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        ds = drumflow.run(noisy_spec, set=["sweep.seeds=1"], client=client)
        assert client.status == "running"   # the caller's client is left open
    assert ds.sizes["seed"] == 1


def test_figures_follow_the_study_and_go_stale_with_inputs_or_code(project, capsys, monkeypatch):
    write_spec(project / "experiments", SMALL_DETERMINISTIC.replace("det_small", "det"), "det.toml")
    assert main(["make"]) == 0
    out = capsys.readouterr().out
    assert "results/figures/det/fig1.png: written" in out and "nothing to do" not in out
    assert main(["make"]) == 0 and "nothing to do" in capsys.readouterr().out
    monkeypatch.setattr(figures, "code_hash", lambda: "edited")     # the figure code changed
    assert main(["make"]) == 0 and "det/fig1.png: written" in capsys.readouterr().out
    assert main(["figures", "fig2", "--format", "png,pdf,svg"]) == 0
    det = project / "results" / "figures" / "det"
    for path in (det / "fig2.png", det / "pdf" / "fig2.pdf", det / "svg" / "fig2.svg"):   # each format in its folder
        assert path.exists(), path
    assert not list(det.glob("*.pdf")) and not list(det.glob("*.svg"))
    capsys.readouterr()
    monkeypatch.setattr(figures, "code_hash", lambda: "edited again")   # make keeps the PDF and SVG fresh too
    assert main(["make"]) == 0
    out = capsys.readouterr().out
    assert "det/pdf/fig2.pdf: written" in out and "det/svg/fig2.svg: written" in out
    assert main(["status", "--check"]) == 0
    (det / "fig1.png").unlink()   # a deleted figure is something make would do
    assert main(["status", "--check"]) == 1 and "det/fig1.png: missing" in capsys.readouterr().out
    # What a journal's checks look at: fonts embedded as TrueType, never Type 3; no creation date; SVG text
    # kept as text, not outlined into paths.
    pdf = (det / "pdf" / "fig2.pdf").read_bytes()
    assert b"/Type3" not in pdf and b"/FontFile2" in pdf and b"/CreationDate" not in pdf
    svg = (det / "svg" / "fig2.svg").read_text()
    assert "<text" in svg and "font-family" in svg
    before = {p: p.read_bytes() for p in (det / "pdf" / "fig2.pdf", det / "svg" / "fig2.svg")}
    assert main(["figures", "--dataset", "det", "--format", "pdf,svg"]) == 0   # drawn again: the same bytes
    assert all(p.read_bytes() == b for p, b in before.items())
    assert main(["figures", "--format", "gif"]) == 2


def test_cli_conventions(project, noisy_spec, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and drumflow.__version__ in capsys.readouterr().out
    other = project / "elsewhere"
    assert main(["run", str(noisy_spec), "--results", str(other)]) == 0          # after the verb
    assert main(["--results", str(other), "status"]) == 0                        # before it
    assert "up to date" in capsys.readouterr().out
    assert main(["--workers", "1", "--results", str(other), "run", str(noisy_spec), "--force"]) == 0
    assert (other / "noisy.nc").exists()


def test_a_closed_output_pipe_does_not_abort_the_run(project, noisy_spec):
    p = subprocess.Popen([sys.executable, "-m", "pipeline", "run", str(noisy_spec)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=project)
    p.stdout.readline()
    p.stdout.close()          # what `| head -1` does
    assert p.wait(timeout=120) == 0
    assert (project / "results" / "noisy.nc").exists()


def test_api_runs_are_recorded_with_their_caller_and_output(project, noisy_spec):
    """Issue 19 item 5: drumflow.run() was not recorded, and nothing said where a run wrote."""
    import drumflow

    out = project / "elsewhere.nc"
    drumflow.run(noisy_spec, workers=1, out=out)
    assert main(["run", str(noisy_spec), "--workers", "1"]) == 0
    api, cli = history(project)[-2:]
    assert (api["caller"], api["out_path"], api["exit_status"]) == ("api", str(out), 0)
    assert (cli["caller"], cli["out_path"]) == ("cli", str(project / "results" / "noisy.nc"))
    assert api["cells_total"] == cli["cells_total"] and cli["cells_cached"] == cli["cells_total"]


def test_the_history_as_json_and_as_a_dataframe(project, noisy_spec, capsys):
    import drumflow

    assert main(["run", str(noisy_spec), "--workers", "1"]) == 0
    capsys.readouterr()
    assert main(["log", "--json"]) == 0
    runs = json.loads(capsys.readouterr().out)
    assert len(runs) == 1 and runs[0]["name"] == "noisy" and runs[0]["caller"] == "cli"
    frame = drumflow.log(results=project / "results")
    assert list(frame["name"]) == ["noisy"] and int(frame["cells_computed"][0]) == 4
    assert len(drumflow.log("other", results=project / "results")) == 0


def test_a_dataset_of_several_Deltas_gets_its_one_Delta_figures_once_per_Delta(project, capsys):
    """extremes_offset/fig3.png once showed one Delta of five, silently. Now each Delta gets its figure, and
    `figures NAME` takes a dataset's name for all of that dataset's figures."""
    write_spec(project / "experiments", noisy(seeds=2).replace("Delta = [0.05]", "Delta = [0.03, 0.05]")
               .replace('name = "noisy"', 'name = "two"'), "two.toml")
    write_spec(project / "experiments", noisy(seeds=2).replace('name = "noisy"', 'name = "one"'), "one.toml")
    assert main(["run", "experiments/two.toml"]) == 0 and main(["run", "experiments/one.toml"]) == 0
    capsys.readouterr()
    assert main(["figures", "two"]) == 0
    out = capsys.readouterr().out
    for D in ("0.03", "0.05"):
        assert f"figures/two/fig3-Delta={D}.png: written" in out and f"figures/two/criterion-Delta={D}.png" in out
    assert "figures/one/" not in out   # only the dataset named
    assert main(["figures", "one"]) == 0
    assert "figures/one/fig3.png: written" in capsys.readouterr().out   # one Delta: one figure, its usual name
    assert main(["figures", "nothing-of-that-name"]) == 2


def test_the_history_keeps_each_runs_headline_numbers_as_its_study_declares_them(project, noisy_spec, capsys):
    """A history you can cite: each run with the few numbers its study declares (omega_T, a transition)."""
    from pipeline.studies import noisy as noisy_study

    write_spec(project / "experiments", SMALL_DETERMINISTIC, "det.toml")
    assert main(["run", "experiments/det.toml"]) == 0 and main(["run", str(noisy_spec)]) == 0
    det, nz = tracking.history(project / "results")
    ds = store.read(project / "results" / "det_small.nc")
    assert det["headline"] == {"omega_T": float(f"{float(ds.omega_T):.10g}")}
    data = store.read(project / "results" / "noisy.nc")
    assert set(nz["headline"]) == set(noisy_study.headline(data)) == {"transition_N200_Delta0.05"}
    capsys.readouterr()
    assert main(["log"]) == 0
    assert "| omega_T 0.2" in capsys.readouterr().out
