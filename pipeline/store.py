"""The netCDF store: provenance, atomic writes, and reuse of up-to-date datasets.

A dataset is up to date when its stored `spec_hash` (canonical spec + the study's numerics
version) equals the one its spec gives now. Writes go to a temporary file in the target
folder, renamed into place once complete, with the mode the umask gives. drumflow overwrites
only its own datasets: any other file at an output path is refused before anything runs.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import re
import subprocess
import tempfile
from pathlib import Path

import xarray as xr

from . import __version__
from .errors import Fault, UsageError, fault_reason, write_fault


def git_commit() -> str:
    """HEAD of the checkout the package runs from, '+dirty' when its tracked files outside results/ are
    modified (datasets and figures are outputs, not code), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if top.returncode != 0 or head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)results"], cwd=top.stdout.strip(), capture_output=True, text=True,
                               timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _readable(path: str) -> str:
    """A path as text netCDF can store: a name read under a C locale holds its bytes as surrogates
    (os.fsdecode), which are decoded here as the UTF-8 they are, or replaced."""
    return os.fsencode(path).decode("utf-8", "replace")


def provenance(spec, numerics_version: str, wall_time_s: float) -> dict:
    from .spec import to_toml

    attrs = {
        "Conventions": "CF-1.10",
        "title": f"drumflow {spec.study} study '{spec.name}'",
        "institution": "drumflow",
        "source": f"drumflow {__version__}: {spec.study} study of the minimal model of granular surface flow "
                  f"(numerics {numerics_version})",
        "history": f"{_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')}: drumflow run "
                   f"{_readable(spec.path)}",
        "references": REFERENCE,
        "study": spec.study,
        "spec_name": spec.name,
        "spec_path": _readable(spec.path),
        "spec_text": spec.text,
        "spec_effective": to_toml(spec),
        "spec_overrides": "; ".join(spec.overrides),
        "spec_canonical": json.dumps(spec.canonical(), sort_keys=True),
        "spec_hash": spec.hash(numerics_version),
        "numerics_version": numerics_version,
        "drumflow_version": __version__,
        "git_commit": git_commit(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": float(round(wall_time_s, 3)),
    }
    if spec.integrator is not None:
        for key, value in vars(spec.integrator).items():
            attrs[f"integrator_{key}"] = value
    return attrs


def _start_time(pid: int) -> int | None:
    """A process's start time in clock ticks since boot (Linux /proc), None where it cannot be read: with
    the PID, it names one process, so a PID the system has since given to another is not mistaken for it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])   # field 22; the name in () may hold spaces
    except (OSError, ValueError, IndexError):
        return None


_TMP = re.compile(r"^\.(?P<name>.+)\.drumflow-(?P<pid>\d+)-(?P<start>\d+)\.[A-Za-z0-9_]{8}\.tmp$")


def temporary(path) -> Path:
    """A new, empty temporary file beside `path`, named .NAME.drumflow-PID-START.XXXXXXXX.tmp (the pattern
    remove_stale_temporaries knows), with the mode the umask gives any new file (mkstemp alone: 0600)."""
    path = Path(path)
    pid = os.getpid()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:100]}.drumflow-{pid}-{_start_time(pid) or 0}.", suffix=".tmp",
                               dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def replace_atomically(path, write) -> Path:
    """write(tmp) into a temporary beside `path`, then rename it into place: a complete file or none, never a
    partial one; the temporary is removed on any failure, and a fault is one line (errors.Fault)."""
    path = Path(path)
    tmp = None
    try:
        tmp = temporary(path)
        write(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        # The reason first: the disk is seen full only while the temporary still fills it.
        reason = write_fault(e, path) if isinstance(e, (OSError, RuntimeError)) else None
        if tmp is not None and tmp.exists():
            tmp.unlink()
        if reason is not None:   # netCDF reports a full disk as RuntimeError: HDF error
            raise Fault(f"{path}: cannot be written ({reason}); the file there before, if any, is unchanged") from None
        raise
    return path


def write(ds: xr.Dataset, path) -> Path:
    """Write ds to path atomically: complete file or no file, never a partial one.

    Coordinates get no _FillValue (CF forbids missing coordinate values); the file gets the mode the
    umask gives, as any new file would.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    encoding = {name: {"_FillValue": None} for name in ds.coords if ds[name].dtype.kind == "f"}
    return replace_atomically(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4",
                                                             encoding=encoding))


class ForeignFile(UsageError):
    """A file drumflow did not write, at the path of one of its outputs: refused, never overwritten."""

    def __init__(self, path):
        self.path = Path(path)
        super().__init__(f"{path}: exists and is not a drumflow dataset; drumflow does not overwrite it: move it "
                         f"away (mv {path} {path}.mine) and run again")


NETCDF_SIGNATURES = (b"\x89HDF\r\n\x1a\n", b"CDF\x01", b"CDF\x02")


def global_attrs(path) -> dict:
    """A netCDF file's global attributes (its provenance, for a drumflow dataset), without loading its data.
    Raises what netCDF and HDF raise for a file that does not open (OSError, ValueError and others)."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return dict(ds.attrs)


def ours(attrs: dict) -> bool:
    """Whether global attributes are a drumflow dataset's provenance."""
    return "drumflow_version" in attrs and "spec_hash" in attrs


