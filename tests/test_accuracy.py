"""The accuracy study: observed orders of every integrator, what the Brownian bridge buys, the dataset, the figure."""
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov

from pipeline import figures, store, theory
from pipeline.cli import main
from pipeline.observables import observed_order
from pipeline.schemes import RK4, SIEM, SIEM_NOBRIDGE

from .helpers import ACCURACY_SMALL as SMALL
from .helpers import PAPER, linearised, noisy_path, write_spec




@pytest.fixture(scope="module")
def accuracy(tmp_path_factory):
    root = tmp_path_factory.mktemp("accuracy")
    spec = write_spec(root, SMALL, "accuracy.toml")
    out = root / "results" / "accuracy.nc"
    out.parent.mkdir()
    assert main(["--results", str(root / "results"), "run", str(spec), "--out", str(out), "--workers", "2"]) == 0
    return store.read(out), root / "results"


@pytest.fixture(scope="module")
def ladder():
    """The small ladder's runs on the kernels directly (no CLI, no store, no timings): (dt, err, se) by scheme,
    as accuracy.ladder_errors gives them to the dataset."""
    from pipeline.studies import accuracy as A
    from pipeline.studies import parse

    spec = parse(SMALL, "accuracy.toml")
    plan = A.plan(spec)
    results = [A.ladder_cell(c, *plan.const) for c in plan.cells]
    dt, err, se = A.ladder_errors(plan, results)
    return {m: (dt[i], {k: v[i] for k, v in err.items()}, {k: v[i] for k, v in se.items()})
            for i, m in enumerate(A.METHODS)}


def direct_order(ladder, name, method):
    """The observed order as the study fits it: the errors above round-off (rk4) or twice their standard error."""
    from pipeline.studies.accuracy import ROUND_OFF

    dt, err, se = ladder[method]
    return observed_order(dt, err[name], 2.0 * se[name] if name in se else ROUND_OFF)


def order(ds, name, method):
    return ds[f"error_{name}"].attrs[f"observed_order_{method}"]


def row(ds, name, method):
    return ds[f"error_{name}"].sel(scheme=method).values


def test_dataset_is_labelled_by_scheme_and_level(accuracy):
    ds, _ = accuracy
    assert list(ds.scheme.values) == ["rk4", "siem", "siem_nobridge"]
    for name, var in ds.variables.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name
        if name.startswith(("error_", "wall_time", "dt")):
            assert var.dims == ("scheme", "level"), name
    # Only what a method computes is there: rk4 has no stop statistics, the bridge-free run no flow errors.
    assert np.all(np.isnan(row(ds, "stop_time", "rk4")))
    assert np.all(np.isnan(row(ds, "phi_strong", "siem_nobridge")))
    assert np.isfinite(row(ds, "T_av", "rk4")[:4]).all()
    # Finer steps cost more.
    for m in ("rk4", "siem"):
        w = ds.wall_time.sel(scheme=m).values
        w = w[np.isfinite(w)]
        assert w[-1] > 2 * w[0], (m, w)


# Every integrator's observed order on the small ladder: (scheme, observable, declared order, band about it).
# Weak orders of the stop statistics come from 8000 trials. On the lockstep kernel (accuracy-3) every order
# was inside its band for base_seed 3..7 (lowest: v_strong 0.95, stop_probability 0.74 at seed 6).
ORDERS = [
    (RK4, "T_av", RK4.order, (-0.5, 0.5)),
    (RK4, "phi_r", RK4.order, (-0.7, 0.7)),          # pre-asymptotic at dt = 0.04
    (SIEM, "phi_strong", SIEM.order, (-0.2, 0.35)),
    (SIEM, "v_strong", SIEM.order, (-0.2, 0.35)),
    (SIEM, "stop_time", SIEM.weak_order, (-0.2, 0.25)),
    (SIEM, "stop_probability", SIEM.weak_order, (-0.3, 0.4)),
    (SIEM, "stop_rate", SIEM.weak_order, (-0.3, 0.4)),
    (SIEM, "phi_mean", SIEM.weak_order, (-0.3, 0.4)),  # the stops shift it only a little
    (SIEM_NOBRIDGE, "stop_time", SIEM_NOBRIDGE.weak_order, (-0.1, 0.25)),
    (SIEM_NOBRIDGE, "stop_probability", SIEM_NOBRIDGE.weak_order, (-0.15, 0.3)),
    (SIEM_NOBRIDGE, "stop_rate", SIEM_NOBRIDGE.weak_order, (-0.15, 0.3)),
]


@pytest.mark.parametrize("scheme, name, declared, band", ORDERS, ids=[f"{s.name}-{n}" for s, n, *_ in ORDERS])
def test_observed_order_is_the_declared_one(ladder, scheme, name, declared, band):
    observed = direct_order(ladder, name, scheme.name)
    assert declared + band[0] < observed < declared + band[1], (scheme.name, name, observed)


def test_the_dataset_carries_the_orders_of_the_ladder_run_directly(accuracy, ladder):
    """End to end (CLI, executor, assembly): the same errors and fitted orders as the kernels give directly."""
    ds, _ = accuracy
    for scheme, name, *_ in ORDERS:
        assert order(ds, name, scheme.name) == direct_order(ladder, name, scheme.name), (scheme.name, name)
        assert np.array_equal(row(ds, name, scheme.name), ladder[scheme.name][1][name], equal_nan=True)


