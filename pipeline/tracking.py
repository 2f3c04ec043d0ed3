"""Experiment tracking from plain files: the run history, a dataset's provenance, why it is stale, and how
two datasets differ.

The history is `results/runs.jsonl`, one JSON line per run that computes or assembles a dataset
(interrupted ones too). Everything else is read from the datasets' own attributes: they carry
their spec as text, as effective TOML and in canonical form.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import sys
from pathlib import Path

import numpy as np
import xarray as xr

HISTORY = "runs.jsonl"
RECORD_KEYS = ("time", "name", "spec_path", "spec_hash", "git_commit", "numerics_version", "cells_total",
               "cells_cached", "cells_computed", "cells_failed", "wall_time_s", "workers", "scheduler",
               "exit_status", "overrides", "caller", "out_path", "study", "steps", "machine", "headline", "group")


def record_run(results, **fields) -> dict:
    """Append one run to RESULTS/runs.jsonl (creating it) and return the record."""
    record = {"time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              **{k: fields.get(k) for k in RECORD_KEYS if k != "time"}}
    path = Path(results) / HISTORY
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:   # one write of one line: appends from two processes do not interleave
        f.write(json.dumps(record, sort_keys=True) + "\n")
    return record


# The type each field of a record must have (None allowed except for the first three): a line of another
# shape (somebody's JSON, a record cut or edited by hand) is skipped, never half-read.
_FIELD_TYPES = {"time": str, "name": str, "exit_status": int, "spec_path": str, "spec_hash": str, "git_commit": str,
                "numerics_version": str, "cells_total": int, "cells_cached": int, "cells_computed": int,
                "cells_failed": int, "wall_time_s": (int, float), "workers": int, "scheduler": str, "overrides": list,
                "caller": str, "out_path": str, "study": str, "steps": (int, float), "machine": str, "headline": dict, "group": str}
_REQUIRED = ("time", "name", "exit_status")


def _run_record(line: bytes) -> dict | None:
    """One history line as a run record with every field of RECORD_KEYS, or None when it is not one."""
    try:
        run = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):   # a line cut by a crash, or somebody's bytes
        return None
    if not isinstance(run, dict):
        return None
    for key, kind in _FIELD_TYPES.items():
        value = run.get(key)
        if value is None and key not in _REQUIRED:
            continue
        if isinstance(value, bool) or not isinstance(value, kind):
            return None
    if not all(isinstance(o, str) for o in run.get("overrides") or []):
        return None
    return {k: run.get(k) for k in RECORD_KEYS}


def history(results, name=None, warn=True) -> list[dict]:
    """The run records of RESULTS/runs.jsonl (of dataset `name`), oldest first. Lines that are not run
    records are skipped, and counted in one warning line on stderr (warn)."""
    path = Path(results) / HISTORY
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as e:
        if warn:
            print(f"drumflow: warning: {path}: the run history cannot be read ({e.strerror})", file=sys.stderr)
        return []
    runs, skipped = [], 0
    for line in data.splitlines():
        if not line.strip():
            continue
        run = _run_record(line)
        if run is None:
            skipped += 1
        elif name is None or run["name"] == name:
            runs.append(run)
    if skipped and warn:
        print(f"drumflow: warning: {path}: {skipped} lines skipped (not UTF-8, not JSON, or not a drumflow run "
              f"record)", file=sys.stderr)
    return runs


def log_table(runs) -> str:
    """The history as a table, oldest first, one line per run."""
    head = f"{'time (UTC)':<25} {'name':<18} {'exit':>4} {'cells':>7} {'cached':>7} {'computed':>8} {'failed':>6} " \
           f"{'wall s':>8} {'workers':>7}  {'commit':<12} {'by':<4} {'output':<24} overrides | headline numbers"
    lines = [head]
    for r in runs:
        lines.append(f"{r['time']:<25} {str(r['name']):<18} {r['exit_status']:>4} {r['cells_total'] or 0:>7} "
                     f"{r['cells_cached'] or 0:>7} {r['cells_computed'] or 0:>8} {r['cells_failed'] or 0:>6} "
                     f"{r['wall_time_s'] or 0:>8.1f} {r['workers'] or 0:>7}  {str(r['git_commit'])[:12]:<12} "
                     f"{r['caller'] or '-':<4} {r['out_path'] or '-':<24} {'; '.join(r['overrides'] or [])}"
                     + (" | " + ", ".join(f"{k} {v:.6g}" if isinstance(v, (int, float)) else f"{k} -"
                                          for k, v in r["headline"].items()) if r["headline"] else ""))
    return "\n".join(lines)


def seconds_per_cell(results, name) -> float | None:
    """From the history: wall seconds per computed cell of the finished runs of `name` (None: no estimate)."""
    runs = [r for r in history(results, name) if r["exit_status"] in (0, 3) and (r["cells_computed"] or 0) > 0
            and r["wall_time_s"] is not None]
    if not runs:
        return None
    return sum(r["wall_time_s"] for r in runs) / sum(r["cells_computed"] for r in runs)


CALIBRATION_RUNS = 5   # the latest finished runs of a study that calibrate its estimates


def ns_per_step(results, name, study, machine) -> tuple[float, int] | None:
    """From the history: (wall nanoseconds x workers per estimated step, runs it comes from) of the latest
    finished runs of dataset `name` (its study's) on `machine` (its CPU and numba target), their median;
    None: no such run. The study's own count of steps is what it is divided by, so a study that counts
    them low is calibrated with the rest (planning, assembly and all). Only the dataset's own runs: one
    study's specs differ in what a step costs (16 ramp paths of 15-unit steps, or 8 of 1-unit steps)."""
    runs = [r for r in history(results, name) if r["study"] == study and r["machine"] == machine
            and r["exit_status"] in (0, 3) and (r["steps"] or 0) > 0 and r["wall_time_s"] and r["workers"]]
    rates = sorted(1e9 * r["wall_time_s"] * r["workers"] / r["steps"] for r in runs[-CALIBRATION_RUNS:])
    if not rates:
        return None
    mid = len(rates) // 2
    return (rates[mid] if len(rates) % 2 else (rates[mid - 1] + rates[mid]) / 2), len(rates)


def flatten(tree, prefix="") -> dict:
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _short(v) -> str:
    text = json.dumps(v)
    return text if len(text) <= 60 else text[:57] + "..."


def spec_changes(old: dict, new: dict) -> list[str]:
    """`KEY: OLD -> NEW` for every canonical key that differs (missing: -)."""
    a, b = flatten(old), flatten(new)
    return [f"{k}: {_short(a[k]) if k in a else '-'} -> {_short(b[k]) if k in b else '-'}"
            for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def why_stale(ds_attrs: dict, spec, numerics_version: str, format_version: str) -> list[str]:
    """Why a stored dataset is not the one its spec gives now, one reason per line."""
    lines = []
    if ds_attrs.get("numerics_version") != numerics_version:
        lines.append(f"numerics version: {ds_attrs.get('numerics_version')} -> {numerics_version}")
    stored = ds_attrs.get("spec_canonical")
    if stored is None:
        lines.append(f"dataset format: older than this drumflow's (format {format_version})")
    else:
        lines += spec_changes(json.loads(stored), spec.canonical())
    if not lines:
        lines.append(f"dataset format: -> {format_version}")
    return lines


def show(ds: xr.Dataset, path) -> str:
    """A dataset's provenance, effective spec, dimensions and variables with units."""
    a = ds.attrs
    lines = [f"{path}", f"  study {a.get('study')} '{a.get('spec_name')}' from {a.get('spec_path')}",
             f"  created {a.get('created')} by drumflow {a.get('drumflow_version')} at commit {a.get('git_commit')}, "
             f"in {a.get('wall_time_s')} s",
             f"  numerics {a.get('numerics_version')}, spec hash {a.get('spec_hash')}"
             + (f", overrides: {a['spec_overrides']}" if a.get("spec_overrides") else ""),
             "  dimensions: " + ", ".join(f"{d}={n}" for d, n in ds.sizes.items()), "  variables:"]
    for name, var in ds.data_vars.items():
        lines.append(f"    {name:<18} ({', '.join(var.dims)}) [{var.attrs.get('units', '?')}] "
                     f"{var.attrs.get('long_name', '')}")
    lines.append("  effective spec:")
    lines += ["    " + line for line in (a.get("spec_effective") or a.get("spec_text", "")).splitlines()]
    return "\n".join(lines)


def diff(a: xr.Dataset, b: xr.Dataset) -> list[str]:
    """Spec keys that differ, then per shared variable the largest absolute difference on the shared
    coordinates and, along a seed dimension, the largest difference of seed means in standard errors."""
    lines = []
    if "spec_canonical" in a.attrs and "spec_canonical" in b.attrs:
        changes = spec_changes(json.loads(a.attrs["spec_canonical"]), json.loads(b.attrs["spec_canonical"]))
        lines += ["spec:"] + [f"  {c}" for c in changes or ["(the same)"]]
    shared = [n for n in a.data_vars if n in b.data_vars and a[n].dtype.kind in "fiu" and b[n].dtype.kind in "fiu"]
    lines.append("variables (largest |A - B| on the shared coordinates):")
    for name in shared:
        x, y = xr.align(a[name], b[name], join="inner")
        if x.size == 0:
            lines.append(f"  {name:<18} no shared coordinates")
            continue
        d = abs(x.astype(float) - y.astype(float))
        both = np.isfinite(x) & np.isfinite(y)
        text = f"  {name:<18} {float(d.where(both).max()) if bool(both.any()) else math.nan:.3g}"
        if "seed" in x.dims and "seed" in y.dims and x.sizes["seed"] > 1:
            se = np.sqrt(x.var("seed", ddof=1) / x.notnull().sum("seed") + y.var("seed", ddof=1) / y.notnull().sum("seed"))
            z = abs(x.mean("seed") - y.mean("seed")) / se.where(se > 0)
            text += f"   seed means: {float(z.max()):.2f} s.e. at most" if bool(np.isfinite(z).any()) else ""
        mismatch = int((np.isnan(x.astype(float)) != np.isnan(y.astype(float))).sum())
        lines.append(text + (f"   ({mismatch} values NaN in one only)" if mismatch else ""))
    return lines