def replaceable(path) -> bool:
    """A regular file drumflow may replace: one of its datasets, or a damaged netCDF file (a truncated or
    corrupt dataset, which make recomputes). Anything else is somebody's file."""
    path = Path(path)
    if not path.is_file():
        return False
    try:
        return ours(global_attrs(path))
    except Exception:   # not readable as netCDF: replaceable only if it is a damaged one
        try:
            with open(path, "rb") as f:
                return f.read(8).startswith(NETCDF_SIGNATURES)
        except OSError:
            return False


def check_writable(path, create_parent=True) -> None:
    """Refuse, before anything runs, an output path that cannot or must not be written.

    The path must be absent or a drumflow dataset, if damaged (never a spec, a device, a FIFO, a folder
    or a stranger's file); its folder must exist (or be creatable, for the results folder) and take a new
    file of that name, which also catches read-only folders and names too long for the file system.
    """
    path = Path(path)
    try:
        limit = os.pathconf(path.parent if path.parent.is_dir() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if len(os.fsencode(path.name)) > limit:
        raise UsageError(f"{path}: cannot be written (file name too long: {len(os.fsencode(path.name))} bytes, the "
                         f"file system takes {limit})")
    if path.exists() or path.is_symlink():
        if path.is_dir():
            raise UsageError(f"{path}: is a folder, not a dataset path")
        if not replaceable(path):
            raise ForeignFile(path)
    parent = path.parent
    if not parent.is_dir():
        if parent.exists() or not create_parent:
            raise UsageError(f"{path}: its folder {parent} does not exist")
        try:
            parent.mkdir(parents=True)
        except OSError as e:
            raise UsageError(f"{path}: cannot create its folder {parent} ({e.strerror})") from None
    try:
        temporary(path).unlink()
    except OSError as e:
        raise UsageError(f"{path}: cannot be written ({fault_reason(e)})") from None


def git_tracked(path) -> bool:
    """Whether git tracks the file at `path` (False outside a repository, or without git)."""
    path = Path(path)
    try:
        r = subprocess.run(["git", "ls-files", "--error-unmatch", path.name], cwd=path.parent, capture_output=True,
                           timeout=5)
        return r.returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def check_replaceable_by(path, spec, force: bool) -> None:
    """Refuse, before anything runs, to replace a drumflow dataset that another spec made: a dataset replaced
    only by a run of the spec file it came from (or with --force), and a dataset git tracks never by a run of
    another study. A damaged dataset, whose provenance cannot be read, is recomputed as before."""
    path = Path(path)
    if not path.is_file():
        return
    try:
        attrs = global_attrs(path)
    except Exception:   # damaged: make recomputes it
        return
    made_from, study, spec_name = attrs.get("spec_path"), attrs.get("study"), attrs.get("spec_name")
    if made_from is None:
        return
    if study is not None and study != spec.study and git_tracked(path):
        raise UsageError(f"{path}: is tracked by git and holds the {study} study, not {spec.study}; drumflow does "
                         f"not replace it: choose another --name or --out")
    # The same file, or (a run from another folder: the stored path is relative to where it ran) a file of
    # the same name that makes the same dataset name.
    same = os.path.realpath(made_from) == os.path.realpath(spec.path) or (
        Path(made_from).name == Path(spec.path).name and spec_name == spec.name)
    if not same and not force:
        raise UsageError(f"{path}: was made from {made_from}, not {spec.path}; drumflow does not replace it: choose "
                         f"another --name or --out, or --force to replace it")


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove the temporary files of drumflow's own writes whose process is gone (killed while writing):
    only names of temporary()'s pattern, and only when no process with that PID and start time runs."""
    removed = []
    for tmp in Path(folder).glob(".*.drumflow-*.tmp"):
        m = _TMP.match(tmp.name)
        if m is None or not tmp.is_file() or tmp.is_symlink():
            continue
        pid, start = int(m["pid"]), int(m["start"])
        if _alive(pid) and (start == 0 or _start_time(pid) in (None, start)):
            continue
        try:
            tmp.unlink()
            removed.append(tmp)
        except OSError:
            pass
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def dataset_path(results, name: str) -> Path:
    """Where the dataset called `name` lives: RESULTS/<name>.nc (the one place this rule is written)."""
    return Path(results) / f"{name}.nc"


def read(path) -> xr.Dataset:
    """Load a dataset fully into memory (the file is closed on return); a corrupt file is a one-line refusal."""
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, ValueError, KeyError, RuntimeError) as e:
        raise UsageError(f"{path}: cannot be read ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else 'corrupt'}); run make to recompute it") from None


def file_state(path, spec_hash: str) -> str:
    """'up to date', 'stale', 'missing', 'unreadable (reason)', 'corrupt (reason)' (a damaged drumflow
    dataset, which make recomputes) or 'foreign (reason)' (somebody's file, which make refuses to replace)."""
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return "missing"
    if path.is_symlink() or not path.is_file():
        return "foreign (a link or not a regular file; make will not replace it: move it away)"
    if not os.access(path, os.R_OK):
        return "unreadable (permission denied)"
    try:
        attrs = global_attrs(path)
    except Exception as e:   # truncated or not netCDF: HDF and netCDF raise OSError, ValueError and others
        if replaceable(path):
            return f"corrupt ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else 'cannot be opened'}; " \
                   f"make recomputes it)"
        return "foreign (not a netCDF file; make will not replace it: move it away)"
    if not ours(attrs):
        return "foreign (a netCDF file without drumflow's provenance; make will not replace it: move it away)"
    return "up to date" if attrs["spec_hash"] == spec_hash else "stale"


REFERENCE = ("Surface flow of rotated granular systems and the impact of macromechanical stochastics "
             "(the paper's copy gives no authors or venue; see docs/methods.md)")
