"""Refusals a user can cause, and the exit codes the CLI gives them.

The lowest module of the package: it imports nothing of drumflow, so every layer can raise these
without importing a layer above it.
"""
from __future__ import annotations

EXIT_BAD_INPUT = 2   # a refusal: one line on stderr, nothing computed or written
EXIT_INTERRUPTED = 130


class DrumflowError(Exception):
    """A refusal the CLI prints on one line (exit code EXIT_BAD_INPUT)."""


class UsageError(DrumflowError):
    """A refusal that is not about one spec key (a missing dataset, an unknown figure)."""


class SpecError(DrumflowError, ValueError):
    """A spec that cannot run: `path` names the file, `key` the dotted key, `constraint` what must hold."""

    def __init__(self, path, key: str, constraint: str):
        self.path, self.key, self.constraint = str(path), key, constraint
        super().__init__(f"{self.path}: {key}: {constraint}")


class ParameterError(ValueError):
    """An impossible model parameter: `key` names it, `constraint` says what must hold."""

    def __init__(self, key: str, constraint: str):
        super().__init__(f"{key}: {constraint}")
        self.key = key
        self.constraint = constraint


EXIT_FAULT = 1   # a fault after the work began (disk full, an I/O error): one line; what was finished is kept


class Fault(DrumflowError):
    """A file that could not be written or read once computing had begun (exit code EXIT_FAULT), or, with
    exit_code=EXIT_BAD_INPUT, before anything ran."""

    def __init__(self, message: str, exit_code: int = EXIT_FAULT):
        super().__init__(message)
        self.exit_code = exit_code


# errno names a person reads, for the faults a results folder meets
_REASONS = {"ENOSPC": "no space left on device", "EFBIG": "file too large (the file-size limit, ulimit -f)",
            "EDQUOT": "disk quota exceeded", "EROFS": "read-only file system", "EACCES": "permission denied",
            "EPERM": "operation not permitted", "ENAMETOOLONG": "file name too long", "EIO": "an I/O error",
            "ENOENT": "no such file or folder", "EISDIR": "is a folder", "ENOTDIR": "a part of the path is no folder"}


def fault_reason(e: BaseException) -> str:
    """What an OSError means, in words (its errno's name where it has one); other errors by their text."""
    import errno

    if isinstance(e, OSError) and e.errno is not None:
        name = errno.errorcode.get(e.errno, "")
        return _REASONS.get(name, (e.strerror or name).lower())
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def exit_code(e: DrumflowError) -> int:
    return getattr(e, "exit_code", EXIT_BAD_INPUT)


def write_fault(e: BaseException, path) -> str:
    """Why a write to `path` failed, in words: the errno where there is one, else what the folder's free space
    and the file-size limit show (netCDF and SQLite report a full disk or the limit without an errno)."""
    import resource
    import shutil
    from pathlib import Path

    if isinstance(e, OSError) and e.errno is not None:
        return fault_reason(e)
    try:
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        free = shutil.disk_usage(Path(path).parent).free
    except (OSError, ValueError):
        return fault_reason(e)
    if free < 1 << 20:
        return f"no space left on device; {free / 1e6:.1f} MB free"
    if limit != resource.RLIM_INFINITY:
        return f"file too large for the file-size limit (ulimit -f) of {limit / 1e6:.2f} MB; {fault_reason(e)}"
    return fault_reason(e)


class ClusterLost(Fault):
    """The dask scheduler went away during a run (exit code 1); the caller keeps what finished."""

    def __init__(self, address, reason, done=0, total=0, kept=None, where=None):
        text = f"--scheduler {address}: the dask scheduler went away ({reason}) after {done} of {total} cells"
        if kept is not None:
            text += f"; {kept} cells finished in this run are kept in {where}: run again, against a new scheduler, " \
                    f"to compute only the rest"
        super().__init__(text, exit_code=1)
        self.address, self.reason, self.done, self.total, self.kept = address, reason, done, total, kept
