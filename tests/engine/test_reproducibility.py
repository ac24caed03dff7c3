"""Reproducibility by seed, independence across seeds and particles, and independence from how the caller observes.

References: exact equality for "same seed, same result"; for independence, the sampling distribution of a
correlation coefficient between independent samples (standard deviation 1/sqrt(N), tolerance 4/sqrt(N)); for the
Gaussian draws, the moments of the standard normal (tolerance 4 standard errors).
"""

import math

import numpy as np
import pytest

from engine import Params, Simulation

pytestmark = pytest.mark.usefixtures("single_numba_thread")

M = 0.0254


def decaying_params(**changes):
    """The full model (decaying turbulence, crossing, Schiller-Naumann) without collisions. The decay constants are
    given explicitly, so that these tests do not depend on the calibration file."""
    base = dict(collisions=False, decay_lateral=600.0, decay_streamwise=600.0, decay_origin=0.0,
                decay_exponent=1.2, stations=(25.0, 30.0), lag_window=0.02)
    base.update(changes)
    return Params(**base)


def puff(n, seed=0):
    """A small random puff around y/M = 20 moving with the mean flow (numpy rng, not the engine's)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 2e-3, (n, 3)) + [0, 20 * M, 0]
    v = np.zeros((n, 3)) + [0, 6.55 - 0.2, 0]
    d = np.where(np.arange(n) % 2 == 0, 46.5e-6, 87e-6)
    rho = np.where(np.arange(n) % 2 == 0, 8900.0, 1000.0)
    return x, v, d, rho


def run(seed, n=600, t_end=0.15, steps=None, params=None):
    sim = Simulation.from_arrays(params or decaying_params(), *puff(n), seed=seed)
    for t in (steps if steps is not None else [t_end]):
        sim.advance(t)
    return sim


def assert_same_statistics(a, b, rtol=0.0):
    for field in a._fields:
        x, y = getattr(a, field), getattr(b, field)
        if rtol == 0.0:
            np.testing.assert_array_equal(x, y, err_msg=field)
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-300, equal_nan=True, err_msg=field)


def test_same_seed_same_run():
    """Two runs with the same seed: identical snapshots and statistics, bit for bit (compares against itself,
    which is the property: a run is a pure function of its inputs and seed)."""
    a, b = run(seed=7), run(seed=7)
    sa, sb = a.snapshot(), b.snapshot()
    for field in sa._fields:
        np.testing.assert_array_equal(getattr(sa, field), getattr(sb, field), err_msg=field)
    assert_same_statistics(a.statistics(), b.statistics())
    assert np.isfinite(a.statistics().station_time).all()   # both stations reached: R11 compared too


def test_different_seeds_differ_and_are_independent():
    """Different seeds give different runs whose fluid velocities seen are uncorrelated.

    Compares the correlation coefficient of the lateral fluid velocity seen by the same particle in two runs
    (seeds 0/1, 1/2 and 0/2**40) against its null distribution: |r| < 4/sqrt(N). Checked at t = 0 (first eddy)
    and after 0.15 s (many eddies later).
    """
    n = 4000
    runs = {seed: Simulation.from_arrays(decaying_params(), *puff(n), seed=seed) for seed in (0, 1, 2, 2 ** 40)}
    for when in ("start", "later"):
        if when == "later":
            for sim in runs.values():
                sim.advance(0.15)
        uf = {s: sim.snapshot().fluid_velocity_seen for s, sim in runs.items()}
        for s1, s2 in [(0, 1), (1, 2), (0, 2 ** 40)]:
            assert not np.array_equal(uf[s1], uf[s2])
            for c in (0, 1, 2):
                r = np.corrcoef(uf[s1][:, c], uf[s2][:, c])[0, 1]
                assert abs(r) < 4 / math.sqrt(n), (when, s1, s2, c, r)
    assert not np.array_equal(runs[0].snapshot().position, runs[1].snapshot().position)


def test_particles_and_components_are_independent():
    """Within one run: neighbouring particles' streams, and the three components of one eddy, are uncorrelated
    (|r| < 4/sqrt(N)), and successive eddies of one particle are uncorrelated (no memory between eddies)."""
    n = 20000
    params = Params(collisions=False, turbulence_model="homogeneous", homogeneous_variance_lateral=1.0,
                    homogeneous_variance_streamwise=1.0, homogeneous_eddy_lifetime=0.01, eddy_crossing=False,
                    mean_flow=0.0, gravity=0.0, drag="stokes", stations=(), lag_window=0.0, sample_interval=0.01)
    sim = Simulation.from_arrays(params, np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, 50e-6),
                                 np.full(n, 1000.0), seed=3)
    first = sim.snapshot().fluid_velocity_seen.copy()
    second = sim.advance(0.015).snapshot().fluid_velocity_seen.copy()   # the second eddy (0.01 < t < 0.02)
    bound = 4 / math.sqrt(n)
    pairs = [(first[:-1, 0], first[1:, 0]), (first[:, 0], first[:, 1]), (first[:, 0], first[:, 2]),
             (first[:, 1], first[:, 2]), (first[:, 0], second[:, 0]), (first[:, 1], second[:, 1])]
    for x, y in pairs:
        assert abs(np.corrcoef(x, y)[0, 1]) < bound


def test_fluid_velocities_are_standard_gaussian():
    """The draws are Gaussian with the requested variance: mean, variance, kurtosis and the 1-sigma fraction of
    N = 60,000 draws against N(0, 1), each within 4 standard errors (sqrt(1/N), sqrt(2/N), sqrt(96/N) and
    sqrt(p(1-p)/N))."""
    n = 20000
    params = Params(collisions=False, turbulence_model="homogeneous", homogeneous_variance_lateral=0.25,
                    homogeneous_variance_streamwise=4.0, homogeneous_eddy_lifetime=0.01, eddy_crossing=False,
                    mean_flow=1.0, gravity=0.0, drag="stokes", stations=(), lag_window=0.0, sample_interval=0.01)
    uf = Simulation.from_arrays(params, np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, 50e-6),
                                np.full(n, 1000.0), seed=9).snapshot().fluid_velocity_seen
    z = np.concatenate([uf[:, 0] / 0.5, (uf[:, 1] - 1.0) / 2.0, uf[:, 2] / 0.5])
    N = z.size
    assert abs(z.mean()) < 4 * math.sqrt(1 / N)
    assert abs(z.var() - 1) < 4 * math.sqrt(2 / N)
    assert abs(np.mean(z ** 4) - 3) < 4 * math.sqrt(96 / N)
    p = math.erf(1 / math.sqrt(2))
    assert abs(np.mean(np.abs(z) < 1) - p) < 4 * math.sqrt(p * (1 - p) / N)


@pytest.mark.parametrize("sample_interval", [1e-3, 2.5e-4])
def test_result_does_not_depend_on_how_often_advance_is_called(sample_interval):
    """advance(t_end) once against many small, irregular advances (between sample times, exactly on them, tiny
    steps, repeated times, steps spanning many eddies): the same statistics and final state, to 1e-12.

    Compares two observation patterns of the same run; the engine promises results that depend only on the sample
    grid, so any difference beyond round-off would be a bug (e.g. an eddy change skipped or duplicated).
    """
    t_end = 0.12
    rng = np.random.default_rng(42)
    steps = np.sort(np.concatenate([rng.uniform(0, t_end, 150), np.arange(1, 40) * sample_interval * 3,
                                    [1e-9, 1e-9, 0.05, 0.05 + 1e-15]]))
    steps = np.append(steps[steps < t_end], t_end)
    params = decaying_params(sample_interval=sample_interval)
    one = run(seed=5, t_end=t_end, params=params)
    many = run(seed=5, steps=steps, params=params)
    assert_same_statistics(one.statistics(), many.statistics(), rtol=1e-12)
    s1, s2 = one.snapshot(), many.snapshot()
    np.testing.assert_allclose(s2.position, s1.position, rtol=1e-12)
    np.testing.assert_allclose(s2.velocity, s1.velocity, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(s2.fluid_velocity_seen, s1.fluid_velocity_seen)
    # and the run did something: many eddies per particle, both stations reached
    assert np.isfinite(one.statistics().station_time).all()
    assert one.statistics().lateral_dispersion[-1].min() > 0


def test_result_does_not_depend_on_the_number_of_threads():
    """The same run on one thread and on every available thread: identical statistics and snapshots, bit for bit
    (the particles are summed in a fixed number of chunks, whatever the thread count). This also keeps the
    parallel path tested while the rest of these modules run on one thread (see tests/conftest.py)."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    assert most >= 2, "tests/conftest.py asks numba for at least two threads"
    params = decaying_params(sample_interval=5e-3)
    results = []
    for threads in (1, most):
        numba.set_num_threads(threads)
        try:
            sim = run(seed=4, n=1000, t_end=0.12, params=params)
        finally:
            numba.set_num_threads(1)
        results.append((sim.statistics(), sim.snapshot()))
    assert_same_statistics(results[0][0], results[1][0])
    for field in results[0][1]._fields:
        np.testing.assert_array_equal(getattr(results[0][1], field), getattr(results[1][1], field), err_msg=field)


