"""The benchmark's comparisons are fair: the floor does the kernel's arithmetic, the alternatives its physics."""
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from pipeline import bench
from pipeline.studies import load
from pipeline.studies._paths import streams

from .helpers import PAPER as P
from .helpers import noisy_path


def test_floor_loop_is_the_kernels_flowing_step_and_nothing_less():
    """On the same stream, in continuous flow (no stop), the floor ends where the kernel ends."""
    omega, Delta, dt, n = 0.8, 0.05, 1e-3, 20_000
    c = float(P.phi_CF(omega))
    path, _, _ = noisy_path(omega, Delta, 0, dt, base_seed=5)
    path.set_flowing(omega, c)
    path.run(omega, n * dt, c)
    assert path.stops == 0
    gauss2, _ = streams(5, omega, Delta, 0)
    floor = bench.floor_loop(gauss2, n, omega, c, P.tan_phi_d, P.dOm, omega, Delta * math.sqrt(dt), dt)
    assert floor == path.v + path.phi


def test_scipy_alternative_finds_the_kernels_avalanche_durations():
    omegas = np.array([0.05, 0.15, 0.5])   # the last one flows continuously: no T_av
    T_scipy = bench.scipy_sweep(omegas, 1e-10)
    T_kernel = bench.kernel_sweep(omegas, 5e-3)
    assert np.allclose(T_scipy[:2], T_kernel[:2], rtol=0, atol=1e-8)
    assert np.isnan(T_scipy[2]) and np.isnan(T_kernel[2])


def test_step_bias_couples_the_steps_in_continuous_flow():
    """The bias estimate shares one Brownian path between the steps: in continuous flow its own error
    is far below the seed-to-seed error (uncoupled streams would make them comparable), and the
    semi-implicit scheme's bias of <phi> at dt = 2e-3 is first order: about twice that at 1e-3."""
    spec = load(Path(__file__).parents[1] / "experiments" / "fig3.toml")
    spec = replace(spec, sweep=replace(spec.sweep, seeds=4),
                   integrator=replace(spec.integrator, t_end=120.0, transient=20.0))
    rows = {(name, dt): (bias, bias_se, se) for w, name, dt, bias, bias_se, se in bench.step_bias(spec, omegas=(0.8,))}
    for (name, dt), (bias, bias_se, se) in rows.items():
        assert bias_se < 0.05 * se, (name, dt, bias_se, se)
    b1, b2 = rows[("phi_mean", 1e-3)][0], rows[("phi_mean", 2e-3)][0]
    assert 1.5 < b2 / b1 < 2.7, (b1, b2)


def test_the_stores_benchmark_fills_it_with_results_shaped_like_real_cells():
    """bench's assembly timing stores synthetic noisy results; a key the study adds later (phi_mean_cv
    once broke `drumflow bench` this way) must be in them, or assembling them fails."""
    from pipeline.studies import noisy

    spec = load(Path(__file__).parents[1] / "experiments" / "fig3.toml")
    integ = replace(spec.integrator, t_end=2.0, transient=1.0)
    cell = ((P.phi_s, P.phi_d, P.delta, P.Omega0sq), 0.5, 0.05, 0, 1, None)
    real = noisy.noisy_cells([noisy.NoisyCell(*cell)], integ, spec.observables)[0]
    assert set(bench._synthetic_noisy_result(np.random.default_rng(0))) == set(real)
