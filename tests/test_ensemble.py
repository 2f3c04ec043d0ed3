"""The lockstep ensemble kernel (issue 11): its random numbers, its sin and cos, and its physics.

Its references are independent of it: numpy's own generators for every word, uniform and normal
a lane draws; long-double sin and cos for the polynomial; the scalar kernel (reference.evolve, libm
sin and cos, numpy Generators) on the very same streams for every path; and, at Delta = 0, the
numbers the previous kernel produced, frozen in tests/regression/values.json.
"""
from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest
import xarray as xr
from numba import njit

from pipeline import rng, trig
from pipeline.cli import main
from pipeline.model import PHI_BOUND, Params
from pipeline.status import Status
from pipeline.studies._paths import stream_seeds

from .helpers import BAND, PAPER, TAU_CF, noisy_lanes, noisy_path
from .helpers import CASES, VALUES, numbers


# ---------------------------------------------------------------------------------------------
# Random numbers: numpy's SFC64 and ziggurat, bit for bit.

@njit
def _draw(words, n, kind):
    out = np.empty(n)
    raw = np.empty(n, np.uint64)
    for j in range(n):
        if kind == 0:
            raw[j] = rng.draw(words, 0, 0)
        elif kind == 1:
            out[j] = rng.uniform(words, 0, 0)
        else:
            out[j] = rng.normal(words, 0, 0)
    return out, raw


def _words(seed_sequence):
    words = np.zeros((rng.WORDS, 1), np.uint64)
    words[:, 0] = rng.sfc64_state(seed_sequence)
    return words


def test_the_lanes_streams_seeded_together_are_numpys_seed_sequences_word_for_word():
    """Paths seeds all its lanes at once (seeding.py, numpy's SeedSequence and SFC64 seeding written out over
    the cells); each lane's words must be those of numpy's own objects for that cell's key: zeros (a key
    word of 0), subnormals, seeds and base seeds beyond 32 bits, one base seed or several in one call."""
    from pipeline.studies._paths import stream_words

    rng_keys = np.random.default_rng(7)
    keys = [(1, (0.1, 0.05, 0)), (20261213, (0.8, 0.0, 7)), (3, (1e-3, 0.05, 123)), (0, (0.0, 0.0, 0)),
            (2**40 + 5, (5e-324, 1e308, 2**33)), (2**64 + 1, (0.060000000000000005, 0.05, 1))]
    keys += [(20261212, (float(w), float(D), int(s))) for w, D, s in
             zip(rng_keys.random(300), rng_keys.choice([0.0, 0.01, 0.05], 300), rng_keys.integers(0, 2**40, 300))]
    words = stream_words(keys)
    for (base, values), got in zip(keys, words):
        gauss, unif = stream_seeds(base, *values)
        np.testing.assert_array_equal(got[0], rng.sfc64_state(gauss))
        np.testing.assert_array_equal(got[1], rng.sfc64_state(unif))


@pytest.mark.parametrize("key", [(1, (0.1, 0.05, 0)), (20261213, (0.8, 0.0, 7)), (3, (1e-3, 0.05, 123))])
def test_lane_streams_are_numpys_sfc64_bit_for_bit(key):
    """Raw words, uniforms and normals (the ziggurat's slow path and tail included) of a lane's stream
    are those numpy's Generator(SFC64(seed_sequence)) gives for the same SeedSequence."""
    gauss, _ = stream_seeds(key[0], *key[1])
    n = 200_000
    raw = _draw(_words(gauss), 1000, 0)[1]
    np.testing.assert_array_equal(raw, np.random.SFC64(gauss).random_raw(1000))
    uniforms = _draw(_words(gauss), n, 1)[0]
    np.testing.assert_array_equal(uniforms, np.random.Generator(np.random.SFC64(gauss)).random(n))
    normals = _draw(_words(gauss), n, 2)[0]
    expected = np.random.Generator(np.random.SFC64(gauss)).standard_normal(n)
    np.testing.assert_array_equal(normals, expected)
    assert np.sum(np.abs(expected) > rng.NOR_R) > 10   # the tail was exercised, not only the fast path


def test_the_fast_path_compares_exactly():
    """The lanes compare the 52-bit magnitude with KI as doubles: exact only if every KI is below 2**53
    and KI_F holds it unrounded."""
    assert np.all(rng.KI < 2**52) and np.array_equal(rng.KI_F.astype(np.uint64), rng.KI)