@pytest.mark.parametrize("t_end, dt", [(0.3, 0.1), (0.6, 0.05)])
def test_advance_takes_the_sample_at_its_end_time(t_end, dt):
    """advance(t) to a time on the sample grid includes the sample at t (compares with the grid k*dt itself)."""
    params = Params(collisions=False, turbulence=False, stations=(), lag_window=0.0, sample_interval=dt)
    sim = Simulation.from_arrays(params, [[0, 0.5, 0]], [[0, 0, 0]], [50e-6], [1000.0]).advance(t_end)
    assert len(sim.statistics().time) == round(t_end / dt) + 1


def test_collisions_do_not_depend_on_the_number_of_threads():
    """A dense colliding puff (15,625 particles of 87 um on a lattice with 10 % gaps, homogeneous turbulence, Stokes
    drag, periodic box) on one thread and on every available thread: the same collision log and statistics bit for
    bit. Dense enough that the blocks take the parallel paths (about 27,000 candidate pairs a block, far above
    PARALLEL_PAIRS, and a pair sweep above PARALLEL_CHECKS; more particles than PARALLEL_SAMPLE for the block's
    first pass and the samples): the sweep and the first pass run in fixed chunks and the contact searches in a
    parallel loop, all with results in a fixed order, so the event sequence must not change with the threads."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    assert most >= 2, "tests/conftest.py asks numba for at least two threads"
    d = 87e-6
    spacing = 1.1 * d
    g = np.stack(np.meshgrid(np.arange(25), np.arange(25), np.arange(25), indexing="ij"), -1).reshape(-1, 3)
    x = g * spacing + [0.0, 0.5, 0.0]
    v = np.random.default_rng(9).normal(0, 0.05, x.shape) + [0.0, 6.55, 0.0]
    params = Params(collisions=True, record_collisions=True, drag="stokes", turbulence_model="homogeneous",
                    homogeneous_variance_lateral=0.01, homogeneous_variance_streamwise=0.01,
                    homogeneous_eddy_lifetime=1e-3, lateral_period=25 * spacing, vertical_period=25 * spacing,
                    stations=(), lag_window=0.0)
    logs, stats = [], []
    for threads in (1, most):
        numba.set_num_threads(threads)
        try:
            sim = Simulation.from_arrays(params, x, v, np.full(len(x), d), np.full(len(x), 1000.0), seed=2)
            sim.advance(0.0015)
        finally:
            numba.set_num_threads(1)
        logs.append(sim.collision_log())
        stats.append(sim.statistics())
    assert len(logs[0]) > 10000
    np.testing.assert_array_equal(logs[0], logs[1])
    assert_same_statistics(stats[0], stats[1])
