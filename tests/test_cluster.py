"""A cluster that fails (issue 18): a real `dask scheduler` and `dask worker` processes, the CLIs dask ships, on
loopback. Workers are killed and added during a run, and the scheduler is killed: the run either completes with
the numbers of a local run, bit for bit, or stops in one line with every finished cell kept for the rerun."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import xarray as xr

from pipeline import cells as cellstore
from pipeline.runner import CONNECT_TIMEOUT, LANES_PER_TASK

from .helpers import noisy, stored_cells, write_spec

DASK = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
WORKER = [sys.executable, "-m", "distributed.cli.dask_worker"]
# 16 tasks of LANES_PER_TASK lanes, most of a second each on one thread: long enough for kills to land mid-run.
SEEDS = 4 * LANES_PER_TASK
CELLS = 4 * SEEDS
SPEC = noisy(omega="[0.1, 0.3, 0.5, 0.7]", seeds=SEEDS, t_end=800, dt=1e-3).replace('name = "noisy"', 'name = "c"')


class Cluster:
    """A scheduler and its workers as separate processes; everything is killed at the end."""

    def __init__(self, folder):
        self.folder, self.procs, self.workers = folder, [], []
        self.file = folder / f"scheduler-{time.time_ns()}.json"
        self.scheduler = self._start([*DASK, "--port", "0", "--no-dashboard", "--scheduler-file", str(self.file)])
        deadline = time.time() + 60
        while not (self.file.exists() and self.file.stat().st_size) and time.time() < deadline:
            time.sleep(0.1)
        self.address = json.loads(self.file.read_text())["address"]

    def _start(self, cmd):
        log = open(self.folder / f"dask-{len(self.procs)}.log", "w")
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=self.folder)
        self.procs.append(p)
        return p

    def add_worker(self):
        w = self._start([*WORKER, self.address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                         "--death-timeout", "30"])
        self.workers.append(w)
        return w

    def wait_for_workers(self, n):
        from distributed import Client

        with Client(self.address, timeout=30, set_as_default=False) as c:
            c.wait_for_workers(n, timeout=60)

    def kill(self, p):
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)

    def close(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)


@pytest.fixture
def cluster(project):
    clusters = []

    def start():
        clusters.append(Cluster(project))
        return clusters[-1]

    yield start
    for c in clusters:
        c.close()


def _run(project, address, **kw):
    cmd = [sys.executable, "-m", "pipeline", "run", "experiments/c.toml", "--scheduler", address]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=project, **kw)


def _until_stored(project, p, n=1, timeout=120):
    db = project / "results" / cellstore.FILE
    deadline = time.time() + timeout
    while time.time() < deadline and p.poll() is None and stored_cells(db) < n:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before a cell was stored: make its tasks longer"
    return stored_cells(db)


def _local(project):
    out = project / "local.nc"
    subprocess.run([sys.executable, "-m", "pipeline", "run", "experiments/c.toml", "--out", str(out), "--no-cache",
                    "--workers", "2"], check=True, capture_output=True, cwd=project)
    return out


def _numbers(path):
    with xr.open_dataset(path) as ds:
        return ds.drop_attrs().load()


def test_workers_killed_and_added_during_a_run_give_the_local_runs_numbers(project, cluster):
    """SIGKILL a worker after the first stored chunk, add a new one, then SIGKILL the other first worker: the
    remaining tasks can only run on the new worker, and the dataset is the local run's, bit for bit."""
    write_spec(project / "experiments", SPEC, "c.toml")
    c = cluster()
    first, second = c.add_worker(), c.add_worker()
    c.wait_for_workers(2)
    p = _run(project, c.address)
    _until_stored(project, p)
    c.kill(first)
    c.add_worker()
    c.wait_for_workers(2)
    c.kill(second)
    assert p.poll() is None, "the run ended before the new worker was its only one: make its tasks longer"
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert "Traceback" not in err
    xr.testing.assert_identical(_numbers(project / "results" / "c.nc"), _numbers(_local(project)))


