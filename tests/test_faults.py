"""Hostile input and faults: each case either gives the right numbers or one line that says what is wrong and
what to do, never a traceback and never a wrong number (issue 16).

Cases, by the part they attack: concurrent runs in one process; the cell store (edited, renamed, bit-flipped,
truncated, random bytes); figure paths held by somebody's file or a link; temporaries; a full disk or a
file-size limit; the run history; files at dataset paths; the spec reader; a scheduler that is not dask; the
Python API's arguments.
"""
from __future__ import annotations

import io
import os
import random
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import drumflow
from pipeline import cells as cellstore
from pipeline import store, tracking
from pipeline.cli import main

from .helpers import MODEL, write_spec

ROOT = Path(__file__).parents[1]


def tiny(name="tiny", omegas="[0.1, 0.6]", seeds=2, base_seed=1, t_end=12):
    return f'name = "{name}"\nstudy = "noisy"\n' + MODEL + f"""
[sweep]
omega = {omegas}
Delta = [0.05]
seeds = {seeds}
base_seed = {base_seed}
[integrator]
dt = 2e-3
t_end = {t_end}
transient = 2
"""


def numbers(ds) -> dict:
    return {k: ds[k].values.tobytes() for k in sorted(ds.data_vars) if ds[k].dtype.kind in "fiu"
            and k not in ("wall_time",)}


