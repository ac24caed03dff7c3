"""The closed-form R11 of the eddy process (puffviz/theory.py) against things that are not that formula.

- adaptive quadrature (scipy) of the phase average, written here from the conditional correlation;
- a plain-numpy Monte-Carlo simulation of the stochastic process itself (random phases, many realisations),
  written here without any of the formula's algebra: it steps the exact exponential response eddy by eddy;
- the limits tau -> 0 (a triangle) and tau >> T (an exponential);
- the engine, in stationary homogeneous turbulence with a fixed eddy lifetime and Stokes drag: at a known phase
  (all eddies are synchronised there), and pooled over stations whose phases cover the eddy;
- the local constants at a station, from the decay law written out here and the conftest's terminal speed.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from puffviz.analysis.theory import r11_at_phase, r11_at_station, r11_model, station_model, stationary_variance

pytestmark = pytest.mark.usefixtures("single_numba_thread")


# ---------------------------------------------------------------------- references written here
def quadrature_r11(lags, T, tau):
    """E_phi[C(dt | phi)] / E_phi[C(0 | phi)] by adaptive quadrature of the conditional correlation."""
    r = math.exp(-T / tau)
    v_b = (1 - r) / (1 + r)

    def c_phi(phi, dt):
        q = math.exp(-phi / tau)
        m = min(dt, T - phi)
        return (q * q * v_b + (1 - q) ** 2) * math.exp(-dt / tau) \
            + (1 - q) * (1 - math.exp(-m / tau)) * math.exp(-(dt - m) / tau)

    def average(dt):
        kink = [T - dt] if 0 < T - dt < T else None
        return quad(c_phi, 0.0, T, args=(dt,), epsabs=0.0, epsrel=1e-13, limit=200, points=kink)[0]

    c0 = average(0.0)
    return np.array([average(dt) for dt in lags]) / c0


def monte_carlo(lags, T, tau, n=200_000, batches=20, seed=1):
    """(R11, its standard error, <u(t_s)²>/sigma²) of the process, simulated: burn in from u = 0, observe at a random
    phase of the current eddy, follow the exact exponential response through the next eddies."""
    rng = np.random.default_rng(seed)
    r = math.exp(-T / tau)
    u = np.zeros(n)
    for _ in range(int(math.ceil(12.0 * tau / T)) + 2):   # r^(2K) < e^-24: the start is forgotten
        u = u * r + rng.standard_normal(n) * (1 - r)
    uf = rng.standard_normal(n)                             # the current eddy
    phi = rng.uniform(0.0, T, n)
    q = np.exp(-phi / tau)
    u_s = u * q + uf * (1 - q)
    remaining = T - phi
    n_next = int(math.ceil(max(lags) / T)) + 2
    # segment 0 starts at t_s with u_s and uf; segment j >= 1 at remaining + (j - 1) T, with a new fluid velocity
    starts = np.empty((n, n_next + 1))
    start_u = np.empty((n, n_next + 1))
    fluid = np.empty((n, n_next + 1))
    starts[:, 0], start_u[:, 0], fluid[:, 0] = 0.0, u_s, uf
    starts[:, 1] = remaining
    start_u[:, 1] = u_s * np.exp(-remaining / tau) + uf * (1 - np.exp(-remaining / tau))
    fluid[:, 1:] = rng.standard_normal((n, n_next))
    for j in range(2, n_next + 1):
        starts[:, j] = starts[:, j - 1] + T
        start_u[:, j] = start_u[:, j - 1] * r + fluid[:, j - 1] * (1 - r)
    rows = np.arange(n)
    products = np.empty((len(lags), n))
    for k, dt in enumerate(lags):
        j = np.where(dt < remaining, 0, np.floor((dt - remaining) / T).astype(int) + 1)
        e = np.exp(-(dt - starts[rows, j]) / tau)
        products[k] = (start_u[rows, j] * e + fluid[rows, j] * (1 - e)) * u_s
    num = products.reshape(len(lags), batches, -1).sum(axis=2)
    den = (u_s * u_s).reshape(batches, -1).sum(axis=1)
    per_batch = num / den
    return num.sum(axis=1) / den.sum(), per_batch.std(axis=1, ddof=1) / math.sqrt(batches), float(np.mean(u_s ** 2))


# ---------------------------------------------------------------------- the closed form
@pytest.mark.parametrize("x", [1e-4, 1e-3, 0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 100.0, 1000.0])
def test_closed_form_matches_quadrature(x):
    T = 0.02
    tau = T / x
    lags = np.linspace(0.0, 4.0, 33) * max(T, min(tau, 10 * T))
    np.testing.assert_allclose(r11_model(lags, T, tau), quadrature_r11(lags, T, tau), rtol=0, atol=1e-12)


@pytest.mark.parametrize("T, tau", [(0.02, 0.002), (0.02, 0.02), (0.0184, 0.0495), (0.01, 0.1)])
def test_closed_form_matches_monte_carlo(T, tau):
    lags = np.linspace(0.0, 3.0 * max(T, tau), 25)
    mc, se, u2 = monte_carlo(lags, T, tau)
    model = r11_model(lags, T, tau)
    assert np.all(np.abs(mc - model) <= 4.5 * se + 1e-3), np.max(np.abs(mc - model) / (se + 1e-12))
    assert np.max(np.abs(mc - model)) < 0.01
    # the stationary variance too (sigma = 1 in the simulation); the sample variance's relative error ~ 0.3 %
    assert u2 == pytest.approx(stationary_variance(T, tau), rel=0.015)


def test_conditional_form_averages_to_the_model():
    """Pooling C(dt | phi) over phases (weights C(0 | phi)) gives the phase-averaged R11."""
    T, tau = 0.02, 0.015
    lags = np.linspace(0.0, 0.08, 17)
    phases = (np.arange(2000) + 0.5) / 2000 * T
    r = math.exp(-T / tau)
    weights = np.array([(math.exp(-2 * p / tau) * (1 - r) / (1 + r) + (1 - math.exp(-p / tau)) ** 2)
                        for p in phases])
    pooled = sum(w * r11_at_phase(lags, T, tau, p) for w, p in zip(weights, phases)) / weights.sum()
    np.testing.assert_allclose(pooled, r11_model(lags, T, tau), atol=2e-6)


def test_limit_tau_to_zero_is_a_triangle():
    T = 0.05
    lags = np.linspace(0.0, 0.1, 41)
    triangle = np.clip(1.0 - lags / T, 0.0, None)
    np.testing.assert_allclose(r11_model(lags, T, 1e-9), triangle, atol=1e-6)
    np.testing.assert_array_equal(r11_model(lags, T, 0.0), triangle)


@pytest.mark.parametrize("x", [0.001, 0.01, 0.1])
def test_limit_tau_much_longer_than_the_eddy_is_exponential(x):
    """tau >> T: R11 -> e^(-dt/tau); the deviation (a rounded start over dt ~ T) is below T/(3 tau)."""
    T = 0.01
    tau = T / x
    lags = np.linspace(0.0, 5.0 * tau, 2001)
    deviation = np.max(np.abs(r11_model(lags, T, tau) - np.exp(-lags / tau)))
    assert deviation < x / 3.0
    assert deviation > x / 4.0  # and it is of that order: the rounding is real, not zero


def test_r11_is_one_at_zero_lag_and_decreasing():
    for T, tau in [(0.02, 0.05), (0.05, 0.002), (0.01, 0.01)]:
        lags = np.linspace(0.0, 0.3, 301)
        r = r11_model(lags, T, tau)
        assert r[0] == pytest.approx(1.0, abs=1e-14)
        assert np.all(np.diff(r) <= 1e-15) and np.all(r >= 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="T"):
        r11_model([0.0], 0.0, 0.01)
    with pytest.raises(ValueError, match="tau"):
        r11_model([0.0], 0.01, -1.0)
    with pytest.raises(ValueError, match="lag"):
        r11_model([-0.1], 0.01, 0.01)
    with pytest.raises(ValueError, match="phase"):
        r11_at_phase([0.0], 0.01, 0.01, 0.02)


# ---------------------------------------------------------------------- against the engine
T_H = 0.01        # s, homogeneous eddy lifetime
TAU_H = 0.012     # s, Stokes response time of the test particles
SIGMA2_H = 0.04   # m²/s², lateral fluid variance
V_H = 1.0         # m/s, mean flow: carries the puff past the stations
M = 0.0254


def _homogeneous_run(stations_k, dt, lag_window, n=40_000, seed=3, eddy_start="synchronised"):
    """Engine run in homogeneous turbulence; stations placed so that the puff's mean height (rising at exactly V_H:
    no streamwise fluctuation, no gravity) reaches station i at sample stations_k[i]. Returns the Statistics.
    With the synchronised start every eddy changes at t = j T (the phase of t_s is known); with the stationary
    start each particle's phase is uniform over a lifetime."""
    from engine import Params, Simulation
    params = Params(turbulence_model="homogeneous", eddy_crossing=False, gravity=0.0, drag="stokes",
                    collisions=False, mean_flow=V_H, homogeneous_variance_lateral=SIGMA2_H,
                    homogeneous_variance_streamwise=0.0, homogeneous_eddy_lifetime=T_H, sample_interval=dt,
                    lag_window=lag_window, grid_mesh=M, eddy_start=eddy_start,
                    stations=tuple((k - 0.5) * dt * V_H / M for k in stations_k))
    d = 50e-6
    mu = params.dynamic_viscosity
    rho_p = TAU_H * 18 * mu / d ** 2       # tau_St = rho_p d² / (18 mu) = TAU_H
    pos = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    vel[:, 1] = V_H
    sim = Simulation.from_arrays(params, pos, vel, np.full(n, d), np.full(n, rho_p), seed=seed)
    sim.advance(max(stations_k) * dt + lag_window)
    st = sim.statistics()
    np.testing.assert_allclose(st.station_time, np.array(stations_k) * dt, rtol=0, atol=1e-12)
    return st