def test_a_lost_scheduler_stops_the_run_in_one_line_and_the_rerun_computes_only_the_rest(project, cluster):
    write_spec(project / "experiments", SPEC, "c.toml")
    c = cluster()
    c.add_worker()
    c.wait_for_workers(1)
    p = _run(project, c.address)
    _until_stored(project, p)
    t0 = time.time()
    c.kill(c.scheduler)
    out, err = p.communicate(timeout=120)
    assert time.time() - t0 < CONNECT_TIMEOUT + 10, "the run must stop within the connect timeout"
    lines = [line for line in err.splitlines() if line.startswith("drumflow:")]
    assert p.returncode == 1 and "Traceback" not in err, err
    assert len(lines) == 1 and "the dask scheduler went away" in lines[0] and "run again" in lines[0], err
    kept = stored_cells(project / "results" / cellstore.FILE)
    assert 0 < kept < CELLS and f"{kept} cells finished in this run are kept" in lines[0]
    assert not (project / "results" / "c.nc").exists()

    again = cluster()
    again.add_worker()
    again.wait_for_workers(1)
    p = _run(project, again.address)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert f"cells: {CELLS} total, {kept} cached, {CELLS - kept} to compute" in out
    xr.testing.assert_identical(_numbers(project / "results" / "c.nc"), _numbers(_local(project)))
    history = [json.loads(line) for line in (project / "results" / "runs.jsonl").read_text().splitlines()]
    assert [h["exit_status"] for h in history[:2]] == [1, 0] and history[0]["cells_computed"] == kept


def test_a_worker_holds_no_store(project, cluster):
    """Only the client writes the store: a worker's folder gets no results/ of its own."""
    write_spec(project / "experiments", SPEC.replace("t_end = 600", "t_end = 20"), "c.toml")
    workdir = project / "worker"
    workdir.mkdir()
    c = cluster()
    w = subprocess.Popen([*WORKER, c.address, "--nthreads", "1", "--no-nanny", "--no-dashboard"], cwd=workdir,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    c.procs.append(w)
    c.wait_for_workers(1)
    p = _run(project, c.address)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert not any(workdir.rglob("*.sqlite*")) and not (workdir / "results").exists()
    assert os.path.exists(project / "results" / cellstore.FILE)


def test_the_slurm_recipe_of_docs_cluster_md_runs_with_a_local_cluster_in_place_of_the_jobs(project, monkeypatch,
                                                                                             tmp_path_factory):
    """The recipe's code as written: its SLURMCluster is built for real (its job script checked, no job
    submitted), and a LocalCluster takes the place of the jobs it would start."""
    import re
    from pathlib import Path

    dask_jobqueue = pytest.importorskip("dask_jobqueue")
    from distributed import LocalCluster

    text = (Path(__file__).parents[1] / "docs" / "cluster.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scripts, real_slurm = [], dask_jobqueue.SLURMCluster

    class StandIn(LocalCluster):
        def adapt(self, minimum_jobs=0, maximum_jobs=1, **kw):
            return super().adapt(minimum=min(minimum_jobs, 1), maximum=min(maximum_jobs, 2), **kw)

    def slurm(**kw):
        real = real_slurm(**kw, scheduler_options={"dashboard_address": None})
        scripts.append(real.job_script())
        real.close()
        return StandIn(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None)

    monkeypatch.setattr(dask_jobqueue, "SLURMCluster", slurm)
    store_dir = tmp_path_factory.mktemp("node-local")
    monkeypatch.setenv("DRUMFLOW_STORE", str(store_dir))
    write_spec(project / "experiments", noisy(seeds=2).replace('name = "noisy"', 'name = "fig3"'), "fig3.toml")
    exec(compile(code, "docs/cluster.md", "exec"), {"__name__": "recipe"})
    assert len(scripts) == 1 and "#SBATCH -t 01:00:00" in scripts[0]
    assert "--lifetime 55m --lifetime-stagger 4m" in scripts[0]
    assert (project / "results" / "fig3.nc").exists() and (store_dir / "cells.sqlite").exists()
    assert not (project / "results" / cellstore.FILE).exists()
