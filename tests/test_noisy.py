"""The noisy and ramp studies: limits, the OU prediction, coupled-path convergence, reproducibility."""
import math

import numpy as np
import pytest

from pipeline import store
from pipeline.cli import main

from .helpers import PAPER as P
from .helpers import MODEL, avalanche, linearised_variances, noisy_path, write_spec


NOISY = """\
name = "noisy_small"
study = "noisy"
""" + MODEL + """[sweep]
omega = {omega}
Delta = [0.0, 0.05]
seeds = {seeds}
base_seed = 42
[integrator]
dt = 2e-3
t_end = 150
transient = 50
"""


def test_delta_zero_draws_no_noise_and_recovers_the_deterministic_cycle():
    omega = 0.1
    det = avalanche(omega, dt=1e-3)
    T_det = det.T_av + (P.phi_s - det.phi_r) / omega
    errors = []
    for dt in (2e-3, 1e-3):
        pth, g, u = noisy_path(omega, 0.0, 0, dt)
        before = repr((g.bit_generator.state, u.bit_generator.state))
        pth.run(omega, 50.0, float(P.phi_CF(omega)))
        pth.reset_statistics()
        pth.run(omega, 450.0, float(P.phi_CF(omega)))
        assert repr((g.bit_generator.state, u.bit_generator.state)) == before  # nothing drawn
        s = pth.statistics()
        assert abs(s["n_avalanches"] - 400.0 / T_det) <= 1.0
        errors.append((abs(s["phi_max_mean"] - det.phi_max), abs(s["phi_min_mean"] - det.phi_min)))
    errors = np.array(errors)
    assert np.all(errors[1] < 2e-4)
    ratio = errors[0] / errors[1]
    assert np.all((ratio > 1.5) & (ratio < 2.7)), ratio  # first order in dt


def test_small_noise_continuous_flow_matches_the_ornstein_uhlenbeck_prediction():
    """The linearised flow about (omega, phi_CF) is an OU process; its variance from the Lyapunov equation."""
    omega, Delta, seeds = 0.8, 0.01, 8
    mean_ref, var_ref = float(P.phi_CF(omega)), linearised_variances(omega, Delta)[0]
    means, variances = [], []
    for seed in range(seeds):
        pth, _, _ = noisy_path(omega, Delta, seed, 2e-3)
        pth.run(omega, 300.0, mean_ref)
        pth.reset_statistics()
        pth.run(omega, 2300.0, mean_ref)
        s = pth.statistics()
        assert s["n_avalanches"] == 0
        means.append(s["phi_mean"])
        variances.append(s["phi_std"] ** 2)
    assert np.mean(variances) == pytest.approx(var_ref, rel=0.1)
    se = math.sqrt(var_ref) * math.sqrt(2 * 30 / 2000 / seeds)  # correlation time ~ 2/gamma ~ 30
    assert abs(np.mean(means) - mean_ref) < 4 * se + 1e-4


