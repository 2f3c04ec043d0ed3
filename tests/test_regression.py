"""Exact regression of every study's numbers, keyed by its NUMERICS_VERSION.

Tiny specs of each study run through the CLI; every number they produce (wall-clock timings
excepted) is compared bit for bit (float.hex) with the values recorded for the study's current
NUMERICS_VERSION in tests/regression/values.json. A change of the numbers without a version bump
fails here, and says so. Record the values of a new version, or of a variable new to the datasets
(recorded values are never overwritten), with

    DRUMFLOW_RECORD_REGRESSION=1 python -m pytest tests/test_regression.py
"""
from __future__ import annotations

import hashlib
import json
import os
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipeline.cli import main
from pipeline.studies import driver

from .helpers import MODEL

VALUES = Path(__file__).parent / "regression" / "values.json"
RECORD = os.environ.get("DRUMFLOW_RECORD_REGRESSION") == "1" and os.environ.get("CI") != "true"
TIMINGS = ("wall_time", "wall_time_flow")   # machine-dependent, not numbers of the model
# Inputs a dataset echoes as coordinates (attributes before issue 8): the spec's values, not computed ones.
ECHOED = ("phi_s", "phi_d", "delta", "Omega0sq")
INLINE = 48                                  # longer arrays are stored as a digest of their hex values

CASES = {
    # stick-slip, a near-tangential stop, continuous flow, a start-up past pi/2; omega_T from the root
    "deterministic": ("deterministic", MODEL + """
        [sweep]
        omega = [0.05, 0.2, 0.3, 1.0]
        [integrator]
        dt = 0.01
        """),
    # stick-slip with bridge stops and Schmitt extremes, continuous flow, Delta = 0, a trajectory
    "noisy": ("noisy", MODEL + """
        [sweep]
        omega = [0.1, 0.6]
        Delta = [0.0, 0.05]
        seeds = 2
        base_seed = 5
        [integrator]
        dt = 2e-3
        t_end = 60
        transient = 10
        [output]
        trajectories = [{ omega = 0.1, Delta = 0.05, seed = 1 }]
        trajectory_dt = 0.1
        trajectory_t = 10
        """),
    "ramp": ("ramp", MODEL + """
        [sweep]
        Delta = [0.0, 0.05]
        seeds = 1
        base_seed = 9
        [ramp]
        omega = { start = 0.15, stop = 0.3, num = 4 }
        time_per_step = 15
        [integrator]
        dt = 2e-3
        """),
    # omega_T of each deterministic scheme at two steps
    "schemes": ("schemes", MODEL + """
        [sweep]
        omega = { start = 0.1, stop = 0.6, num = 6 }
        [integrator]
        schemes = ["rk4", "euler", "semi_implicit_euler"]
        dt = [0.01, 0.04]
        """),
    # a continuous deterministic up-ramp, two rates
    "continuous_ramp": ("continuous_ramp", MODEL + """
        [ramp]
        epsilon = [1e-3, 3e-4]
        """),
    # intermittent and continuous flow, the phase log in segments, two definitions of continuous flow
    "phase": ("phase", MODEL + """
        [sweep]
        omega = [0.25, 0.5]
        Delta = [0.1]
        seeds = 2
        base_seed = 4
        [integrator]
        dt = 2e-3
        t_end = 700
        transient = 100
        [phases]
        cf_duration = [10, 30]
        criterion = [5, 20]
        run_length = [200, 600]
        """),
    # one short ladder of each integrator, with and without the bridge
    "accuracy": ("accuracy", MODEL + """
        [rk4]
        omega = 0.15
        dt = [0.04, 0.02]
        reference_dt = 5e-3
        repeats = 1
        [siem]
        Delta = 0.05
        base_seed = 3
        fine_dt = 1e-3
        levels = [8, 4]
        flow_seeds = 2
        flow_t = 2.048
        stop_trials = 40
        stop_t = 1.28
        variance_seeds = 2
        variance_t = 40.96
        """),
}


def _hex(values) -> list[str]:
    return [float(x).hex() for x in np.asarray(values, dtype=float).ravel()]


def numbers(ds: xr.Dataset) -> dict:
    """Every number of a dataset by name: its values as float.hex (or their digest), coordinates included."""
    out = {}
    for name in sorted(ds.variables):
        var = ds[name]
        if name in TIMINGS or var.dtype.kind not in "fiub" or (name in ECHOED + ("time_per_step",)
                                                                 and name not in ds.dims):
            continue
        # One canonical order whatever the dimension order: sorted dimension names.
        values = _hex(var.transpose(*sorted(var.dims)).values)
        out[name] = values if len(values) <= INLINE else "sha256:" + hashlib.sha256(
            " ".join(values).encode()).hexdigest()
    return out


