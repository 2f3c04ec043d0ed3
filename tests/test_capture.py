"""The capture study (issue 21, item 4): an avalanche from rest carried into continuous flow by the noise,
below omega_T, by AMS on the action along the optimal path or on the basin's depth; checked against brute
force on the same kernel, and refused where nothing is rare."""
from __future__ import annotations

import functools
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


def test_the_optimal_path_starts_at_release_keeps_zero_energy_and_ends_in_the_basin_with_S_cap():
    omega = 0.15
    path = theory.capture_instanton(PAPER, omega)
    v, phi, pv, pphi, S = path.T
    assert (v[0], phi[0], S[0]) == (0.0, PAPER.phi_s, 0.0)
    assert S[-1] == theory.capture_action(PAPER, omega)          # the same shot, the same bits
    f = PAPER.drift(v, phi)
    H = pv * (f + pv / 2) + pphi * (omega - v)                   # zero along a free-time optimal path
    assert np.max(np.abs(H)) < 1e-9 * np.max(np.abs(pv * f))
    phi_CF = float(PAPER.phi_CF(omega))
    edge = theory.basin_radii(PAPER, omega)
    depth = [SP.basin_depth(a, b, omega, phi_CF, edge) for a, b in zip(v, phi)]
    assert depth[-1] > -2e-3 and max(depth[:-1]) < 2e-3       # it enters the basin only at its end
    assert v.min() >= 0.0 and np.all(np.diff(S) >= 0.0)


def test_the_instanton_score_is_the_action_along_the_path_and_tops_out_in_the_basin():
    omega = 0.15
    path = theory.capture_instanton(PAPER, omega)
    phi_CF = float(PAPER.phi_CF(omega))
    edge = theory.basin_radii(PAPER, omega)
    table, grid, hi = SP.instanton_table(path, omega, phi_CF, edge, 0.5)
    S_cap = path[-1, 4]
    on_path = np.array([SP.tabulated(a, b, table, grid) for a, b in path[::10, :2]])
    assert np.max(np.abs(on_path - path[::10, 4])) < 0.02 * S_cap   # bilinear between nodes of a linear field
    assert SP.tabulated(omega, phi_CF, table, grid) > hi > S_cap   # the focus, depth 1: past B (depth 1/2)
    # the score rises with v across the path, as the committor does: a replica nearer the wall is likelier to stop
    j = int(np.argmin(path[len(path) // 3:, 0])) + len(path) // 3
    a, b = path[j, 0], path[j, 1]
    assert SP.tabulated(a + 2e-3, b, table, grid) > SP.tabulated(a + 1e-3, b, table, grid) > SP.tabulated(a, b, table, grid)


@functools.cache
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


@pytest.mark.parametrize("score", ["instanton", "depth"])
@pytest.mark.parametrize("Delta", [0.006, 0.004])
def test_the_capture_probability_is_the_brute_force_fraction(Delta, score):
    """At omega 0.2, where 4-10 % of the avalanches are captured: the AMS estimate on either score equals the
    brute-force fraction of 20000 avalanches still flowing at 50 time units within 2.5 combined standard errors
    (the escape back out within 50 is negligible here: S_esc / Delta^2 >= 44)."""
    from pipeline.studies import capture

    cell = PathCell((PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq), 0.2, Delta, 0, 5)
    out = capture.capture_cell(cell, capture.Capture(replicas=100, killed=10, runs=8, score=score))
    ams, ams_se = out["capture_probability"], out["capture_probability_se"]
    assert ams_se == pytest.approx(np.std(out["capture_probability_run"], ddof=1) / math.sqrt(8), rel=1e-12)
    n = 20000
    q = _brute_force_capture(0.2, Delta, n, 21)
    combined = math.hypot(ams_se, math.sqrt(q * (1 - q) / n))
    assert 0.02 < q < 0.2
    assert abs(ams - q) < 2.5 * combined, (ams, ams_se, q)


def test_the_two_scores_agree_where_both_resolve_and_the_instanton_holds_on_where_the_depth_spreads():
    """omega 0.15: at S_cap / Delta^2 = 6.9 (Delta 0.005) the two scores' estimates agree within 2.5 combined
    standard errors; at 27 (Delta 0.0025) the depth's runs spread over decades (their median far under their
    mean), the instanton's do not."""
    from pipeline.studies import capture

    cell = PathCell((PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq), 0.15, 0.005, 0, 3)
    a, b = (capture.capture_cell(cell, capture.Capture(runs=8, score=s)) for s in ("instanton", "depth"))
    gap = a["capture_probability"] - b["capture_probability"]
    assert abs(gap) < 2.5 * math.hypot(a["capture_probability_se"], b["capture_probability_se"]), (a, b)
    cell = PathCell((PAPER.phi_s, PAPER.phi_d, PAPER.delta, PAPER.Omega0sq), 0.15, 0.0025, 0, 3)
    runs = capture.capture_cell(cell, capture.Capture(runs=8))["capture_probability_run"]
    assert np.median(runs) / np.mean(runs) > 0.5, runs


@pytest.mark.parametrize("line, key, message", [
    ("omega = [0.25]", "sweep.omega", "the noiseless avalanche is captured"),
    ("replicas = 1", "capture.replicas", "must be >= 2"),
    ("killed = 200", "capture.killed", "must be < replicas"),
    ("depth = 1.5", "capture.depth", "in (0, 1)"),
    ('score = "energy"', "capture.score", "must be one of instanton, depth, got 'energy'"),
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