def test_engine_at_a_known_phase_matches_the_conditional_form():
    """All eddies change together at t = j T, so at t_s every particle has the phase t_s mod T."""
    dt = 0.001
    stations_k = [83, 87, 90, 94]   # t_s = 83..94 ms: 8-9 eddies after the start, at phases 3, 7, 0 (=10), 4 ms
    lag_window = 0.036
    st = _homogeneous_run(stations_k, dt, lag_window)
    for i, k in enumerate(stations_k):
        t_s = k * dt
        n_before = int(math.floor(t_s / T_H + 1e-9))
        phase = min(max(t_s - n_before * T_H, 0.0), T_H)
        expected = r11_at_phase(st.lag, T_H, TAU_H, phase, eddies_before=n_before)
        err = np.abs(st.r11[i, :, 0] - expected)
        assert np.max(err) < 0.02, (k, np.max(err))
        # the variance at t_s as well: <u_p²> = sigma² <u²|phi> (one particle set, relative error ~ 1 %)
        q = math.exp(-phase / TAU_H)
        r = math.exp(-T_H / TAU_H)
        v_b = math.tanh(0.5 * T_H / TAU_H) * (1 - r ** (2 * n_before))
        assert st.lateral_velocity_variance[k, 0] == pytest.approx(SIGMA2_H * (q * q * v_b + (1 - q) ** 2), rel=0.03)
    # the phase matters: the conditional R11 of the four stations differ by more than the tolerance
    spread = np.ptp([st.r11[i, 8, 0] for i in range(len(stations_k))])
    assert spread > 0.08, spread


