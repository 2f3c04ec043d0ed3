"""Figure stages: the registry of figures and what is stale. Datasets from results/ in, PNGs (and PDF, SVG)
to results/figures/ out; no simulation, no numba. The drawings themselves are in drawings.py.

Each figure is registered (@figure) with the canonical datasets it reads, and draws every dataset of its
study; `make` regenerates a figure when its inputs' content or the figure code changed. Model parameters
are coordinates of every dataset: where the first dataset of a figure sweeps one, the figure is drawn once
per parameter set (NAME-phi_s=0.85.png), and the other datasets are matched to that set, or left out when
they hold another one.
"""
from __future__ import annotations

import hashlib
import json
import re
import sys
import zlib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from . import store  # noqa: E402
from .errors import UsageError  # noqa: E402
from .studies import registry  # noqa: E402

FIGURES = {}           # name -> (dataset names, model parameters plotted along, function(datasets) -> Figure)
MODEL_KEYS = ("phi_s", "phi_d", "delta", "Omega0sq")


DPI = {"trajectories": 110, "fig4": 120}   # the rest at 130
# The canonical datasets the figures are written for, and their studies: a dataset of another name gets
# the figures of its study, in results/figures/NAME/.


def study_of() -> dict:
    """Canonical dataset name -> its study, as each study declares (Study.datasets)."""
    return {name: study.name for study in registry().values() for name in study.datasets}


REQUIRES = {}          # name -> dimensions a dataset needs for the figure to apply
PER = {}               # name -> dimensions it is drawn once per value of (figure(..., per=...))
FORMATS = ("png", "pdf", "svg")
STAMP_KEY = "drumflow-stamp"   # PNG text chunk: what the figure was drawn from (inputs and code)


WANTS = {}             # name -> predicate on a Spec: False where the figure would have nothing to draw


def figure(name, *inputs, along=(), per=(), requires=(), wants=None):
    """Register fn(datasets) -> matplotlib Figure (or None: nothing to draw) under `name`; `inputs` are
    canonical dataset names, the first the one the figure is drawn for. wants(spec): whether a dataset
    about to be made from `spec` gives the figure something to draw (make -n lists only those).
    along: swept model parameters drawn inside one figure (others get a figure each); per: other dimensions
    that get a figure per value when a dataset holds several (a figure of one Delta, drawn for each)."""
    def register(fn):
        FIGURES[name] = (inputs, along, fn)
        PER[name] = per
        REQUIRES[name] = requires
        if wants is not None:
            WANTS[name] = wants
        return fn
    return register


def parameter_sets(ds, along=(), per=()) -> list[dict]:
    """One {parameter: value} per combination of the swept model parameters (not those in `along`) and of
    the `per` dimensions that hold more than one value."""
    dims = [k for k in MODEL_KEYS if k in ds.dims and k not in along] + [d for d in per if ds.sizes.get(d, 1) > 1]
    return [dict(zip(dims, values)) for values in np.array(np.meshgrid(*(ds[d].values for d in dims),
                                                                       indexing="ij")).reshape(len(dims), -1).T] \
        if dims else [{}]


def select(ds, params: dict):
    """ds at one parameter set, or None when it holds another one (a scalar coordinate that differs)."""
    for k, value in params.items():
        if k in ds.dims:
            if not np.isclose(ds[k].values, value, rtol=0, atol=1e-12).any():
                return None
            # A model parameter becomes a scalar coordinate; a `per` dimension keeps its length-1 axis.
            ds = ds.sel({k: value} if k in MODEL_KEYS else {k: [value]}, method="nearest")
        elif k in ds.coords and not np.isclose(float(ds[k]), value, rtol=0, atol=1e-12):
            return None
    return ds


def _as(stem: Path, fmt: str) -> Path:
    """stem.png beside the others; stem.pdf and stem.svg in a folder of their format (pdf/, svg/), so that
    `figures --format pdf,svg` leaves the PNGs' folder as it was (not with_suffix: a stem like
    fig1-phi_s=0.85 has a dot of its own)."""
    if fmt == "png":
        return stem.parent / f"{stem.name}.png"
    return stem.parent / fmt / f"{stem.name}.{fmt}"


def stamp_of(path) -> str | None:
    """The drumflow stamp a figure file carries, by its format (png_stamp for a PNG; a PDF's Keywords, an
    SVG's description), or None."""
    path = Path(path)
    if path.suffix == ".png":
        return png_stamp(path)
    try:
        data = path.read_bytes()
    except OSError:
        return None
    m = re.search(re.escape(STAMP_KEY).encode() + rb":([0-9a-f]{16})", data)
    return m.group(1).decode() if m else None


def _file_name(name, params):
    return name + "".join(f"-{k}={v:.6g}" for k, v in params.items()) + ".png"


