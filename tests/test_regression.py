"""Exact regression of every study's numbers, keyed by its NUMERICS_VERSION.

Tiny specs of each study run through the CLI; every number they produce (wall-clock timings
excepted) is compared bit for bit (float.hex) with the values recorded for the study's current
NUMERICS_VERSION in tests/regression/values.json. A change of the numbers without a version bump
fails here, and says so. Record the values of a new version, or of a variable new to the datasets
(recorded values are never overwritten), with

    DRUMFLOW_RECORD_REGRESSION=1 python -m pytest tests/test_regression.py
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline.studies import driver

from .helpers import CASES, VALUES, run_case

RECORD = os.environ.get("DRUMFLOW_RECORD_REGRESSION") == "1" and os.environ.get("CI") != "true"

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


@pytest.mark.parametrize("case", CASES)
def test_numbers_are_those_recorded_for_the_numerics_version(case, tmp_path):
    study = CASES[case][0]
    got = run_case(case, tmp_path)
    version = driver(study).numerics_version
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
    rows = list(db.items())
    assert rows, "the first run stored its cells"
    db.put([(key, study, numerics, what, {k: (v * 1.001 if k == "phi_mean" else v) for k, v in result.items()})
            for key, study, numerics, what, result in rows])
    got = db.get([key for key, *_ in rows])
    assert all(got[key]["phi_mean"] == result["phi_mean"] * 1.001 for key, *_, result in rows)
    db.close()
    capsys.readouterr()
    second = run_case(case, tmp_path)
    said = capsys.readouterr().out
    assert f"{len(rows)} total, 0 cached, {len(rows)} to compute" in said
    assert second == first
    assert run_case(case, tmp_path, cache=True) != first, "the doctored store does serve a run that asks for it"
