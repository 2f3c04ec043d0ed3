"""Cells as the unit of work: resume, extend, keys that do not change numbers, bad cells, housekeeping."""
import os
import re
import signal
import subprocess
import sys
import time

import netCDF4
import numpy as np
import pytest
import xarray as xr

from pipeline import cells as cellstore
from pipeline import store
from pipeline.cli import main
from pipeline.runner import LANES_PER_TASK
from pipeline.status import Status

from .helpers import noisy, stored_cells, write_spec

def cells_line(out: str):
    m = re.search(r"^cells: (\d+) total, (\d+) cached, (\d+) to compute$", out, re.M)
    assert m, out
    return tuple(map(int, m.groups()))


def numbers(path):
    """Data variables and coordinates, without the provenance attributes that differ between runs."""
    ds = store.read(path)
    ds.attrs = {}
    return ds


def run(project, capsys, text, *args, name="noisy.toml"):
    spec = write_spec(project / "experiments", text, name)
    code = main(["run", str(spec), "--workers", "2", *args])
    return code, capsys.readouterr()


def test_resume_after_an_interrupt_is_bit_identical_to_one_go(project, capsys, monkeypatch):
    text = noisy(seeds=4)
    assert run(project, capsys, text, "--no-cache", "--out", str(project / "one_go.nc"))[0] == 0
    put = cellstore.CellStore.put
    calls = []

    def interrupt_after_first_chunk(self, entries):
        n = put(self, entries)
        calls.append(n)
        if len(calls) == 1:
            raise KeyboardInterrupt
        return n

    with monkeypatch.context() as m:   # scoped: undoing everything would also undo the fixture's chdir
        m.setattr(cellstore.CellStore, "put", interrupt_after_first_chunk)
        code, io = run(project, capsys, text)
    assert code == 130 and f"{calls[0]} cells finished in this run are kept" in io.err
    code, io = run(project, capsys, text)
    assert code == 0 and cells_line(io.out) == (8, calls[0], 8 - calls[0])
    xr.testing.assert_identical(numbers(project / "results" / "noisy.nc"), numbers(project / "one_go.nc"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_a_killed_run_keeps_its_finished_cells(project, sig):
    # Two tasks of runner.LANES_PER_TASK lanes, each about a second on one worker, so that the signal lands
    # mid-run, after the first chunk is stored: a run that ends between two polls would exit 0.
    spec = write_spec(project / "experiments", noisy(omega="[0.1, 0.2, 0.3, 0.4]", seeds=LANES_PER_TASK // 2, t_end=750),
                      "noisy.toml")
    cmd = [sys.executable, "-m", "pipeline", "run", str(spec), "--workers", "1"]
    # SIGINT as a terminal delivers it: a shell without job control starts background jobs (`make test &`, a
    # CI script run so) with SIGINT ignored, the child inherits that, and Python then installs no handler.
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=project,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    db = project / "results" / cellstore.FILE
    deadline = time.time() + 60
    while time.time() < deadline and p.poll() is None:   # until at least one chunk is stored
        if db.exists() and stored_cells(db) > 0:
            break
        time.sleep(0.02)
    t0 = time.time()
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == (130 if sig == signal.SIGINT else -signal.SIGKILL), err
    if sig == signal.SIGINT:
        assert time.time() - t0 < 10 and "kept" in err   # promptly: the tasks that run finish, no new ones start
        (log,) = (project / "results" / "logs").glob("noisy-*.log")   # the run's log: its progress, its end
        text = log.read_text()
        assert "paths: 256 in 2 tasks" in text and "paths: 128/256" in text and "drumflow: interrupted" in text
    kept = stored_cells(db)
    assert kept > 0 and not list((project / "results").glob("*.nc"))
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=project)
    assert again.returncode == 0, again.stderr
    total, cached, todo = cells_line(again.stdout)
    assert total == 2 * LANES_PER_TASK and cached == kept and todo == 2 * LANES_PER_TASK - kept


def test_extending_computes_only_the_new_cells_and_equals_a_fresh_run(project, capsys):
    assert cells_line(run(project, capsys, noisy(seeds=2))[1].out) == (4, 0, 4)
    assert cells_line(run(project, capsys, noisy(seeds=3))[1].out) == (6, 4, 2)                  # more seeds
    assert cells_line(run(project, capsys, noisy(omega="[0.1, 0.3, 0.5]", seeds=3))[1].out) == (9, 6, 3)
    extended = noisy(omega="[0.1, 0.3, 0.5]", Delta="[0.0, 0.05]", seeds=3)
    assert cells_line(run(project, capsys, extended)[1].out) == (18, 9, 9)                          # another Delta
    assert run(project, capsys, extended, "--no-cache", "--out", str(project / "fresh.nc"))[0] == 0
    xr.testing.assert_identical(numbers(project / "results" / "noisy.nc"), numbers(project / "fresh.nc"))
    assert cells_line(run(project, capsys, noisy(omega="[0.3]", seeds=1))[1].out) == (1, 1, 0)      # shrinking


def test_keys_that_do_not_change_numbers_only_reassemble(project, capsys):
    path = project / "results" / "noisy.nc"
    run(project, capsys, noisy())
    before = numbers(path)
    hash_before = store.read(path).attrs["spec_hash"]
    code, io = run(project, capsys, noisy(criterion=100))          # read by the figures only
    assert code == 0 and cells_line(io.out) == (6, 6, 0)
    assert store.read(path).attrs["spec_hash"] != hash_before        # the dataset's content did change
    assert numbers(path).phi_mean.equals(before.phi_mean)
    code, io = run(project, capsys, noisy(trajectories="[{ omega = 0.3, Delta = 0.05, seed = 1 }]"))
    assert cells_line(io.out) == (6, 5, 1)                           # that cell alone, now with its trajectory
    after = numbers(path)
    assert after.sizes["trajectory"] == 1
    for name in ("phi_mean", "phi_std", "n_avalanches", "phi_max_mean"):   # recording changes no number
        assert after[name].equals(before[name]), name
    assert cells_line(run(project, capsys, noisy())[1].out) == (6, 6, 0)   # a stored trajectory serves without


def test_a_noisy_cell_that_leaves_the_domain_is_flagged_and_the_others_kept(project, capsys):
    # at dt = 1e-3 this Delta = 1 path reaches pi at t ~ 15 (tests/test_stability.py)
    code, io = run(project, capsys, noisy(omega="[0.3]", Delta="[0.05, 1.0]", seeds=1, t_end=60, dt=1e-3))
    assert code == 3
    warnings = [line for line in io.err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "domain_exit" in warnings[0] and "Delta=1" in warnings[0]
    path = project / "results" / "noisy.nc"
    ds = store.read(path)
    assert int(ds.status.sel(Delta=1.0, omega=0.3, seed=0)) == Status.DOMAIN_EXIT
    assert int(ds.status.sel(Delta=0.05, omega=0.3, seed=0)) == Status.OK
    assert np.isnan(float(ds.phi_mean.sel(Delta=1.0, omega=0.3, seed=0)))
    assert np.isfinite(float(ds.phi_mean.sel(Delta=0.05, omega=0.3, seed=0)))
    raw = xr.open_dataset(path, mask_and_scale=False)
    assert raw.n_avalanches.dtype.kind == "i" and int(raw.n_avalanches.sel(Delta=1.0, omega=0.3, seed=0)) == -1
    assert ds.status.attrs["flag_meanings"].split() == [s.name.lower() for s in Status]


def test_make_carries_on_after_a_failed_cell_and_exits_3(project, capsys):
    exp = project / "experiments"
    write_spec(exp, noisy(omega="[0.3]", Delta="[0.05, 1.0]", seeds=1, t_end=60, dt=1e-3), "a.toml")
    write_spec(exp, noisy(seeds=1).replace('name = "noisy"', 'name = "b"'), "b.toml")
    assert main(["make", "--workers", "2"]) == 3
    assert (project / "results" / "noisy.nc").exists() and (project / "results" / "b.nc").exists()


def test_clean_removes_cells_no_spec_references(project, capsys):
    run(project, capsys, noisy(seeds=3))
    run(project, capsys, noisy(seeds=1))   # the spec now needs 2 of the 6 stored cells
    assert main(["clean"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"removed 4 stored cells .* freed \d+\.\d\d MB", out), out
    assert stored_cells(project / "results" / cellstore.FILE) == 2


def test_no_cache_neither_reads_nor_writes_the_store(project, capsys):
    code, io = run(project, capsys, noisy(), "--no-cache")
    assert code == 0 and cells_line(io.out) == (6, 0, 6)
    assert not (project / "results" / ".cache").exists()


def test_two_makes_at_once_compute_each_cell_once(project):
    write_spec(project / "experiments", noisy(omega="[0.1, 0.2, 0.3]", seeds=4, t_end=100), "noisy.toml")
    cmd = [sys.executable, "-m", "pipeline", "make", "--workers", "1"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=project)
             for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    computed = [cells_line(out)[2] for out, _ in outs if "cells:" in out]
    assert computed == [12], outs   # one of them computed everything, the other reused it
    assert any("another run" in out or "up to date" in out for out, _ in outs)
    store.read(project / "results" / "noisy.nc")


def _open_and_put(folder, barrier, errors):
    barrier.wait()   # every process opens the new store at the same instant
    try:
        cells = cellstore.CellStore(folder)
        cells.put([(f"k{os.getpid()}", "noisy", "v", "{}", {"x": 1.0})])
        cells.close()
    except Exception as e:
        errors.put(repr(e))


def test_processes_opening_a_new_store_together_all_get_it(tmp_path):
    # SQLite refuses a journal-mode switch at once, busy timeout or not, when another connection sets up
    # the same new file: before the retry, 5 rounds in 100 of two processes lost (the CI failure of
    # test_two_makes_at_once...). Four processes a round make the race more likely still.
    import multiprocessing

    ctx = multiprocessing.get_context("fork")
    for i in range(25):
        folder = tmp_path / str(i)
        barrier, errors = ctx.Barrier(4), ctx.Queue()
        procs = [ctx.Process(target=_open_and_put, args=(folder, barrier, errors)) for _ in range(4)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=60)
        assert errors.empty(), errors.get()
        assert len(cellstore.CellStore(folder).keys()) == 4


def test_files_a_colleague_and_cf_accept(project, capsys):
    old = os.umask(0o022)
    try:
        run(project, capsys, noisy())
    finally:
        os.umask(old)
    path = project / "results" / "noisy.nc"
    assert path.stat().st_mode & 0o777 == 0o644
    with netCDF4.Dataset(path) as nc:
        for name in ("omega", "Delta", "seed", "phi_s"):
            assert "_FillValue" not in nc[name].ncattrs(), name
        assert "Surface flow of rotated granular systems" in nc.references
        assert nc.history and nc.source.startswith("drumflow")


def test_outputs_that_are_not_drumflow_datasets_are_never_overwritten(project, capsys):
    spec = write_spec(project / "experiments", noisy(), "noisy.toml")
    text = spec.read_text()
    fifo = project / "pipe"
    os.mkfifo(fifo)
    for out, words in ((spec, "not a drumflow dataset"), (fifo, "not a drumflow dataset"),
                       (project / "results", "is a folder"), (project / "nowhere" / "x.nc", "does not exist"),
                       (project / ("x" * 253 + ".nc"), "file name too long")):
        assert main(["run", str(spec), "--out", str(out)]) == 2, out
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
    assert spec.read_text() == text and not list((project / "results").glob("*"))


def test_stale_temporaries_of_a_killed_write_are_removed(project, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    litter = project / "results" / f".noisy.nc.drumflow-{dead.pid}-5.abcdefgh.tmp"
    litter.write_bytes(b"half a file")
    run(project, capsys, noisy())
    assert not litter.exists()


def test_corrupt_and_unreadable_datasets_are_named_so(project, capsys):
    run(project, capsys, noisy())
    path = project / "results" / "noisy.nc"
    path.write_bytes(path.read_bytes()[:2000])   # truncated
    main(["status"])
    assert "corrupt" in capsys.readouterr().out
    os.rename(path, project / "results" / "deterministic.nc")
    assert main(["figures", "fig1"]) == 2
    assert "cannot be read" in capsys.readouterr().err
    os.rename(project / "results" / "deterministic.nc", path)
    assert main(["make", "--workers", "2"]) == 0   # make recomputes it
    store.read(path)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "notaurl"])
def test_an_unreachable_scheduler_is_one_line_within_seconds(project, address):
    spec = write_spec(project / "experiments", noisy(), "noisy.toml")
    t0 = time.time()
    p = subprocess.run([sys.executable, "-m", "pipeline", "run", str(spec), "--scheduler", address],
                       capture_output=True, text=True, cwd=project, timeout=60)
    assert p.returncode == 2 and time.time() - t0 < 20
    assert len(p.stderr.strip().splitlines()) == 1 and address in p.stderr, p.stderr


def test_a_distributed_run_stores_cells_as_they_complete_and_resumes(project, capsys, monkeypatch):
    from distributed import LocalCluster

    text = noisy(seeds=4)
    put = cellstore.CellStore.put
    calls = []

    def interrupt_after_first_chunk(self, entries):
        calls.append(put(self, entries))
        if len(calls) == 1:
            raise KeyboardInterrupt
        return calls[-1]

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster:   # a real loopback TCP scheduler
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        with monkeypatch.context() as m:
            m.setattr(cellstore.CellStore, "put", interrupt_after_first_chunk)
            code, io = run(project, capsys, text, "--scheduler", cluster.scheduler_address)
        assert code == 130
        code, io = run(project, capsys, text, "--scheduler", cluster.scheduler_address)
        assert code == 0 and cells_line(io.out) == (8, calls[0], 8 - calls[0])
    assert run(project, capsys, text, "--no-cache", "--out", str(project / "local.nc"))[0] == 0
    xr.testing.assert_identical(numbers(project / "results" / "noisy.nc"), numbers(project / "local.nc"))


def test_a_damaged_numba_cache_is_recompiled_with_a_warning(project, tmp_path):
    """A process killed while numba writes its cache leaves truncated files; the next runs must still work."""
    spec = write_spec(project / "experiments", noisy(omega="[0.3]", seeds=1), "noisy.toml")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    cmd = [sys.executable, "-m", "pipeline", "run", str(spec), "--no-cache", "--force"]
    assert subprocess.run(cmd, capture_output=True, text=True, cwd=project, env=env).returncode == 0
    damaged = list((tmp_path / "numba").rglob("*.nbc"))
    assert damaged
    for f in damaged:
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=project, env=env)
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr
    assert "numba cache" in again.stderr and "compiling afresh" in again.stderr
    third = subprocess.run(cmd, capture_output=True, text=True, cwd=project, env=env)
    assert third.returncode == 0 and "numba cache" not in third.stderr   # the damaged files were replaced


def _chunk_sizes(cells):
    return [len(cells)] * len(cells)


def test_a_large_sweep_is_cut_into_tasks_of_about_lanes_per_task():
    """A task is what an interrupt or a lost worker costs and what one progress line covers: a million-cell
    sweep was cut into 32 tasks of 31,250 lanes (16 tasks a worker), now into tasks of at most LANES_PER_TASK,
    as few as that allows, and as many for each worker (13 tasks on 2 workers left one idle for the last)."""
    from pipeline.runner import Executor

    for n, expected in ((3, 2), (1000, 8), (20_000, 158)):
        with Executor(workers=2, progress=False) as ex:
            sizes = ex.map(_chunk_sizes, range(n), batched=True)
        tasks = round(sum(1 / s for s in sizes))
        assert tasks == expected and tasks % 2 == 0 and (tasks - 2) * LANES_PER_TASK < n
        assert max(sizes) <= min(LANES_PER_TASK, -(-n // tasks)) and len(set(sizes)) <= 2


def test_store_dir_keeps_the_cell_store_out_of_the_results_folder(project, capsys, tmp_path_factory):
    """--store DIR (a local disk while results/ is on a shared one): the store and its locks live in DIR, and
    the rerun takes every cell from there."""
    local = tmp_path_factory.mktemp("node-local")
    write_spec(project / "experiments", noisy(seeds=2), "noisy.toml")
    assert main(["run", "experiments/noisy.toml", "--store", str(local)]) == 0
    assert (local / "cells.sqlite").exists() and (local / "locks").is_dir()
    assert not (project / "results" / cellstore.FILE).exists()
    capsys.readouterr()
    assert main(["run", "experiments/noisy.toml", "--store", str(local), "--force"]) == 0
    assert cells_line(capsys.readouterr().out) == (4, 4, 0)
    assert main(["status", "--store", str(local)]) == 0
    assert f"{local / 'cells.sqlite'}: 4 cells" in capsys.readouterr().out


MOUNTINFO = """22 1 8:1 / / rw,relatime shared:1 - ext4 /dev/sda1 rw
40 22 0:35 / {nfs} rw,relatime shared:20 - nfs4 server:/export rw,vers=4.2
41 40 0:36 / {nfs}/local rw - ext4 /dev/sdb1 rw
42 22 0:37 / /my\\040data rw - lustre 10.0.0.1@tcp:/scratch rw
"""


def test_the_filesystem_type_is_that_of_the_innermost_mount():
    text = MOUNTINFO.format(nfs="/shared")
    assert cellstore.filesystem_type("/shared/me/results", text) == "nfs4"
    assert cellstore.filesystem_type("/shared/local/x", text) == "ext4"   # a local disk mounted inside the share
    assert cellstore.filesystem_type("/shared2", text) == "ext4"
    assert cellstore.filesystem_type("/my data/results", text) == "lustre"   # mountinfo escapes the space


def test_a_store_on_a_network_filesystem_is_refused_in_one_line_before_computing(project, capsys, monkeypatch,
                                                                                 tmp_path_factory):
    """SQLite's locks and its write-ahead log's shared memory are unsafe on NFS, Lustre & co.: refused, with
    the remedy, before any cell is computed; --store on a local disk runs."""
    fake = project / "mountinfo"
    fake.write_text(MOUNTINFO.format(nfs=str(project.resolve())))
    monkeypatch.setattr(cellstore, "MOUNTS", fake)
    write_spec(project / "experiments", noisy(seeds=2), "noisy.toml")
    assert main(["run", "experiments/noisy.toml"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "NFS filesystem (nfs4)" in err and "--store DIR" in err, err
    assert not (project / "results" / "noisy.nc").exists()
    assert main(["run", "experiments/noisy.toml", "--no-cache"]) == 0
    assert main(["run", "experiments/noisy.toml", "--force", "--store", str(tmp_path_factory.mktemp("local"))]) == 0


def test_progress_speaks_while_long_tasks_run(monkeypatch):
    """A task of minutes is not silence: a line FIRST_LINE seconds in, then every HEARTBEAT seconds."""
    from pipeline.runner import Progress

    monkeypatch.setattr(Progress, "FIRST_LINE", 0.5)
    monkeypatch.setattr(Progress, "HEARTBEAT", 1.0)
    lines = []
    with Progress("paths", 4, show=False, log=lines.append) as p:
        time.sleep(3.2)
        p.advance(4)
    running = [line for line in lines if line.endswith(", running")]
    assert 2 <= len(running) <= 4 and all("paths: 0/4 (  0%)" in line for line in running), lines
    assert lines[-1].startswith("  paths: 4/4 (100%)")


def test_the_time_left_weighs_cells_by_their_cost_where_the_plan_gives_it(monkeypatch):
    """Half the cells done but a tenth of the cost (the quick ramps first): the estimate of the time left is
    about nine times the time so far, not once it, as a count of cells would say."""
    from pipeline.runner import Progress

    clock = iter([0.0, 10.0, 10.0, 10.0])
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    lines = []
    p = Progress("paths", 4, show=False, log=lines.append, weight=10.0)
    p.advance(2, 1.0)
    assert lines[-1] == "  paths: 2/4 ( 50%), 10.0 s, ~90 s left", lines
    clock = iter([0.0, 10.0, 10.0])
    q = Progress("paths", 4, show=False, log=lines.append)
    q.advance(2)
    assert lines[-1] == "  paths: 2/4 ( 50%), 10.0 s, ~10 s left", lines


def test_a_store_of_the_layout_before_is_emptied_with_one_line_not_misread(project, capsys):
    """A store written by a drumflow of SCHEMA_VERSION 3 (a row per cell): status names its layout, a read-only
    look finds no cells in it, and the next run says in one line that it drops them, then computes them."""
    from pipeline import overhead

    folder = project / "results" / ".cache"
    folder.mkdir(parents=True)
    db = overhead.layout3_store(folder)
    with db:
        db.execute("INSERT INTO cells VALUES ('k', 'noisy', 'v', '{}', x'00', 'c', 0)")
        db.execute("PRAGMA user_version = 3")
    db.close()
    write_spec(project / "experiments", noisy(seeds=2), "noisy.toml")
    assert main(["status"]) == 0
    assert "a cell store of layout 3" in capsys.readouterr().out
    assert cellstore.CellStore(project / "results", readonly=True).get(["k"]) == {}
    code, io = run(project, capsys, noisy(seeds=2))
    note = [line for line in io.err.splitlines() if "layout" in line]
    assert code == 0 and len(note) == 1 and "written in layout 3" in note[0] and "its 1 cells are dropped" in note[0]
    assert cells_line(io.out) == (4, 0, 4)
    assert stored_cells(project / "results" / cellstore.FILE) == 4