# ---------------------------------------------------------------------------------------------
# sin and cos: a polynomial within 1.5 ulp on the model's domain.

@njit
def _sincos(x):
    s, c = np.empty_like(x), np.empty_like(x)
    for i in range(x.size):
        s[i], c[i] = trig.sincos(x[i])
    return s, c


def _ulp_error(approx, exact_ld):
    exact = exact_ld.astype(np.float64)
    # the spacing of the exact value; at an exact zero, of the smallest normal
    ulp = np.spacing(np.maximum(np.abs(exact), np.finfo(np.float64).tiny))
    return np.abs((approx.astype(np.longdouble) - exact_ld) / ulp.astype(np.longdouble)).astype(float)


def test_sincos_is_within_one_and_a_half_ulp_on_the_domain():
    assert np.finfo(np.longdouble).nmant >= 63, "needs an 80-bit long double reference"
    rs = np.random.default_rng(11)
    x = [rs.uniform(-PHI_BOUND, PHI_BOUND, 200_000), rs.uniform(-trig.DOMAIN, trig.DOMAIN, 50_000)]
    for centre in (0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4, math.pi):   # zeros and octant edges
        for sign in (1.0, -1.0):
            c = sign * centre
            x.append(c + rs.uniform(-1e-6, 1e-6, 5000))
            x.append(c + np.arange(-200, 201) * np.spacing(max(abs(c), 1e-300)))
    x.append(np.array([-PHI_BOUND, PHI_BOUND, np.nextafter(PHI_BOUND, 0), 1e-300, -1e-300, 0.0]))
    x = np.concatenate(x)
    x = x[np.abs(x) <= trig.DOMAIN]
    s, c = _sincos(x)
    xl = x.astype(np.longdouble)
    err_s, err_c = _ulp_error(s, np.sin(xl)), _ulp_error(c, np.cos(xl))
    assert err_s.max() <= 1.5 and err_c.max() <= 1.5, (err_s.max(), x[err_s.argmax()], err_c.max(), x[err_c.argmax()])


# ---------------------------------------------------------------------------------------------
# The physics: each lane is the scalar kernel's path on the same streams.

STATS = ("phi_mean", "phi_std", "v_mean", "stuck_fraction", "n_avalanches", "phi_max_mean", "phi_min_mean",
         "n_phi_max", "longest_streak", "longest_flow")

# (omega, Delta, dt, m_sub, explicit): stick-slip with bridge stops, continuous flow, a noise-released drum
# near the transition, Delta = 0, a coarse step of a shared Brownian path; explicit Euler-Maruyama at the
# readings study's coarse step, intermittent and in continuous flow.
REGIMES = [(0.1, 0.05, 1e-3, 1, False), (0.8, 0.05, 1e-3, 1, False), (0.25, 0.1, 2e-3, 1, False),
           (0.1, 0.0, 1e-3, 1, False), (0.6, 0.05, 4e-3, 4, False), (0.3, 0.05, 0.036, 1, True),
           (0.9, 0.05, 0.036, 1, True)]


def _close(a, b, tol=1e-12):
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol * max(1.0, abs(b))


@pytest.mark.parametrize("omega, Delta, dt, m_sub, explicit", REGIMES)
def test_each_lane_is_the_scalar_kernels_path_on_the_same_streams(omega, Delta, dt, m_sub, explicit):
    """Two segments (a ramp step: omega then 1.5 omega, Schmitt level moved), a trajectory, three seeds:
    every statistic, the stops, the end state and every trajectory sample agree with reference.evolve to
    1e-12 (the only difference is sin and cos: the polynomial against libm)."""
    seeds = [0, 1, 2]
    lanes = noisy_lanes(omega, Delta, seeds, dt, m_sub=m_sub, explicit=explicit)
    traj = lanes.record([1], 400, 0.25)
    segments = [(omega, 60.0), (1.5 * omega, 120.0)]
    for w, t_stop in segments:
        assert np.all(lanes.run(w, t_stop, float(PAPER.phi_CF(w))) == Status.OK)
    for k, seed in enumerate(seeds):
        ref, _, _ = noisy_path(omega, Delta, seed, dt, m_sub=m_sub, explicit=explicit)
        ref_traj = ref.record(400, 0.25) if k == 1 else None
        for w, t_stop in segments:
            assert ref.run(w, t_stop, float(PAPER.phi_CF(w))) == Status.OK
        got, expected = lanes.statistics()[k], ref.statistics()
        for name in STATS:
            assert _close(got[name], expected[name]), (name, got[name], expected[name])
        assert lanes.stops[k] == ref.stops and _close(lanes.t[k], ref.t)
        assert _close(lanes.accs['noise'][k], float(ref.acc['noise'][0]))   # the noise sum, Delta W
        assert _close(lanes.v[k], ref.v) and _close(lanes.phi[k], ref.phi)
        if k == 1:
            np.testing.assert_allclose(traj[0], ref_traj, rtol=1e-12, atol=1e-13)
            assert np.isfinite(traj[0, :, 0]).sum() > 400 // 2
    if Delta > 0 and omega < 0.2:
        assert np.all(lanes.stops > 10)   # stick-slip: the stop and rest machinery was exercised
    if explicit and omega < 0.35:
        assert np.all(lanes.stops > 5)    # intermittent: the explicit step's stops were exercised too