def code_hash() -> str:
    """Of the code that draws the figures: editing it makes every figure stale."""
    from . import analysis, drawings

    return hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in (sys.modules[__name__], drawings,
                                                                             analysis))).hexdigest()[:16]


def png_stamp(path) -> str | None:
    """The drumflow stamp of a complete PNG (None: none, not a PNG, or one that does not open: a chunk cut
    short or failing its CRC, or no IEND). Such a file is stale, whatever stamp it carries."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return None
    i, stamp = 8, None
    while i + 12 <= len(data):   # PNG chunks: length, type, data, CRC
        length, kind = int.from_bytes(data[i:i + 4], "big"), data[i + 4:i + 8]
        body = data[i + 8:i + 8 + length]
        if len(body) < length or i + 12 + length > len(data) or \
                zlib.crc32(kind + body) != int.from_bytes(data[i + 8 + length:i + 12 + length], "big"):
            return None
        if kind == b"tEXt":
            key, _, value = body.partition(b"\0")
            if key.decode("latin-1") == STAMP_KEY:
                stamp = value.decode("latin-1")
        if kind == b"IEND":
            return stamp
        i += 12 + length
    return None


def owned(path) -> bool:
    """A file drumflow may replace: absent, or a regular file (never a link) that carries drumflow's stamp,
    complete or cut short by a crash."""
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return True
    if path.is_symlink() or not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            return STAMP_KEY.encode() in f.read()
    except OSError:
        return False


def _save(fig, out: Path, fmt: str, dpi: int, stamp: str):
    """fig to `out`, written to a temporary beside it and renamed into place. Each format carries the stamp:
    a PNG text chunk, a PDF's Keywords, an SVG's Description; a PDF gets no CreationDate, so that the same
    figure is the same file."""
    metadata = {"png": {STAMP_KEY: stamp}, "pdf": {"Keywords": f"{STAMP_KEY}:{stamp}", "CreationDate": None},
                "svg": {"Description": f"{STAMP_KEY}:{stamp}", "Date": None}}[fmt]
    import matplotlib

    # Fonts embedded as TrueType (journals refuse PDFs with Type 3 fonts), and SVG text kept as text.
    # svg.hashsalt: the SVG's element ids from a fixed salt, not a random one, so that the same figure is the
    # same file.
    with matplotlib.rc_context({"pdf.fonttype": 42, "ps.fonttype": 42, "svg.fonttype": "none",
                                "svg.hashsalt": "drumflow"}):
        store.replace_atomically(out, lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi, metadata=metadata))


def _datasets(results):
    """name -> (path, study) of every readable drumflow dataset in results/."""
    out = {}
    for path in sorted(Path(results).glob("*.nc")):
        try:
            attrs = store.global_attrs(path)
        except Exception:   # corrupt or foreign: status and make deal with it
            continue
        if "study" in attrs and "spec_hash" in attrs:
            out[path.stem] = (path, attrs["study"])
    return out


def registered() -> dict:
    """FIGURES, with every drawing registered (drawings.py registers them as it is imported)."""
    from . import drawings  # noqa: F401  (imported for its registrations)

    return FIGURES


def targets(results, names=None, planned=None) -> list[tuple[str, str, Path]]:
    """(figure, dataset, output folder) for every figure a dataset in results/ gets: the canonical dataset of
    a figure gets it in results/figures/; any other dataset of the figure's study in results/figures/NAME/.
    names: figure names, or names of datasets (every figure of those).
    planned: {name: study} of datasets about to be made (a dry run), counted as if they were there."""
    results = Path(results)
    found = {**{n: (store.dataset_path(results, n), st) for n, st in (planned or {}).items()}, **_datasets(results)}
    out, canonical = [], study_of()
    # A name is a figure's (all its datasets) or, if no figure has it, a dataset's (all its figures).
    datasets_named = {n for n in (names or ()) if n not in registered()}
    for name, (inputs, _, _) in registered().items():
        if names and name not in names and not datasets_named:
            continue
        wanted = (lambda dname: True) if not names or name in names else (lambda dname: dname in datasets_named)
        if inputs[0] in found and wanted(inputs[0]):
            out.append((name, inputs[0], results / "figures"))
        for dname, (path, study) in found.items():
            if dname in canonical or study != canonical.get(inputs[0]) or not wanted(dname):
                continue
            if REQUIRES[name] and path.exists():
                with xr.open_dataset(path, engine="netcdf4") as ds:
                    if not all(d in ds.dims for d in REQUIRES[name]):
                        continue
            out.append((name, dname, results / "figures" / dname))
    return out


def inputs_of(results, name, dname) -> dict:
    """{input name: Dataset or None} a figure is drawn from for dataset `dname`: that dataset, and the
    canonical dataset of each other input, when there is one."""
    inputs = FIGURES[name][0]
    data = {inputs[0]: store.read(store.dataset_path(results, dname))}
    for secondary in inputs[1:]:
        path = store.dataset_path(results, secondary)
        data[secondary] = store.read(path) if path.exists() else None
    return data


def make(results: Path, names=None, only_stale=True, formats=("png",), dry_run=False, changing=(),
         removed=None) -> list[Path]:
    """Write the figures of every dataset in results/ (or the named figures). Returns the paths written.

    A figure with nothing to draw from a dataset (its function returns None) leaves no file behind: a
    PNG drumflow drew there before, from older data, is deleted and appended to `removed` (a list, if
    given). A file without drumflow's stamp is never touched.

    A figure is stale when its PNG is missing or its stamp differs: the stamp holds the spec hash of each
    input dataset (their content) and the hash of the figure code. dry_run: return what would be written,
    counting the datasets named in `changing` ({name: Spec}) as about to change.
    """
    results = Path(results)
    unknown = [n for n in (names or ()) if n not in registered() and n not in _datasets(results)]
    if unknown:
        raise UsageError(f"unknown figure or dataset {unknown[0]!r} (figures: {', '.join(FIGURES)}; or the name of "
                         f"a dataset in {results})")
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise UsageError(f"--format {bad[0]}: must be one of {', '.join(FORMATS)}")
    changing = dict(changing)   # dataset name -> the Spec it is about to be made from (a dry run)
    chosen = targets(results, names, {n: s.study for n, s in changing.items()} if dry_run else None)
    if names:
        for name in (n for n in names if n in FIGURES):
            if not any(t[0] == name for t in chosen):
                needed = store.dataset_path(results, FIGURES[name][0][0])
                if needed.exists():
                    store.read(needed)   # there, but unreadable: say why
                raise UsageError(f"figure {name} needs {needed}: run its spec first (drumflow make)")
    code, written, refused = code_hash(), [], []
    for name, dname, outdir in chosen:
        inputs, along, fn = FIGURES[name]
        if dry_run and dname in changing and name in WANTS and not WANTS[name](changing[dname]):
            continue   # the dataset about to be made gives this figure nothing to draw
        if dry_run and not store.dataset_path(results, dname).exists():   # about to be made
            written.append(outdir / f"{name}.png")
            continue
        data = inputs_of(results, name, dname)
        stamp = hashlib.sha256(json.dumps([code, name, *(ds.attrs.get("spec_hash") if ds is not None else None
                                                          for ds in data.values())]).encode()).hexdigest()[:16]
        sets = parameter_sets(data[inputs[0]], along, PER.get(name, ()))
        stems = [outdir / (name if len(sets) == 1 else _file_name(name, params)[:-4]) for params in sets]
        # Every format asked for, and every one drawn before (a PDF for a paper is kept fresh by make too).
        kinds = [f for f in FORMATS if f in formats or any(_as(stem, f).exists() for stem in stems)]
        if only_stale and not (set(inputs) & set(changing)) and dname not in changing and all(
                stamp_of(_as(stem, f)) == stamp for stem in stems for f in kinds):
            continue
        for params, stem in zip(sets, stems):
            view = {d: (select(ds, params) if ds is not None else None) for d, ds in data.items()}
            fig = fn(view)
            if dry_run:   # drawn and dropped: make -n lists exactly what make would write
                if fig is not None:
                    plt.close(fig)
                    written += [_as(stem, f) for f in kinds]
                continue
            if fig is None:
                for f in FORMATS:
                    old = _as(stem, f)
                    if not old.is_symlink() and old.is_file() and stamp_of(old) is not None:
                        old.unlink()
                        if removed is not None:
                            removed.append(old)
                continue
            for f in kinds:
                out = _as(stem, f)
                out.parent.mkdir(parents=True, exist_ok=True)
                store.remove_stale_temporaries(out.parent)
                if not owned(out):
                    refused.append(out)
                    continue
                _save(fig, out, f, DPI.get(name, 130), stamp)
                written.append(out)
            plt.close(fig)
    if refused:
        raise NotOurs(written, refused)
    return written


class NotOurs(UsageError):
    """Figure paths held by files drumflow did not write (or links): refused, after every other figure was
    written. `written` and `refused` list the paths."""

    def __init__(self, written, refused):
        self.written, self.refused = written, refused
        super().__init__(refusal(refused[0]) + (f" (and {len(refused) - 1} more such paths)" if len(refused) > 1
                                                else ""))


def refusal(path) -> str:
    """The one line that refuses a figure path somebody else's file (or a link) holds."""
    return f"{path}: exists and is not a figure drumflow wrote (or is a link); drumflow does not overwrite it: " \
           f"move it away to have it drawn"