def test_cells_do_not_depend_on_the_grid_or_the_workers(project):
    a = write_spec(project / "experiments", NOISY.format(omega="[0.1, 0.3]", seeds=2), "a.toml")
    b = write_spec(project / "experiments", NOISY.format(omega="[0.3, 0.5]", seeds=3), "b.toml")
    ra, rb, rc = (project / "results" / f"{x}.nc" for x in "abc")
    assert main(["run", str(a), "--out", str(ra), "--workers", "1"]) == 0
    assert main(["run", str(b), "--out", str(rb), "--workers", "2"]) == 0
    assert main(["run", str(b), "--out", str(rc), "--workers", "1"]) == 0
    da, db, dc = store.read(ra), store.read(rb), store.read(rc)
    shared = dict(omega=0.3, seed=[0, 1])
    for name in ("phi_mean", "phi_std", "n_avalanches", "phi_max_mean", "longest_streak"):
        np.testing.assert_array_equal(da[name].sel(**shared).values, db[name].sel(**shared).values)
        np.testing.assert_array_equal(db[name].values, dc[name].values)
    assert da.seed.values.tolist() == [0, 1] and db.seed.values.tolist() == [0, 1, 2]
    assert set(da.phi_mean.dims) == {"omega", "Delta", "seed"}
    assert "traj_t" not in da  # no trajectory unless a spec asks
    for name, var in {**da.data_vars, **da.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
    # seeds are independent realisations
    assert da.phi_mean.sel(omega=0.3, Delta=0.05, seed=0) != da.phi_mean.sel(omega=0.3, Delta=0.05, seed=1)


def test_trajectories_are_stored_when_asked(project):
    text = NOISY.format(omega="[0.3]", seeds=1) + (
        "[output]\ntrajectories = [{ omega = 0.3, Delta = 0.05, seed = 0 }]\ntrajectory_dt = 0.1\n"
        "trajectory_t = 20\n")
    spec = write_spec(project / "experiments", text)
    main(["run", str(spec)])
    ds = store.read(project / "results" / "noisy_small.nc")
    assert ds.sizes["trajectory"] == 1
    t = ds.traj_t.isel(trajectory=0).dropna("sample").values
    v = ds.traj_v.isel(trajectory=0).dropna("sample").values
    # the window, and the first sample past it (a sample within round-off of the end is inside)
    assert t[0] >= 50.0 - 1e-9 and t[-2] <= 70.0 + 1e-9 * 150 and 70.0 <= t[-1]
    gaps = np.diff(t)
    assert np.all(gaps > 0)
    # samples every trajectory_dt while flowing; a longer gap only spans a rest phase (exact corners)
    assert np.all((gaps <= 0.1 + 2e-3) | (v[1:] == 0.0))


RAMP = """\
name = "ramp_small"
study = "ramp"
""" + MODEL + """[sweep]
Delta = [0.0]
seeds = 1
base_seed = 7
[ramp]
omega = { start = 0.1, stop = 0.4, num = 31 }
time_per_step = 30
[integrator]
dt = 2e-3
"""


def test_deterministic_ramp_is_bistable_below_omega_T(project):
    spec = write_spec(project / "experiments", RAMP)
    assert main(["run", str(spec)]) == 0
    ds = store.read(project / "results" / "ramp_small.nc")
    assert ds.n_avalanches.dims == ("direction", "omega", "Delta", "seed")
    n = ds.n_avalanches.isel(Delta=0, seed=0)
    up, down = n.sel(direction="up"), n.sel(direction="down")
    assert int(up.sel(omega=0.1)) > 0 and int(down.sel(omega=0.1)) == 0  # the two branches coexist
    assert int(up.where(ds.omega > 0.2271484).sum()) == 0  # no stick-slip above omega_T
    assert int(down.sum()) == 0  # continuous flow is stable all the way down without noise


@pytest.mark.parametrize("edit, key", [
    (("transient = 50", "transient = 150"), "integrator.transient"),
    (("seeds = {seeds}", "seeds = 0"), "sweep.seeds"),
    (("Delta = [0.0, 0.05]", "Delta = [-0.05]"), "sweep.Delta[0]"),
    (("base_seed = 42", ""), "sweep.base_seed"),
    (("dt = 2e-3", "dt = 5.0"), "integrator.dt"),
])
def test_bad_noisy_specs(project, capsys, edit, key):
    text = NOISY.replace(*edit).format(omega="[0.3]", seeds=1)
    spec = write_spec(project / "experiments", text)
    assert main(["run", str(spec)]) == 2
    err = capsys.readouterr().err
    assert key in err and str(spec) in err
    assert list((project / "results").iterdir()) == []


def test_trajectory_cell_must_be_in_the_sweep(project, capsys):
    text = NOISY.format(omega="[0.3]", seeds=1) + "[output]\ntrajectories = [{ omega = 0.35, Delta = 0.05, seed = 0 }]\n"
    spec = write_spec(project / "experiments", text)
    assert main(["run", str(spec)]) == 2
    assert "output.trajectories[0].omega" in capsys.readouterr().err


def test_a_cell_alone_equals_the_same_cell_in_a_batch_bit_for_bit():
    """Every number of a cell, phi_mean_cv and its error included, is the same computed alone as among other
    cells: numpy's sum over the windows was pairwise for a lone path and row by row for several, which
    changed the last bits of a lone cell's phi_mean_cv (found by the store's bit-flip test, issue 16)."""
    import math

    from pipeline.studies import parse
    from pipeline.studies import noisy

    spec = parse('name = "b"\nstudy = "noisy"\n' + MODEL + """
[sweep]
omega = [0.3, 0.6, 0.9]
Delta = [0.05]
seeds = 2
base_seed = 7
[integrator]
dt = 2e-3
t_end = 30
transient = 5
""")
    plan = noisy.plan(spec)
    together = plan.compute(plan.cells, *plan.const)
    for i, cell in enumerate(plan.cells):
        alone = plan.compute([cell], *plan.const)[0]
        for name, value in together[i].items():
            a = alone[name]
            assert a == value or (isinstance(a, float) and math.isnan(a) and math.isnan(value)), (i, name)
    assert any(math.isfinite(r["phi_mean_cv"]) for r in together)
