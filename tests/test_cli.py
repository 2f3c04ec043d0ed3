"""The CLI and the store: reuse, staleness, atomic writes, parallel determinism, figures from stored data."""
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from pipeline import store, tracking
from pipeline.cli import main

from .helpers import MODEL, SMALL_DETERMINISTIC, write_spec

PROVENANCE = ("created", "wall_time_s", "git_commit", "history")   # differ from run to run by design


@pytest.fixture
def small(project):
    return write_spec(project / "experiments", SMALL_DETERMINISTIC, "det_small.toml")


def strip_provenance(ds):
    ds = ds.copy()
    for k in PROVENANCE:
        ds.attrs.pop(k, None)
    return ds


def test_run_then_reuse_then_force(small, project, capsys):
    out = project / "results" / "det_small.nc"
    assert main(["run", str(small), "--workers", "1"]) == 0
    mtime = out.stat().st_mtime_ns
    capsys.readouterr()
    assert main(["run", str(small)]) == 0
    assert "up to date" in capsys.readouterr().out
    assert out.stat().st_mtime_ns == mtime
    assert main(["run", str(small), "--force", "--workers", "1"]) == 0
    assert out.stat().st_mtime_ns != mtime


def test_status_missing_up_to_date_stale(small, project, capsys):
    main(["status"])
    assert "missing" in capsys.readouterr().out
    main(["run", str(small)])
    capsys.readouterr()
    main(["status"])
    assert "up to date" in capsys.readouterr().out
    small.write_text(SMALL_DETERMINISTIC.replace("num = 12", "num = 13"))
    main(["status"])
    assert "stale" in capsys.readouterr().out


def test_comments_do_not_make_a_dataset_stale(small, project, capsys):
    main(["run", str(small)])
    small.write_text("# a comment\n" + SMALL_DETERMINISTIC)
    capsys.readouterr()
    main(["status"])
    assert "up to date" in capsys.readouterr().out