@pytest.mark.parametrize("Delta", [0.05, 0.0])
def test_on_a_ramp_each_lane_is_the_scalar_kernels_path(Delta):
    """omega(t) changing every step (the hysteresis study's ramps): up from 0.08 at 2e-3 per unit time,
    through stick-slip (rest phases on a turning-faster drum) into continuous flow, then down again, each
    lane against reference.evolve on the same streams to 1e-12, and the down ramp ending where it must."""
    eps, seeds = 2e-3, [0, 1, 2]
    # (omega at t = 0, omega_rate, t_stop): up from 0.08 to 0.38 over [0, 150], then down to 0.08 by 300
    segments = [(0.08, eps, 75.0), (0.08, eps, 150.0), (0.08 + 2 * eps * 150.0, -eps, 300.0)]
    lanes = noisy_lanes(0.08, Delta, seeds, 1e-3)
    for w, r, t_stop in segments:
        assert np.all(lanes.run(w, t_stop, float(PAPER.phi_CF(w + r * t_stop)), r) == Status.OK)
    for k, seed in enumerate(seeds):
        ref, _, _ = noisy_path(0.08, Delta, seed, 1e-3)
        for w, r, t_stop in segments:
            assert ref.run(w, t_stop, float(PAPER.phi_CF(w + r * t_stop)), r) == Status.OK
        got, expected = lanes.statistics()[k], ref.statistics()
        for name in STATS:
            assert _close(got[name], expected[name]), (name, got[name], expected[name])
        assert lanes.stops[k] == ref.stops and _close(lanes.t[k], ref.t) and _close(lanes.phi[k], ref.phi)
    assert np.all(lanes.stops > 5) and np.all(lanes.accs["rest"] > 10.0)   # rest phases on a ramp were taken
    assert np.all(np.abs(lanes.t - 300.0) <= 0.5e-3)   # within half a step of the end, as every segment


def test_a_cell_is_the_same_alone_as_among_other_cells_in_any_order():
    """A lane's numbers depend on nothing but its own cell: alone, or in lanes with cells of other omega,
    Delta and model parameters, at any position, its statistics are bit-identical. (Chunking, worker
    counts and added seeds go through the same lanes: tests/test_noisy.py checks them on datasets.)"""
    other = Params(0.9, 0.75, 0.2)
    keys = [(1, (0.1, 0.05, s)) for s in range(3)] + [(1, (0.7, 0.02, s)) for s in range(3)]
    params = [PAPER] * 3 + [other] * 3
    Delta = [0.05] * 3 + [0.02] * 3

    def run(order):
        from pipeline.studies._paths import Paths
        paths = Paths([params[i] for i in order], [Delta[i] for i in order], 1e-3, BAND, TAU_CF,
                      [keys[i] for i in order])
        paths.run(0.1, 80.0, float(PAPER.phi_CF(0.1)))
        return {i: paths.accs[j].tobytes() + paths.states[j].tobytes() for j, i in enumerate(order)}

    together = run(range(6))
    shuffled = run([4, 0, 5, 2, 3, 1])
    for i in range(6):
        assert together[i] == shuffled[i] == run([i])[i], i
    # 37 lanes: a full block of ROUND_LANES and a second of 5, padded to 8 (each cell in both blocks)
    from pipeline import ensemble
    from pipeline.studies._paths import Paths
    order = [j % 6 for j in range(37)]
    assert len(order) > ensemble.ROUND_LANES and (len(order) % ensemble.ROUND_LANES) % ensemble.LANE_BLOCK
    paths = Paths([params[i] for i in order], [Delta[i] for i in order], 1e-3, BAND, TAU_CF, [keys[i] for i in order])
    paths.run(0.1, 80.0, float(PAPER.phi_CF(0.1)))
    for j, i in enumerate(order):
        assert paths.accs[j].tobytes() + paths.states[j].tobytes() == together[i], (j, i)