def one_line(err: str) -> str:
    """The one message line of a run's stderr (progress lines aside), with no traceback."""
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.startswith("drumflow:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------------ concurrency in one process

@pytest.mark.parametrize("use_cache", [False, True])
def test_concurrent_runs_in_one_process_each_return_their_own_numbers(project, use_cache):
    """Three specs run at once from three threads (released together by a barrier), beside an unrelated dask
    computation in a fourth: each returns what it returns alone, bit for bit. Before the fix, one call could
    return another's numbers (dask's process-wide callbacks), and with the store on both failed."""
    import dask
    import dask.array as da

    specs = [write_spec(project / "experiments", tiny(f"c{k}", omegas=o, base_seed=k + 1), f"c{k}.toml")
             for k, o in enumerate(("[0.1, 0.6]", "[0.3]", "[0.2, 0.5, 0.8]"))]
    alone = [numbers(drumflow.run(s, workers=2, use_cache=False)) for s in specs]
    for round_ in range(3):
        results_dir = project / f"results-{round_}"
        barrier = threading.Barrier(len(specs) + 1)
        got, errors = [None] * len(specs), []

        def one(k):
            try:
                barrier.wait()
                got[k] = numbers(drumflow.run(specs[k], workers=2, use_cache=use_cache, results=results_dir))
            except BaseException as e:   # noqa: BLE001 (reported below)
                errors.append(e)

        def unrelated():
            barrier.wait()
            with dask.config.set(scheduler="threads"):
                da.ones((400, 400), chunks=50).sum().compute()

        threads = [threading.Thread(target=one, args=(k,)) for k in range(len(specs))]
        threads.append(threading.Thread(target=unrelated))
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert got == alone, f"round {round_}: a concurrent run returned other numbers"


def test_the_store_may_be_used_from_another_thread(project):
    db = cellstore.CellStore(project / "results")
    what = {"study": "x", "n": 1}
    out = []
    t = threading.Thread(target=lambda: out.append(db.put([(cellstore.cell_key(what), "x", "1", cellstore.canonical(what),
                                                             {"status": 0, "a": 1.5})])))
    t.start()
    t.join()
    assert out == [1] and db.get([cellstore.cell_key(what)])[cellstore.cell_key(what)]["a"] == 1.5
    db.close()


# ------------------------------------------------------------------------ a verified store

@pytest.fixture
def stored(project, capsys):
    """A project whose store holds the cells of a tiny spec, and that spec's numbers computed without it."""
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    assert main(["run", str(spec)]) == 0
    reference = numbers(store.read(project / "results" / "tiny.nc"))
    capsys.readouterr()
    return spec, reference, project / "results" / cellstore.FILE


def rerun(spec, capsys):
    code = main(["run", str(spec), "--force"])
    out = capsys.readouterr()
    return code, out.out, out.err


def first_chunk(con):
    """(id, cells, header, records) of a store's first chunk, read by SQLite directly."""
    return con.execute("SELECT id, n, header, records FROM chunks ORDER BY id").fetchone()


def test_a_hand_edited_value_is_recomputed_with_a_warning(stored, capsys):
    """A value edited in place fails its chunk's checksum: every cell of that chunk is recomputed, none served."""
    spec, reference, db = stored
    con = sqlite3.connect(db)
    cid, n, header, records = first_chunk(con)
    f = io.BytesIO(bytes(header))
    np.lib.format.read_magic(f)
    dtype = np.lib.format.read_array_header_1_0(f)[2]
    edited = np.frombuffer(bytes(records), dtype, n).copy()
    edited["phi_mean"][0] *= 1.001
    with con:
        con.execute("UPDATE chunks SET records = ? WHERE id = ?", (edited.tobytes(), cid))
    total = con.execute("SELECT count(*) FROM cells").fetchone()[0]
    con.close()
    code, out, err = rerun(spec, capsys)
    assert code == 0 and f"{n} stored cells failed their check" in one_line(err)
    assert f"{total - n} cached, {n} to compute" in out
    assert numbers(store.read(spec.parent.parent / "results" / "tiny.nc")) == reference


def test_a_cell_indexed_at_another_place_is_recomputed_alone(stored, capsys):
    """The index is outside the chunks' checksums: a cell whose index row points at another cell's place fails
    the key check there, and only it is recomputed."""
    spec, reference, db = stored
    con = sqlite3.connect(db)
    with con:
        con.execute("UPDATE cells SET slot = (slot + 1) % (SELECT n FROM chunks WHERE id = chunk) "
                    "WHERE id = (SELECT min(id) FROM cells)")
    total, = con.execute("SELECT count(*) FROM cells").fetchone()
    con.close()
    code, out, err = rerun(spec, capsys)
    assert code == 0 and "1 stored cells failed their check" in one_line(err)
    assert f"{total - 1} cached, 1 to compute" in out
    assert numbers(store.read(spec.parent.parent / "results" / "tiny.nc")) == reference


def test_a_renamed_field_is_recomputed_not_a_keyerror(stored, capsys):
    spec, reference, db = stored
    con = sqlite3.connect(db)
    cid, _, header, _ = first_chunk(con)
    with con:
        con.execute("UPDATE chunks SET header = ? WHERE id = ?", (bytes(header).replace(b"phi_mean", b"phi_meaN", 1), cid))
    con.close()
    code, out, err = rerun(spec, capsys)
    assert code == 0 and "failed their check" in one_line(err)
    assert numbers(store.read(spec.parent.parent / "results" / "tiny.nc")) == reference
    assert "4 cached" in rerun(spec, capsys)[1], "the recomputed cell is stored again"


def test_random_bit_flips_are_recomputed_or_refused_never_served(stored, capsys, tmp_path):
    """120 single-bit flips (fixed seed) anywhere in a copy of the store: each run either serves the right
    numbers (recomputing what failed its check, with a warning) or refuses in one line; never other numbers."""
    spec, reference, db = stored
    results = db.parent.parent
    con = sqlite3.connect(db)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")   # every cell in the main file
    con.close()
    pristine = db.read_bytes()
    rng = random.Random(16)
    outcomes = {"served": 0, "recomputed": 0, "refused": 0}
    for _ in range(120):
        for suffix in ("-wal", "-shm"):
            Path(str(db) + suffix).unlink(missing_ok=True)
        data = bytearray(pristine)
        bit = rng.randrange(8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
        db.write_bytes(bytes(data))
        (results / "tiny.nc").unlink(missing_ok=True)
        code = main(["run", str(spec)])
        out = capsys.readouterr()
        if code == 0:
            assert numbers(store.read(results / "tiny.nc")) == reference, f"bit {bit}: other numbers served"
            outcomes["recomputed" if "failed their check" in out.err or "0 cached" in out.out else "served"] += 1
        else:
            assert code == 2 and "clean --aside" in one_line(out.err), (bit, out.err)
            outcomes["refused"] += 1
    assert sum(outcomes.values()) == 120 and outcomes["recomputed"] > 0, outcomes


@pytest.mark.parametrize("damage", ["truncated", "random bytes"])
def test_a_store_sqlite_cannot_read_gets_one_line_and_a_remedy(stored, capsys, damage):
    spec, reference, db = stored
    results = db.parent.parent
    con = sqlite3.connect(db)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    data = bytearray(db.read_bytes())
    if damage == "truncated":
        data = data[:len(data) // 3 + 100]
    else:
        data[1024:1024 + 8192] = np.random.default_rng(3).bytes(8192)
    db.write_bytes(bytes(data))
    (results / "tiny.nc").unlink()
    for argv in (["run", str(spec)], ["make", "-n"], ["clean"], ["status"], ["make"]):
        code = main(argv)
        err = capsys.readouterr().err
        if code != 0:
            assert code == 2 and "clean --aside" in one_line(err), (argv, err)
    assert main(["clean", "--aside"]) == 0
    assert "moved aside" in capsys.readouterr().out and not db.exists()
    assert main(["run", str(spec)]) == 0
    assert numbers(store.read(results / "tiny.nc")) == reference


def test_status_reports_the_store_and_its_failing_cells(stored, capsys):
    spec, _, db = stored
    main(["status"])
    assert "4 cells" in capsys.readouterr().out
    con = sqlite3.connect(db)
    with con:
        con.execute("UPDATE chunks SET checksum = 'x' WHERE id = (SELECT min(id) FROM chunks)")
    n, = con.execute("SELECT n FROM chunks WHERE id = (SELECT min(id) FROM chunks)").fetchone()
    con.close()
    main(["status"])
    assert f"{n} fail their check" in capsys.readouterr().out


def test_the_store_honours_the_umask(project):
    old = os.umask(0o002)
    try:
        cellstore.CellStore(project / "results").close()
    finally:
        os.umask(old)
    assert (project / "results" / cellstore.FILE).stat().st_mode & 0o777 == 0o664


# ------------------------------------------------------------------------ figures drumflow owns

def test_figure_paths_held_by_other_files_or_links_are_refused(stored, capsys, tmp_path):
    spec, _, _ = stored
    figs = spec.parent.parent / "results" / "figures" / "tiny"
    assert main(["figures"]) == 0
    capsys.readouterr()
    mine = figs / "fig3.png"
    mine.write_bytes(b"my own figure")
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me")
    (figs / "criterion.png").unlink()
    (figs / "criterion.png").symlink_to(outside)
    assert main(["figures"]) == 2
    out = capsys.readouterr()
    assert "phi_shift.png: written" in out.out            # the others are drawn
    assert "not a figure drumflow wrote" in one_line(out.err) and "1 more" in out.err
    assert mine.read_bytes() == b"my own figure" and outside.read_text() == "keep me"
    assert (figs / "criterion.png").is_symlink()


def test_a_png_that_does_not_open_is_stale_and_redrawn(stored, capsys):
    spec, _, _ = stored
    main(["figures"])
    png = spec.parent.parent / "results" / "figures" / "tiny" / "fig3.png"
    whole = png.read_bytes()
    png.write_bytes(whole[:len(whole) // 2])   # a crash mid-write (before atomic writes)
    capsys.readouterr()
    assert main(["make"]) == 0
    assert "fig3.png: written" in capsys.readouterr().out and png.read_bytes() == whole


def test_figures_are_written_through_a_temporary(stored, monkeypatch):
    """A failure while saving leaves the old figure as it was, and no temporary behind."""
    import matplotlib.figure

    spec, _, _ = stored
    main(["figures"])
    figs = spec.parent.parent / "results" / "figures" / "tiny"
    before = (figs / "fig3.png").read_bytes()

    def broken(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG half")
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken)
    assert main(["figures", "fig3"]) == 1
    assert (figs / "fig3.png").read_bytes() == before and not list(figs.glob(".*tmp"))


def test_only_drumflows_dead_temporaries_are_removed(project):
    folder = project / "results"
    mine = folder / ".notes.nc.424242.mine.tmp"
    mine.write_text("a user's file")
    live_other = folder / f".x.nc.drumflow-1-{12345678}.abcdefgh.tmp"   # PID 1 lives, but started at another time
    live_other.write_text("")
    ours = store.temporary(folder / "y.nc")                          # this process: alive
    dead = folder / ".z.nc.drumflow-999999999-5.abcdefgh.tmp"
    dead.write_text("")
    removed = store.remove_stale_temporaries(folder)
    assert mine.exists() and ours.exists()
    assert set(removed) == {live_other, dead}


# ------------------------------------------------------------------------ disk full, file-size limit

def _cli(args, cwd, limit_kb=None, env=None):
    pre = f"ulimit -f {limit_kb}; " if limit_kb else ""
    cmd = pre + " ".join([sys.executable, "-m", "pipeline", *args])
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_a_file_size_limit_during_the_dataset_write_is_one_line_and_keeps_the_old_dataset(project):
    """ulimit -f: the dataset write fails with one line (exit 1) that says why, the old dataset stays, and
    no temporary is left behind."""
    write_spec(project / "experiments", tiny(seeds=40, t_end=4), "tiny.toml")
    first = _cli(["run", "experiments/tiny.toml", "--name", "big", "--set", "sweep.seeds=1", "--no-cache"], project)
    assert first.returncode == 0, first.stderr
    old = (project / "results" / "big.nc").read_bytes()
    r = _cli(["run", "experiments/tiny.toml", "--name", "big", "--no-cache"], project, limit_kb=len(old) // 1024 + 2)
    assert r.returncode == 1, r.stdout + r.stderr
    line = one_line(r.stderr)
    assert "results/big.nc: cannot be written" in line and "file-size limit" in line, line
    assert (project / "results" / "big.nc").read_bytes() == old
    assert not list((project / "results").glob(".*.tmp"))


def test_a_file_size_limit_while_storing_cells_keeps_what_was_stored(project):
    """The store cannot grow: one line (exit 1); the store still opens, keeps the cells stored before, and a
    rerun without the limit computes only the rest."""
    write_spec(project / "experiments", tiny(seeds=400, t_end=3), "tiny.toml")
    assert _cli(["run", "experiments/tiny.toml", "--set", "sweep.seeds=2", "--name", "few"], project).returncode == 0
    db = project / "results" / cellstore.FILE
    before = len(cellstore.CellStore(project / "results").keys())
    limit = max(p.stat().st_size for p in db.parent.glob("cells.sqlite*")) // 1024 + 8
    r = _cli(["run", "experiments/tiny.toml"], project, limit_kb=limit)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "cells.sqlite: the cell store cannot be written" in one_line(r.stderr)
    kept = len(cellstore.CellStore(project / "results").keys())
    assert kept >= before
    again = _cli(["run", "experiments/tiny.toml"], project)
    assert again.returncode == 0 and f"{kept} cached, {800 - kept} to compute" in again.stdout, again.stdout


def test_a_history_that_cannot_be_written_is_a_warning(project, capsys):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    (project / "results" / tracking.HISTORY).mkdir()   # a folder where the history file goes
    assert main(["run", str(spec), "--no-cache"]) == 0
    err = capsys.readouterr().err
    assert "this run is not recorded in the history" in err and (project / "results" / "tiny.nc").exists()


def test_log_and_history_come_after_the_output_checks(project, capsys):
    """A name too long for the log file, with --out elsewhere: the run goes on, one warning."""
    long = "n" * 240
    spec = write_spec(project / "experiments", tiny(long), "long.toml")
    out = project / "elsewhere.nc"
    assert main(["run", str(spec), "--out", str(out), "--no-cache"]) == 0
    assert out.exists()


def test_a_non_ascii_spec_path_under_a_c_locale(project):
    write_spec(project / "experiments", tiny("ete"), "été.toml")
    r = _cli(["run", "experiments/été.toml", "--no-cache"], project, env={"LC_ALL": "C", "LANG": "C",
                                                                         "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"})
    assert r.returncode == 0, r.stderr


# ------------------------------------------------------------------------ the history

@pytest.mark.parametrize("line", [b'{"name": "x"}', b"[1,2]", b"null", b"\xff\xfe not utf-8", b'{"time": 3}',
                                  b'{"time": "t", "name": "x", "exit_status": "0"}'])
def test_history_lines_of_another_shape_are_skipped_and_counted(project, capsys, line):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    assert main(["run", str(spec), "--no-cache"]) == 0
    history = project / "results" / tracking.HISTORY
    history.write_bytes(history.read_bytes() + line + b"\n")
    spec.write_text(spec.read_text().replace("t_end = 12", "t_end = 13"))   # stale: make -n reads the history
    capsys.readouterr()
    for argv in (["log"], ["make", "-n"]):
        assert main(argv) == 0
        out = capsys.readouterr()
        assert "1 lines skipped" in one_line(out.err), out.err
    assert len(tracking.history(project / "results", warn=False)) == 1


# ------------------------------------------------------------------------ files at dataset paths

@pytest.mark.parametrize("content", [b"", b"garbage, not netCDF"])
def test_a_foreign_file_at_a_dataset_path(project, capsys, content):
    write_spec(project / "experiments", tiny("a"), "a.toml")
    write_spec(project / "experiments", tiny("b"), "b.toml")
    (project / "results" / "a.nc").write_bytes(content)
    assert main(["status"]) == 0
    assert "a.toml: foreign" in capsys.readouterr().out
    assert main(["make"]) == 2
    out = capsys.readouterr()
    assert "results/a.nc: exists and is not a drumflow dataset" in out.err and "mv " in out.err
    assert "Traceback" not in out.err
    assert (project / "results" / "b.nc").exists(), "make goes on with the other specs"
    assert (project / "results" / "a.nc").read_bytes() == content


# ------------------------------------------------------------------------ the spec and the scheduler

def test_an_absurd_delta_blames_delta(project, capsys):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    assert main(["run", str(spec), "--set", "model.delta=1e308"]) == 2
    assert "model.delta" in one_line(capsys.readouterr().err)


def test_a_newline_in_a_set_value_is_refused(project, capsys):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    assert main(["run", str(spec), "--set", "sweep.seeds=2\nx"]) == 2
    assert "--set sweep.seeds" in one_line(capsys.readouterr().err)


def test_a_scheduler_that_answers_but_is_not_dask(project):
    import socket
    import time

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]

    def serve():
        for _ in range(4):
            try:
                c, _ = server.accept()
            except OSError:
                return
            c.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n" + b"\xff" * 256)
    threading.Thread(target=serve, daemon=True).start()
    write_spec(project / "experiments", tiny(), "tiny.toml")
    t0 = time.monotonic()
    r = _cli(["run", "experiments/tiny.toml", "--scheduler", f"tcp://127.0.0.1:{port}"], project)
    server.close()
    assert time.monotonic() - t0 < 15
    assert r.returncode == 2 and "not as a dask scheduler" in one_line(r.stderr), r.stderr
    assert "Exception ignored" not in r.stderr


# ------------------------------------------------------------------------ the Python API at the door

@pytest.mark.parametrize("kwargs, error, words", [
    (dict(set="sweep.seeds=2"), TypeError, "wrap a single override in a list"),
    (dict(set=[3]), TypeError, "'KEY=VALUE' string"),
    (dict(workers="2"), TypeError, "workers: a positive int"),
    (dict(workers=2.5), TypeError, "workers: a positive int"),
    (dict(workers=-3), ValueError, "workers: a positive int"),
    (dict(workers=True), TypeError, "workers"),
    (dict(client=42), TypeError, "client: a distributed.Client"),
    (dict(results=3), TypeError, "results: a path"),
])
def test_the_api_checks_its_arguments_at_the_door(project, kwargs, error, words):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    with pytest.raises(error, match=words.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        drumflow.run(spec, **kwargs)


def test_the_api_takes_set_as_a_mapping(project):
    spec = write_spec(project / "experiments", tiny(), "tiny.toml")
    a = drumflow.run(spec, set={"sweep.seeds": 1, "sweep.omega": [0.3]}, use_cache=False)
    b = drumflow.run(spec, set=["sweep.seeds=1", "sweep.omega=[0.3]"], use_cache=False)
    assert a.sizes["seed"] == 1 and numbers(a) == numbers(b)


def test_the_api_refuses_other_things(project):
    with pytest.raises(TypeError, match="spec_or_path"):
        drumflow.run(42)
    with pytest.raises(TypeError, match="datasets"):
        drumflow.figure("fig3", None)
    with pytest.raises(TypeError, match="name"):
        drumflow.figure(3, {})
    with pytest.raises(TypeError, match="client"):
        drumflow.run(write_spec(project / "experiments", tiny(), "t.toml"), client=object())


def test_make_n_lists_exactly_what_make_writes(project, capsys):
    write_spec(project / "experiments", tiny("a"), "a.toml")   # no trajectories asked: no trajectories.png
    assert main(["make", "-n"]) == 0
    would = {line.split("would write ", 1)[1] for line in capsys.readouterr().out.splitlines()
             if line.startswith("would write ")}
    assert main(["make"]) == 0
    wrote = {line.split(": written")[0] for line in capsys.readouterr().out.splitlines() if line.endswith(": written")}
    assert would == wrote and not any("trajectories" in p for p in wrote), (would, wrote)


def _read_only_results(project, argv):
    """drumflow ARGV with results/ bind-mounted read-only, in a mount namespace of its own (root only)."""
    import shutil

    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("a read-only bind mount needs root and unshare")
    cmd = (f"mount --bind -o ro results results && {sys.executable} -m pipeline "
           + " ".join(f"'{a}'" for a in argv))
    r = subprocess.run(["unshare", "-m", "bash", "-c", cmd], cwd=project, capture_output=True, text=True, timeout=300)
    if "mount:" in r.stderr:
        pytest.skip(f"no bind mount here: {r.stderr.strip()}")
    return r


def test_a_read_only_results_folder(project):
    """The dataset path itself read-only: refused before computing, one line. Elsewhere, with the store off:
    the run writes its dataset; the log and the history, which live in results/, only warn."""
    write_spec(project / "experiments", tiny(), "tiny.toml")
    r = _read_only_results(project, ["run", "experiments/tiny.toml"])
    assert r.returncode == 2 and "read-only file system" in one_line(r.stderr), r.stderr
    assert "computing" not in r.stdout
    r = _read_only_results(project, ["run", "experiments/tiny.toml", "--out", "elsewhere.nc", "--no-cache"])
    assert r.returncode == 0, r.stderr
    assert "the run log cannot be written" in r.stderr and "not recorded in the history" in r.stderr
    assert (project / "elsewhere.nc").exists() and not list((project / "results").iterdir())


def _on_small_disk(project, free_kb, argv):
    """drumflow ARGV with results/ on a tmpfs that has about FREE_KB free (a mount namespace of its own)."""
    import shutil

    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("a tmpfs of a set size needs root and unshare")
    fill = (f"{sys.executable} -c \"import shutil; f = shutil.disk_usage('results').free - {free_kb} * 1024; "
            f"open('results/filler', 'wb').write(b'x' * max(f, 0))\"")
    cmd = (f"mount -t tmpfs -o size={free_kb + 600}k tmpfs results && {fill} && {sys.executable} -m pipeline "
           + " ".join(f"'{a}'" for a in argv) + "; code=$?; ls -a results; exit $code")
    r = subprocess.run(["unshare", "-m", "bash", "-c", cmd], cwd=project, capture_output=True, text=True, timeout=300)
    if "mount:" in r.stderr:
        pytest.skip(f"no tmpfs here: {r.stderr.strip()}")
    return r


def test_a_full_disk_is_refused_before_computing_where_it_can_be_known(project):
    write_spec(project / "experiments", tiny(), "tiny.toml")
    r = _on_small_disk(project, 300, ["run", "experiments/tiny.toml", "--no-cache"])
    assert r.returncode == 2 and "no space left on device" in one_line(r.stderr), r.stderr
    assert "computing" not in r.stdout


def test_a_disk_that_fills_during_the_write_is_one_line(project):
    """Two long trajectories make the dataset larger than the free space the early check asks for: the write
    fails with ENOSPC, said in one line (exit 1), and no temporary is left."""
    write_spec(project / "experiments", tiny(t_end=60) + """[output]
trajectories = [{ omega = 0.1, Delta = 0.05, seed = 0 }, { omega = 0.6, Delta = 0.05, seed = 1 }]
trajectory_dt = 2e-3
trajectory_t = 55
""", "tiny.toml")
    r = _on_small_disk(project, 1100, ["run", "experiments/tiny.toml", "--no-cache"])
    assert r.returncode == 1, r.stdout + r.stderr
    assert "results/tiny.nc: cannot be written" in one_line(r.stderr) and "no space left" in r.stderr
    assert ".tmp" not in r.stdout.split("computing")[-1].split("written")[-1]   # the folder's listing


# ------------------------------------------------------------------------ names are protected (issue 19 item 2)

def test_a_name_replaces_only_a_dataset_of_the_same_spec_file(project, capsys):
    """`--name X` once replaced results/X.nc whatever had made it, and exited 0."""
    first = write_spec(project / "experiments", tiny("mine"), "mine.toml")
    other = write_spec(project / "experiments", tiny("other", seeds=1), "other.toml")
    assert main(["run", str(first)]) == 0
    before = (project / "results" / "mine.nc").read_bytes()
    capsys.readouterr()
    assert main(["run", str(other), "--name", "mine"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "was made from" in line and "--force" in line and "another --name" in line, line
    assert (project / "results" / "mine.nc").read_bytes() == before
    first.write_text(first.read_text().replace("seeds = 2", "seeds = 1"))   # the same file, edited: replaced
    assert main(["run", str(first)]) == 0
    assert main(["run", str(other), "--name", "mine", "--force"]) == 0
    assert store.read(project / "results" / "mine.nc").attrs["spec_path"] == str(other)


def test_a_dataset_git_tracks_is_never_replaced_by_another_study(project, capsys):
    subprocess.run(["git", "init", "-q"], cwd=project, check=True)
    det = write_spec(project / "experiments", 'name = "deterministic"\nstudy = "deterministic"\n' + MODEL
                     + "[sweep]\nomega = [0.1, 0.5]\n", "deterministic.toml")
    assert main(["run", str(det)]) == 0
    subprocess.run(["git", "add", "results/deterministic.nc"], cwd=project, check=True)
    capsys.readouterr()
    noisy_spec = write_spec(project / "experiments", tiny("x"), "x.toml")
    assert main(["run", str(noisy_spec), "--name", "deterministic", "--force"]) == 2
    assert "tracked by git" in one_line(capsys.readouterr().err)
    assert store.read(project / "results" / "deterministic.nc").attrs["study"] == "deterministic"


def test_diff_refuses_datasets_of_different_studies_unless_forced(project, capsys):
    """`diff fig3 deterministic` ended in a traceback, and `diff fig3 phase` compared same-named variables."""
    assert main(["run", str(write_spec(project / "experiments", tiny("a"), "a.toml"))]) == 0
    det = write_spec(project / "experiments", 'name = "d"\nstudy = "deterministic"\n' + MODEL
                     + "[sweep]\nomega = [0.1, 0.6]\n", "d.toml")
    assert main(["run", str(det)]) == 0
    capsys.readouterr()
    assert main(["diff", "a", "d"]) == 2
    assert "--force" in one_line(capsys.readouterr().err)
    assert main(["diff", "a", "d", "--force"]) == 0
    assert "Traceback" not in capsys.readouterr().err


def test_clean_n_counts_and_removes_nothing(stored, capsys):
    spec, _, db = stored
    spec.write_text(spec.read_text().replace("seeds = 2", "seeds = 1"))   # two of the four cells unreferenced
    before = db.read_bytes()
    assert main(["clean", "-n"]) == 0
    assert "would remove 2 stored cells" in capsys.readouterr().out
    assert db.read_bytes() == before and len(cellstore.CellStore(db.parent.parent).keys()) == 4
    assert main(["clean"]) == 0
    assert "removed 2 stored cells" in capsys.readouterr().out