def test_make_runs_what_is_stale_then_nothing(small, project, capsys):
    assert main(["make", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "written" in out
    assert main(["make"]) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_make_full_runs_the_full_specs_beside_the_quick_ones_and_shares_their_cells(small, project, capsys):
    """experiments/full/NAME.toml takes the place of experiments/NAME.toml under make --full, into
    results/full/; a spec only there runs too; the quick run's cells are reused from results/.cache; clean
    keeps the full run's cells."""
    from .helpers import noisy

    exp = project / "experiments"
    write_spec(exp, noisy(omega="[0.3, 0.6]", seeds=2, t_end=40), "n.toml")
    (exp / "full").mkdir()
    write_spec(exp / "full", noisy(omega="[0.3, 0.6]", seeds=4, t_end=40), "n.toml")
    write_spec(exp / "full", SMALL_DETERMINISTIC.replace('name = "det_small"', 'name = "only_full"'), "only_full.toml")
    assert main(["make"]) == 0
    assert not (project / "results" / "full").exists() and (project / "results" / "noisy.nc").exists()
    capsys.readouterr()
    assert main(["make", "--full"]) == 0
    out = capsys.readouterr().out
    assert "cells: 8 total, 4 cached, 4 to compute" in out, out
    full = project / "results" / "full"
    assert {p.name for p in full.glob("*.nc")} == {"noisy.nc", "det_small.nc", "only_full.nc"}
    with xr.open_dataset(full / "noisy.nc") as ds, xr.open_dataset(project / "results" / "noisy.nc") as quick:
        assert ds.sizes["seed"] == 4 and quick.sizes["seed"] == 2
        assert ds.phi_mean.isel(seed=slice(0, 2)).equals(quick.phi_mean)   # the same cells, bit for bit
    assert not (full / ".cache").exists()
    assert main(["clean"]) == 0
    capsys.readouterr()
    assert main(["make", "--full"]) == 0 and "nothing to do" in capsys.readouterr().out


def test_dataset_schema_and_cf_attributes(small, project):
    main(["run", str(small)])
    ds = store.read(project / "results" / "det_small.nc")
    assert set(ds.dims) == {"omega"}  # no seed, no Delta: nothing is random here
    for name in ("T_av", "T_rpr", "T", "phi_r", "phi_max", "phi_min", "phi_CF", "regime"):
        assert ds[name].dims == ("omega",)
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
    assert ds.regime.attrs["flag_meanings"] == "avalanching continuous"
    for key in ("spec_text", "spec_hash", "drumflow_version", "git_commit", "created", "wall_time_s"):
        assert key in ds.attrs, key
    for key in ("phi_s", "phi_d", "delta", "Omega0sq", "omega_T"):   # scalar coordinates and a variable
        assert ds[key].ndim == 0, key
    aval = ds.regime == 0
    assert bool(aval.any()) and bool((~aval).any())
    assert np.all(np.isnan(ds.phi_max.where(~aval, drop=True)))
    assert np.all(np.isfinite(ds.phi_max.where(aval, drop=True)))
    # invariants of the stick-slip cycle
    np.testing.assert_allclose(ds.T, ds.T_av + ds.T_rpr)
    np.testing.assert_allclose(ds.T_rpr.where(aval, drop=True),
                               ((ds.phi_s - ds.phi_r) / ds.omega).where(aval, drop=True))
    assert float(ds.omega.where(aval, drop=True).max()) < float(ds.omega_T)
    assert float(ds.omega.where(~aval, drop=True).min()) > float(ds.omega_T)


def test_swept_model_parameter_becomes_a_dimension(project):
    text = SMALL_DETERMINISTIC.replace("delta = 0.1\n", "").replace(
        "[integrator]", "delta = [0.05, 0.1, 0.2]\n[integrator]")
    path = write_spec(project / "experiments", text)
    main(["run", str(path)])
    ds = store.read(project / "results" / "det_small.nc")
    assert ds.phi_r.dims == ("delta", "omega")
    assert ds.omega_T.dims == ("delta",)
    assert np.all(np.diff(ds.omega_T.values) < 0)  # more friction nonlinearity, earlier transition
    assert float(ds.omega_T.sel(delta=0.1)) == pytest.approx(0.2271484, abs=1e-6)


def test_one_and_two_workers_give_identical_datasets(small, project):
    a, b = project / "results" / "a.nc", project / "results" / "b.nc"
    main(["run", str(small), "--workers", "1", "--out", str(a)])
    main(["run", str(small), "--workers", "2", "--out", str(b)])
    xr.testing.assert_identical(strip_provenance(store.read(a)), strip_provenance(store.read(b)))


def test_existing_dask_scheduler(small, project):
    from distributed import LocalCluster

    a, b = project / "results" / "a.nc", project / "results" / "b.nc"
    main(["run", str(small), "--workers", "1", "--out", str(a)])
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        assert main(["run", str(small), "--scheduler", cluster.scheduler_address, "--out", str(b)]) == 0
    xr.testing.assert_identical(strip_provenance(store.read(a)), strip_provenance(store.read(b)))


def test_interrupted_write_leaves_nothing(small, project, monkeypatch):
    def boom(self, path, *a, **k):
        with open(path, "wb") as f:
            f.write(b"CDF half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(xr.Dataset, "to_netcdf", boom)
    assert main(["run", str(small)]) == 130
    assert not [p for p in (project / "results").iterdir() if p.name != "logs"]   # the run's log, and nothing else


def test_netcdf_round_trip(small, project):
    main(["run", str(small)])
    path = project / "results" / "det_small.nc"
    ds = store.read(path)
    again = project / "results" / "again.nc"
    store.write(ds, again)
    xr.testing.assert_identical(ds, store.read(again))


def test_figures_from_stored_dataset_without_numba(small, project):
    main(["run", str(small).replace("det_small", "det_small")])
    os.rename(project / "results" / "det_small.nc", project / "results" / "deterministic.nc")
    code = ("import sys; from pipeline.cli import main; rc = main(['figures', 'fig1', 'fig2']); "
            "assert rc == 0, rc; assert 'numba' not in sys.modules, 'numba imported'; print('ok')")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=project)
    assert p.returncode == 0, p.stderr
    for name in ("fig1", "fig2"):
        png = project / "results" / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_figure_without_its_dataset_is_refused(project, capsys):
    assert main(["figures", "fig1"]) == 2
    assert "deterministic.nc" in capsys.readouterr().err


STICK_SLIP_SHIFT = 'name = "phi_shift"\nstudy = "noisy"\n' + MODEL + """
[sweep]
omega = [0.05]
Delta = [0.05]
seeds = 2
base_seed = 1
[integrator]
t_end = 30
transient = 10
"""


@pytest.mark.parametrize("stamped", [True, False])
def test_a_figure_with_nothing_to_draw_leaves_no_stale_file(project, capsys, stamped):
    """Every path of this phi_shift dataset sticks, so its figure has nothing to draw: a PNG drumflow drew
    there before is removed, and said so; a PNG drumflow did not write is left alone."""
    import matplotlib.pyplot as plt

    from pipeline import figures

    (project / "experiments" / "phi_shift.toml").write_text(STICK_SLIP_SHIFT)
    old = project / "results" / "figures" / "phi_shift.png"
    old.parent.mkdir(parents=True)
    fig = plt.figure()
    fig.savefig(old, metadata={figures.STAMP_KEY: "from-older-data"} if stamped else None)
    plt.close(fig)
    assert main(["make"]) == 0
    out = capsys.readouterr().out
    assert old.exists() != stamped
    assert (f"{old.relative_to(project)}: removed" in out) == stamped


def test_the_time_estimate_comes_from_this_machines_earlier_runs(project, capsys):
    """The in-run estimate was fixed ns-per-step constants, 5-16x low on another machine. After one run of a
    study here it is that run's own rate (the study's steps, this machine's wall time and workers)."""
    import re

    from .helpers import noisy

    spec = write_spec(project / "experiments", noisy(omega="[0.2, 0.6]", seeds=16, t_end=120, dt=1e-3), "noisy.toml")
    assert main(["run", str(spec), "--workers", "2", "--no-cache"]) == 0
    first = capsys.readouterr().out
    assert "(from this machine's kernels, measured now)" in first
    wall = float(re.search(r"written in ([0-9.]+) s", first).group(1))
    assert main(["run", str(spec), "--workers", "2", "--no-cache", "--force"]) == 0
    second = capsys.readouterr().out
    m = re.search(r"estimate: 32 cells, [^,]+, (~(\d+) s|under 1 s) on 2 workers \(from 1 earlier run here\)", second)
    assert m, second
    if m.group(2) is None:   # "under 1 s": a run of fixed costs, for which no number is honest
        assert wall < 1.5
    else:
        assert abs(int(m.group(2)) - wall) <= max(1.0, 0.5 * wall)   # the first run's time, to the second printed
    record = tracking.history(project / "results")[0]
    assert record["study"] == "noisy" and record["steps"] == 32 * 120 / 1e-3 and "cores" in record["machine"]


def test_a_step_beyond_the_measured_bias_runs_with_a_warning_naming_the_key(project, capsys):
    """--set integrator.dt=0.5 once ran without a word (26 % fewer stops at omega = 0.2); a stable step beyond the
    measured bias now runs with one warning line naming the file and the key."""
    from .helpers import noisy

    spec = write_spec(project / "experiments", noisy(omega="[0.6]", seeds=2, t_end=20), "noisy.toml")
    assert main(["run", str(spec), "--no-cache", "--set", "integrator.dt=0.01"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("drumflow:")]
    assert len(err) == 1 and err[0].startswith(f"drumflow: warning: {spec}: integrator.dt: 0.01 is 10x the canonical")
    assert "expect a bias of ~0.001 rad on <phi>, ~0.003 rad on <phi_max>" in err[0]
    assert main(["run", str(spec), "--no-cache", "--force"]) == 0   # the step the test specs use: no warning
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("drumflow:")]
