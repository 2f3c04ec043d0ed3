"""numba's on-disk cache, made safe for kernels that compile other modules' code into themselves.

Every module with `cache=True` kernels ends with `track_sources(globals(), ...)`.
"""
import hashlib
import sys
from pathlib import Path


def track_sources(namespace: dict, *modules) -> None:
    """Stamp every cached kernel in `namespace` with a digest of the source files of `modules`.

    numba stamps a cached kernel with its own file only, but these kernels compile the formulas of
    model.py and the constants of schemes.py and status.py into themselves: without this, an edit
    there would leave a stale compiled kernel in __pycache__ that no test could see. The stamp is a
    private attribute of numba's cache (checked on numba 0.68); if it moves, caching stays as numba has it.
    A damaged cache file is recompiled instead of failing (_recompile_when_corrupt).
    """
    digest = hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in modules)).digest()
    for obj in namespace.values():
        cache_file = getattr(getattr(obj, "_cache", None), "_cache_file", None)
        if cache_file is not None and hasattr(cache_file, "_source_stamp"):
            cache_file._source_stamp = digest
            _recompile_when_corrupt(cache_file)


def _recompile_when_corrupt(cache_file) -> None:
    """Treat an unreadable cache entry as a miss: numba then compiles afresh and overwrites it.

    numba catches only OSError when it loads a cache file, so a truncated .nbi or .nbc (a process
    killed while writing it) broke every later run with an UnpicklingError until __pycache__ was
    deleted by hand.
    """
    def guarded(load, missing):
        def wrapper(*args):
            try:
                return load(*args)
            except Exception as e:   # UnpicklingError, EOFError, ValueError ... of a damaged file
                print(f"drumflow: warning: numba cache in {cache_file._cache_path} is damaged "
                      f"({type(e).__name__}); compiling afresh", file=sys.stderr)
                return missing()
        return wrapper

    if hasattr(cache_file, "_load_index") and hasattr(cache_file, "_load_data"):
        cache_file._load_index = guarded(cache_file._load_index, dict)
        cache_file._load_data = guarded(cache_file._load_data, lambda: None)