def test_errors_fall_with_the_step_and_the_bridge_pays_more_the_finer_the_step(ladder):
    """Issue 3: the Brownian-bridge crossing test is what makes stop statistics first order in dt."""
    assert np.all(np.diff(ladder["rk4"][1]["T_av"][:4]) < 0)
    with_bridge, without = ladder["siem"][1]["stop_time"][:4], ladder["siem_nobridge"][1]["stop_time"][:4]
    ratio = without / with_bridge
    assert ratio[-1] > 2.5 and ratio[-1] > ratio[0], ratio


def test_variance_agrees_with_the_ornstein_uhlenbeck_prediction(ladder):
    err, se = ladder["siem"][1]["phi_var"][:4], ladder["siem"][2]["phi_var"][:4]
    assert np.all(err < 4 * se + 0.02), (err, se)


def test_accuracy_figure_is_drawn_from_the_dataset(accuracy, tmp_path):
    ds, results = accuracy
    written = figures.make(results, ["accuracy"], only_stale=False)
    assert [p.name for p in written] == ["accuracy.png"] and written[0].stat().st_size > 10_000


def test_semi_implicit_em_variance_bias_is_second_order_as_the_discrete_lyapunov_equation_says():
    """At a coarse step the kernel's Var(phi) follows the linearised scheme's discrete Lyapunov solution.

    Linearised about (omega, phi_CF): u = v - omega, y = phi - phi_CF,
    u' = (1 - gamma dt) u + k dt y + Delta sqrt(dt) xi,  y' = y - dt u'.
    Its stationary Var(y) exceeds the OU value Delta^2 / (2 gamma k) by O(dt^2), not O(dt).
    """
    p, omega, Delta, dt = PAPER, 0.8, 0.005, 0.5
    c = float(p.phi_CF(omega))
    gamma, k = linearised(omega)
    A = np.array([[1 - gamma * dt, k * dt], [-(1 - gamma * dt) * dt, 1 - k * dt * dt]])
    B = np.array([[1.0], [-dt]]) * Delta * math.sqrt(dt)
    var_discrete = solve_discrete_lyapunov(A, B @ B.T)[1, 1]
    var_ou = theory.ou_variances(p, omega, Delta)[0]
    assert 0.05 < var_discrete / var_ou - 1 < 0.2      # a bias the statistics below can resolve
    variances = []
    for seed in range(8):
        path, _, _ = noisy_path(omega, Delta, seed, dt, base_seed=17)
        path.set_flowing(omega, c)
        path.run(omega, 200.0, c)
        path.reset_statistics()
        path.run(omega, 50_200.0, c)
        variances.append(path.statistics()["phi_std"] ** 2)
    measured = np.mean(variances)
    se = np.std(variances, ddof=1) / math.sqrt(len(variances))
    assert abs(measured - var_discrete) < 4 * se, (measured, var_discrete, var_ou, se)
    assert abs(measured - var_ou) > 4 * se


@pytest.mark.parametrize("edit, key, words", [
    (("levels = [64, 32, 16, 8]", "levels = [64, 1]"), "siem.levels", "level 1 is the reference"),
    (("levels = [64, 32, 16, 8]", "levels = [64, 2.5]"), "siem.levels[1]", "integer"),
    (("levels = [64, 32, 16, 8]", "levels = [100000, 8]"), "siem.levels", "cannot be stable"),
    (("stop_t = 1.28", "stop_t = 1.3"), "siem.stop_t", "whole number"),
    (("reference_dt = 5e-4", "reference_dt = 0.01"), "rk4.reference_dt", "below every rk4.dt"),
    (("[siem]", "[siem]\nstop_omega = 0.2"), "siem.stop_omega", "stay at rest"),
    (("delta = 0.1\n[rk4]", "[sweep]\ndelta = [0.1, 0.2]\n[rk4]"), "sweep.delta", "one parameter set"),
])
def test_bad_accuracy_specs(project, capsys, edit, key, words):
    text = SMALL.replace(*edit)
    assert text != SMALL
    spec = write_spec(project / "experiments", text)
    assert main(["run", str(spec)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and words in err and str(spec) in err, err
    assert list((project / "results").iterdir()) == []


def test_rk4_ladder_beyond_the_stability_limit_is_refused(project, capsys):
    spec = write_spec(project / "experiments", SMALL.replace("dt = [0.04, 0.02, 0.01, 0.005]", "dt = [4.0, 0.01]"))
    assert main(["run", str(spec)]) == 2
    err = capsys.readouterr().err
    assert "rk4.dt" in err and "dt=4 " in err and "cannot be stable" in err
    assert list((project / "results").iterdir()) == []


@pytest.mark.parametrize("edit, key, words", [
    (("omega = 0.15", "omega = 0.5"), "rk4.omega", "must give an avalanche"),
    (("[siem]", "[siem]\nflow_omega = 0.1"), "siem.flow_omega", "must be in continuous flow"),
])
def test_physics_that_needs_the_kernel_is_refused_before_any_cell_runs(project, capsys, edit, key, words):
    spec = write_spec(project / "experiments", SMALL.replace(*edit))
    assert main(["run", str(spec)]) == 2
    out = capsys.readouterr()
    assert len(out.err.strip().splitlines()) == 1 and key in out.err and words in out.err, out.err
    assert "ladder runs" not in out.err and list((project / "results").iterdir()) == []