def _recorded() -> dict:
    return json.loads(VALUES.read_text()) if VALUES.exists() else {}


def _first_difference(expected: dict, got: dict) -> str:
    for name in sorted(set(expected) | set(got)):
        a, b = expected.get(name), got.get(name)
        if a == b:
            continue
        if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            i = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y)
            return f"{name}[{i}]: recorded {float.fromhex(a[i])!r}, now {float.fromhex(b[i])!r}"
        return f"{name}: recorded {a if a is None or isinstance(a, str) else f'{len(a)} values'}, now " \
               f"{b if b is None or isinstance(b, str) else f'{len(b)} values'}"
    return "no difference"


def run_case(case, folder, cache=False) -> dict:
    """The numbers of a case's dataset, run through the CLI in `folder` (its own results folder); without
    the cell store unless `cache`, so that the numbers are always computed by the code under test."""
    study, body = CASES[case]
    spec = folder / f"{case}.toml"
    spec.write_text(f'name = "{case}"\nstudy = "{study}"\n' + textwrap.dedent(body))
    out = folder / f"{case}.nc"
    args = ["--results", str(folder / "results"), "run", str(spec), "--out", str(out), "--workers", "2", "--force"]
    assert main(args + ([] if cache else ["--no-cache"])) == 0
    with xr.open_dataset(out) as ds:
        return numbers(ds.load())


@pytest.mark.parametrize("case", CASES)
def test_numbers_are_those_recorded_for_the_numerics_version(case, tmp_path):
    study = CASES[case][0]
    got = run_case(case, tmp_path)
    version = driver(study).NUMERICS_VERSION
    recorded = _recorded()
    if version not in recorded.get(case, {}):
        if RECORD:
            recorded.setdefault(case, {})[version] = got
            VALUES.parent.mkdir(exist_ok=True)
            VALUES.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
            return
        pytest.fail(f"no regression values recorded for {case} at NUMERICS_VERSION {version!r}: record them "
                    f"with DRUMFLOW_RECORD_REGRESSION=1 python -m pytest {Path(__file__).name}")
    expected = recorded[case][version]
    new = sorted(set(got) - set(expected))
    if new and RECORD:   # a variable added to the dataset: its values join the record; recorded ones never change
        expected.update({name: got[name] for name in new})
        VALUES.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    assert not new or RECORD, (f"variables {new} of the {study} study have no recorded values for {version!r}: "
                               f"record them with DRUMFLOW_RECORD_REGRESSION=1 (recorded values never change)")
    got = {name: value for name, value in got.items() if name in expected}
    assert got == expected, (
        f"the numbers of the {study} study changed, but its NUMERICS_VERSION is still {version!r} "
        f"({_first_difference(expected, got)}). If the change is meant, bump NUMERICS_VERSION in "
        f"pipeline/studies/{study}.py, say why in the commit, and record the new values; otherwise it is a bug.")


def test_the_regression_computes_even_with_a_store_that_serves_other_numbers(tmp_path, capsys):
    """The guard of every later change: a store beside the run, whose cells were computed by other code
    (here: every stored number scaled by 1.001, checksums made anew, as a store filled before a change of
    the drift without a version bump would be), must not reach the regression's numbers."""
    from pipeline import cells as cellstore

    case = "noisy"
    first = run_case(case, tmp_path, cache=True)
    db = cellstore.CellStore(tmp_path / "results")
    rows = db.db.execute("SELECT key, what, result FROM cells").fetchall()
    assert rows, "the first run stored its cells"
    with db.db:
        for key, what, blob in rows:
            result = cellstore.decode(blob)
            result = {k: (v * 1.001 if k == "phi_mean" else v) for k, v in result.items()}
            new = cellstore.encode(result)
            db.db.execute("UPDATE cells SET result = ?, checksum = ? WHERE key = ?",
                          (new, cellstore.checksum(key, what, new), key))
    db.close()
    capsys.readouterr()
    second = run_case(case, tmp_path)
    said = capsys.readouterr().out
    assert f"{len(rows)} total, 0 cached, {len(rows)} to compute" in said
    assert second == first
    assert run_case(case, tmp_path, cache=True) != first, "the doctored store does serve a run that asks for it"
