"""docs/extending.md is a working study: its module and spec, copied out of the page into a folder outside the
package, run through `drumflow run` without editing any file of drumflow (issue 17)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from pipeline import store

PAGE = Path(__file__).parents[1] / "docs" / "extending.md"


def blocks(language):
    return re.findall(rf"```{language}\n(.*?)```", PAGE.read_text(), re.S)


def drumflow(folder, *args):
    env = {**os.environ, "DRUMFLOW_STUDIES": "rest", "PYTHONPATH": str(folder)}
    return subprocess.run([sys.executable, "-m", "pipeline", "--results", str(folder / "results"), *args],
                          cwd=folder, capture_output=True, text=True, timeout=600, env=env)


def test_the_page_builds_a_study_that_runs(tmp_path):
    (module,), (spec,) = blocks("python"), blocks("toml")
    (tmp_path / "rest.py").write_text(module)
    (tmp_path / "rest.toml").write_text(spec)
    r = drumflow(tmp_path, "run", "rest.toml", "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "cells: 6 total, 0 cached, 6 to compute" in r.stdout
    ds = store.read(tmp_path / "results" / "rest.nc")
    assert ds.rest_fraction.dims == ("omega", "Delta", "seed") and ds.attrs["study"] == "rest"
    assert ds.rest_fraction.attrs["units"] == "1" and ds.n_avalanches.encoding["dtype"] == "int32"
    slow, fast = ds.rest_fraction.sel(omega=0.05).values, ds.rest_fraction.sel(omega=0.8).values
    assert np.all(slow > 0.5) and np.all(fast < 0.2), (slow, fast)   # stick-slip rests; continuous flow hardly
    again = drumflow(tmp_path, "run", "rest.toml", "--force")
    assert again.returncode == 0 and "6 cached, 0 to compute" in again.stdout
    assert store.read(tmp_path / "results" / "rest.nc").rest_fraction.equals(ds.rest_fraction)
    bad = drumflow(tmp_path, "run", "rest.toml", "--set", "rest.dt=5")
    assert bad.returncode == 2 and "rest.dt" in bad.stderr and "Traceback" not in bad.stderr
    typo = drumflow(tmp_path, "run", "rest.toml", "--set", "rest.t_ned=3")
    assert typo.returncode == 2 and "rest.t_ned: unknown key" in typo.stderr