def test_lanes_that_fail_are_masked_and_the_others_carry_on():
    """In one call: a lane whose noise kicks it out of the domain (DOMAIN_EXIT), one whose step is beyond
    the explicit limit once it flows fast (UNSTABLE) and ordinary lanes; each failed lane stops at its
    failure and the ordinary ones end exactly as they do alone."""
    from pipeline.studies._paths import Paths

    stiff = Params(0.87, 0.77, 50.0)   # delta 500x: dt * relaxation rate > 2 once v > 0.2 at dt = 0.1
    keys = [(3, (0.3, 3.0, 0)), (1, (0.3, 0.05, 0)), (5, (0.3, 0.5, 0)), (1, (0.3, 0.05, 1))]
    paths = Paths([PAPER, PAPER, stiff, PAPER], [3.0, 0.05, 0.5, 0.05], 0.1, BAND, TAU_CF, keys)
    status = paths.run(0.3, 150.0, float(PAPER.phi_CF(0.3)))
    assert status.tolist() == [Status.DOMAIN_EXIT, Status.OK, Status.UNSTABLE, Status.OK]
    assert abs(paths.phi[0]) < PHI_BOUND and paths.t[0] < 150.0 and paths.t[2] < 150.0
    assert abs(paths.t[1] - 150.0) <= 0.05 and abs(paths.t[3] - 150.0) <= 0.05   # within half a step
    for j in (1, 3):
        alone = Paths(PAPER, 0.05, 0.1, BAND, TAU_CF, [keys[j]])
        alone.run(0.3, 150.0, float(PAPER.phi_CF(0.3)))
        assert alone.accs[0].tobytes() == paths.accs[j].tobytes()
    again = paths.run(0.3, 300.0, float(PAPER.phi_CF(0.3)))   # a failed lane is never advanced again
    assert again.tolist() == status.tolist() and paths.t[0] < 150.0


# ---------------------------------------------------------------------------------------------
# Delta = 0: the previous kernel's numbers, frozen.

@pytest.mark.parametrize("case, previous", [("noisy", "noisy-siem-bridge-4"), ("ramp", "ramp-siem-bridge-2")])
def test_at_delta_zero_the_previous_kernels_numbers_to_1e_12(case, previous, tmp_path):
    """The regression case run now against the values the scalar kernel recorded before issue 11:
    at Delta = 0 (no random numbers) every statistic agrees to 1e-12 (the polynomial sin and cos are
    the only change); at Delta > 0 the streams differ (SFC64, not Philox), so those are not compared."""
    study, body = CASES[case]
    spec = tmp_path / f"{case}.toml"
    spec.write_text(f'name = "{case}"\nstudy = "{study}"\n' + textwrap.dedent(body))
    out = tmp_path / f"{case}.nc"
    assert main(["run", str(spec), "--out", str(out), "--workers", "1", "--no-cache"]) == 0
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    frozen = json.loads(VALUES.read_text())[case][previous]
    now = numbers(ds)
    compared = 0
    for name in sorted(set(STATS) & set(ds.data_vars)):
        var = ds[name]
        at_zero = (var.transpose(*sorted(var.dims)).Delta == 0.0).values
        at_zero = np.broadcast_to(at_zero.reshape(at_zero.shape + (1,) * (var.ndim - 1)),
                                  var.transpose(*sorted(var.dims)).shape).ravel()
        old = np.array([float.fromhex(h) for h in frozen[name]])[at_zero]
        new = np.array([float.fromhex(h) for h in now[name]])[at_zero]
        # phi_std = sqrt(<phi^2> - <phi>^2) loses two digits to cancellation (<phi>^2 / Var(phi) ~ 100),
        # and the noisy study now sums its measured run in CV_WINDOWS calls (noisy-lanes-6): their partial
        # sums round differently from one call's, by about 1e-14 relative.
        rtol = 1e-10 if name == "phi_std" else 1e-12
        np.testing.assert_allclose(new, old, rtol=rtol, atol=1e-14, err_msg=name)
        compared += at_zero.sum()
    assert compared >= 4 * 4