def test_engine_pooled_over_phases_matches_the_model():
    """Twenty stations at phases j T/20 (j = 0..19), pooled with weights <u_p²>(t_s): the phase average."""
    dt = T_H / 20
    first = 200                                   # t_s from 0.1 s: ten eddies after the start (r^20 ~ 1e-7)
    stations_k = list(range(first, first + 20))
    lag_window = 0.04
    st = _homogeneous_run(stations_k, dt, lag_window, n=20_000)
    weights = np.array([st.lateral_velocity_variance[k, 0] for k in stations_k])
    pooled = (weights[:, None] * st.r11[:, :, 0]).sum(axis=0) / weights.sum()
    # 20 phases (left rectangle rule of a continuous periodic integrand) against the continuous average
    phases = (np.array(stations_k) * dt) % T_H
    discrete = sum(w * r11_at_phase(st.lag, T_H, TAU_H, min(p, T_H)) for w, p in zip(weights, phases)) / weights.sum()
    assert np.max(np.abs(discrete - r11_model(st.lag, T_H, TAU_H))) < 5e-3
    assert np.max(np.abs(pooled - r11_model(st.lag, T_H, TAU_H))) < 0.012
    assert np.max(np.abs(pooled - discrete)) < 0.01


def test_stationary_start_gives_the_phase_average_at_any_station():
    """With the stationary start each particle's first eddy keeps a uniform fraction of its life, so the phases at
    any t_s are uniform over a lifetime and one station's R11 is the phase average r11_model itself, already at a
    station two lifetimes after the start (the conditional form there differs from it by up to 0.14). The tolerance
    0.02 is the known-phase test's: ~ 5 standard errors of an R11 estimate from 40,000 particles."""
    dt = 0.001
    stations_k = [23, 27, 83]
    st = _homogeneous_run(stations_k, dt, 0.036, eddy_start="stationary")
    model = r11_model(st.lag, T_H, TAU_H)
    for i, k in enumerate(stations_k):
        err = np.abs(st.r11[i, :, 0] - model)
        assert np.max(err) < 0.02, (k, np.max(err))


