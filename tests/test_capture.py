"""The capture study (issue 21, item 4): an avalanche from rest carried into continuous flow by the noise,
below omega_T, by AMS on the basin's depth; checked against brute force on the same kernel, and refused
where nothing is rare."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import splitting as SP
from pipeline import theory
from pipeline.cli import main
from pipeline.studies._lanes import PathCell
from pipeline.studies._paths import lane_words

from .helpers import PAPER, write_spec

MODEL = """
[model]
phi_s = 0.87
phi_d = 0.77
delta = 0.1
"""


def test_the_depth_is_zero_on_the_edge_one_at_the_focus_and_negative_at_release():
    omega = 0.2
    edge = theory.basin_radii(PAPER, omega)
    phi_CF = float(PAPER.phi_CF(omega))
    v, phi, _ = theory.basin_edge(PAPER, omega)
    on_edge = [SP.basin_depth(a, b, omega, phi_CF, edge) for a, b in zip(v[::97], phi[::97])]
    assert np.max(np.abs(on_edge)) < 2e-3                      # the table's linear interpolation
    assert SP.basin_depth(omega, phi_CF + 1e-9, omega, phi_CF, edge) == pytest.approx(1.0)
    assert SP.basin_depth(0.0, PAPER.phi_s, omega, phi_CF, edge) < 0 < SP.basin_depth(0.0, PAPER.phi_s, 0.23,
                                                                                      float(PAPER.phi_CF(0.23)),
                                                                                      theory.basin_radii(PAPER, 0.23))


def _brute_force_capture(omega, Delta, n, seed):
    """The fraction of n avalanches from rest still flowing after 50 time units, on splitting's own step (the
    escape study's time-survived problem run once, without splitting)."""
    from pipeline.studies import escape

    cell = PathCell((PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq), omega, Delta, 0, seed)
    pb = escape.setup(cell, escape.Escape(cf_duration=50.0)).capture
    R = SP.Replicas(n, pb.n_levels)
    R.phi[:] = PAPER.phi_s
    base, values = cell.streams
    R.words[:] = lane_words([(base, (*values, 9, int(i))) for i in range(n)])
    R.run(np.arange(n), pb, SP.advance)
    return float(np.mean(R.outcome == SP.Outcome.IN_B))


@pytest.mark.parametrize("Delta", [0.006, 0.004])
def test_the_capture_probability_is_the_brute_force_fraction(Delta):
    """At omega 0.2, where 4-10 % of the avalanches are captured: the AMS estimate on the basin's depth equals the
    brute-force fraction of 20000 avalanches still flowing at 50 time units within 2.5 combined standard errors
    (the escape back out within 50 is negligible here: S_esc / Delta^2 >= 44)."""
    from pipeline.studies import capture

    cell = PathCell((PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq), 0.2, Delta, 0, 5)
    out = capture.capture_cell(cell, capture.Capture(replicas=100, killed=10, runs=8))
    ams, ams_se = out["capture_probability"], out["capture_probability_se"]
    assert ams_se == pytest.approx(np.std(out["capture_probability_run"], ddof=1) / math.sqrt(8), rel=1e-12)
    n = 20000
    q = _brute_force_capture(0.2, Delta, n, 21)
    combined = math.hypot(ams_se, math.sqrt(q * (1 - q) / n))
    assert 0.02 < q < 0.2
    assert abs(ams - q) < 2.5 * combined, (ams, ams_se, q)


@pytest.mark.parametrize("line, key, message", [
    ("omega = [0.25]", "sweep.omega", "the noiseless avalanche is captured"),
    ("replicas = 1", "capture.replicas", "must be >= 2"),
    ("killed = 200", "capture.killed", "must be < replicas"),
    ("depth = 1.5", "capture.depth", "in (0, 1)"),
    ("Delta = [0.0]", "sweep.Delta", "must be > 0"),
])
def test_a_bad_capture_spec_is_refused_in_one_line(line, key, message, tmp_path, capsys):
    text = 'name = "bad"\nstudy = "capture"\n' + MODEL + """
[sweep]
omega = [0.2]
Delta = [0.004]
seeds = 1
base_seed = 1
[capture]
replicas = 20
killed = 4
"""
    field = line.split(" = ")[0]
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(field + " "))
    section = "[sweep]" if key.startswith("sweep") else "[capture]"
    text = text.replace(section, section + "\n" + line)
    spec = write_spec(tmp_path, text, "bad.toml")
    assert main(["--results", str(tmp_path / "results"), "run", str(spec)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0] and message in err[0] and "bad.toml" in err[0], err