# ---------------------------------------------------------------------- the local constants at a station
def test_station_constants_from_the_decay_law(terminal_speed):
    from puffviz.scenes import load_scene
    scene = load_scene("copper")
    p = scene.params
    y = 41.0
    model = station_model(scene, y)
    # the decay law written out: V²/<u'²> = A (y/M - xi0)^n, eps = -V dk/dy
    s = y - p.decay_origin
    var_lat = p.mean_flow ** 2 / (p.decay_lateral * s ** p.decay_exponent)
    var_str = p.mean_flow ** 2 / (p.decay_streamwise * s ** p.decay_exponent)
    k = var_lat + 0.5 * var_str
    dkdy = -p.decay_exponent * k / (s * p.grid_mesh)
    eps = -p.mean_flow * dkdy
    t_i = 0.3 * k / eps
    l_i = math.sqrt(2 * k / 3) * t_i
    v_t = terminal_speed(46.5e-6, 8900.0)
    re = v_t * 46.5e-6 / p.fluid_kinematic_viscosity
    tau = 8900.0 * 46.5e-6 ** 2 / (18 * p.dynamic_viscosity) / (1 + 0.15 * re ** 0.687)
    t_cross = -tau * math.log(1 - l_i / (tau * v_t))
    assert model.sigma2 == pytest.approx(var_lat, rel=1e-12)
    assert model.T_I == pytest.approx(t_i, rel=1e-12)
    assert model.slip == pytest.approx(v_t, rel=1e-9)
    assert model.tau == pytest.approx(tau, rel=1e-9)
    assert model.t_cross == pytest.approx(t_cross, rel=1e-9)
    assert model.limited_by_crossing and model.T == model.t_cross
    lag, r11 = r11_at_station(scene, y)
    np.testing.assert_allclose(lag, np.arange(len(lag)) * p.sample_interval)
    assert lag[-1] == pytest.approx(p.lag_window)
    np.testing.assert_allclose(r11, r11_model(lag, model.T, tau), rtol=1e-12)


def test_light_particles_have_no_crossing_limit():
    from puffviz.scenes import load_scene
    model = station_model(load_scene("hollow-glass"), 73.0)
    assert model.t_cross == math.inf and model.T == model.T_I and not model.limited_by_crossing


def test_station_model_refuses_what_has_no_eddy_process():
    from puffviz.scenes import load_scene
    scene = load_scene("copper")
    with pytest.raises(ValueError, match="turbulence"):
        station_model(scene.with_changes(turbulence=False), 41.0)
    with pytest.raises(ValueError, match="species"):
        station_model(scene, 41.0, species="gold")
