r"""The eddy interaction model in stationary homogeneous turbulence, against closed forms for piecewise-constant forcing.

Set-up (turbulence_model = "homogeneous", eddy_crossing = False, gravity = 0, mean flow 0, Stokes drag): every
particle sees a fluid velocity f_n drawn i.i.d. from N(0, sigma²) per component and held for a fixed time T, and
obeys du/dt = (f - u)/tau. With eddy_start = "synchronised" every particle meets its first eddy at t = 0, so all
eddies start at the same times nT: the eddies are *synchronised* across particles, and an ensemble average at a fixed time t sees one
phase s = t - nT of the eddy, not a uniformly distributed one.

Derivation (r = exp(-T/tau), q(s) = exp(-s/tau)):

1. At eddy boundaries, u_{n+1} = r u_n + (1 - r) f_n with f_n independent of u_n. The stationary variance
   V_b = r² V_b + (1 - r)² sigma² gives  V_b = sigma² (1 - r)/(1 + r).
2. Inside eddy n, at phase s in [0, T):  u(s) = q u_n + (1 - q) f_n, so (u_n, f_n independent)
       <u_p²>(s) = q² V_b + (1 - q)² sigma².                                                            (A)
   This is what the ensemble sees at time nT + s once stationary. Starting the particles with u_0 ~ N(0, V_b)
   (drawn here with numpy, independently of the engine) makes it stationary from t = 0. (A) equals V_b at s = 0
   and at s = T: the variance is continuous at the eddy changes.
3. Averaged over one eddy (a window of length T), with <q²> = (tau/2T)(1 - r²), <q> = (tau/T)(1 - r):
       (1/T) ∫ <u_p²> ds = sigma² [ (tau/2T)(1-r)²  + 1 - 2(tau/T)(1-r) + (tau/2T)(1-r²) ]
                         = sigma² [ 1 - (tau/T)(1 - r) ]                                                    (B)
   (using (1-r)² + (1-r²) = 2(1-r)). Limits: tau << T gives sigma² (the particle follows the fluid except for a
   transient of length ~tau after each jump, deficit tau/T); tau >> T gives sigma² T/(2 tau), the white-noise
   limit (forcing intensity sigma² T, stationary variance (sigma² T/tau²)(tau/2)). The often-quoted
   sigma² (1 - (2tau/T)(1 - r)/(1 + r)) fails both limits (it gives 1 - 2tau/T and T²/(12 tau²)); a numpy
   Monte-Carlo of the recursion agrees with (B).
4. Dispersion. Integrating du/dt = (f - u)/tau gives exactly X_p(t) = X_f(t) - tau (u(t) - u(0)), with
   X_f(nT) = T sum_{k<n} f_k. With u_n = r^n u_0 + (1 - r) sum_{k<n} r^(n-1-k) f_k:
       <X_f²> = n T² sigma²,  <X_f u_n> = T sigma² (1 - r^n),  <X_f u_0> = 0,  <(u_n - u_0)²> = 2 V_b (1 - r^n),
   so at the eddy boundaries
       <X_p²>(nT) = n T² sigma² - 2 tau T sigma² (1 - r^n) + 2 tau² V_b (1 - r^n).                      (C)
   The long-time slope is d<X²>/dt = sigma² T = 2D with D = sigma² T / 2: the fluid velocity seen has a
   triangular autocorrelation sigma² (1 - |s|/T) when the phase is averaged, whose integral is T/2, and particle
   inertia only adds the bounded term -tau (u(t) - u(0)), so it does not change the long-time diffusivity.

Statistical errors: particles are independent, so each estimate is a mean over particles of a per-particle
quantity, and its standard error is the standard deviation across particles over sqrt(count). Tolerances are
4 standard errors (plus, for (B), the known quadrature error of Simpson's rule on the sample grid).
"""

import math

import numpy as np
import pytest
from scipy.integrate import simpson

from engine import Params, Simulation

pytestmark = pytest.mark.usefixtures("single_numba_thread")

MU = 1.205 * 14.93e-6
T = 1.0 / 128                  # s, eddy lifetime (a binary fraction: eddy ends and sample times are exact)
SIGMA2 = 0.01                  # m²/s², lateral variance
SIGMA2_V = 0.04                # m²/s², streamwise variance
RHO_P = 1000.0
TAUS = np.array([T / 2, 2 * T])  # two species: particle time shorter and longer than the eddy lifetime


def homogeneous_params(sample_interval):
    return Params(turbulence=True, turbulence_model="homogeneous", homogeneous_variance_lateral=SIGMA2,
                  homogeneous_variance_streamwise=SIGMA2_V, homogeneous_eddy_lifetime=T, eddy_crossing=False,
                  gravity=0.0, drag="stokes", mean_flow=0.0, collisions=False, sample_interval=sample_interval,
                  stations=(), lag_window=0.0, eddy_start="synchronised")


def boundary_variance(tau):
    r = math.exp(-T / tau)
    return (1 - r) / (1 + r)          # V_b / sigma²


def phase_variance(tau, s):
    """(A) / sigma²: variance at phase s of synchronised eddies."""
    q = np.exp(-np.asarray(s) / tau)
    return q * q * boundary_variance(tau) + (1 - q) ** 2


def window_variance(tau):
    """(B) / sigma²: variance averaged over one eddy."""
    return 1 - (tau / T) * (1 - math.exp(-T / tau))


def dispersion(tau, n):
    """(C): <X_p²>(nT), m²."""
    r = math.exp(-T / tau)
    decay = 1 - r ** np.asarray(n, float)
    return SIGMA2 * (n * T * T - 2 * tau * T * decay + 2 * tau * tau * boundary_variance(tau) * decay)


def stationary_release(n_per_species, seed):
    """Particles at the origin with velocities from the stationary boundary distribution N(0, V_b) (numpy rng)."""
    species = np.repeat([0, 1], n_per_species)
    diameters = np.sqrt(18 * MU * TAUS / RHO_P)[species]
    rng = np.random.default_rng(seed)
    scale = np.sqrt(np.array([boundary_variance(t) for t in TAUS]))[species, None]
    velocities = rng.normal(size=(2 * n_per_species, 3)) * scale * np.sqrt([SIGMA2, SIGMA2_V, SIGMA2])
    return np.zeros((2 * n_per_species, 3)), velocities, diameters, np.full(2 * n_per_species, RHO_P), species


def test_closed_forms_are_consistent():
    """Pure mathematics, no engine: Simpson's rule on (A) over one eddy reproduces (B), and (C) has slope sigma² T.

    Compares (B) against a fine numerical quadrature of (A) (1e-10) and checks the limits quoted in the derivation.
    """
    for tau in TAUS:
        s = np.linspace(0, T, 20001)
        assert simpson(phase_variance(tau, s), x=s) / T == pytest.approx(window_variance(tau), rel=1e-10)
        assert phase_variance(tau, 0.0) == pytest.approx(phase_variance(tau, T), rel=1e-12)
        assert (dispersion(tau, 200) - dispersion(tau, 100)) / (100 * T) == pytest.approx(SIGMA2 * T, rel=1e-12)
    assert window_variance(1e-4 * T) == pytest.approx(1 - 1e-4, rel=1e-9)
    assert window_variance(1e4 * T) == pytest.approx(T / (2 * 1e4 * T), rel=1e-3)


@pytest.fixture(scope="module")
def velocity_run():
    """5,000 particles per species, 40 eddies, 8 samples per eddy, a snapshot at every sample."""
    n, eddies, per_eddy = 5000, 40, 8
    x, v, d, rho, species = stationary_release(n, seed=2024)
    sim = Simulation.from_arrays(homogeneous_params(T / per_eddy), x, v, d, rho, seed=11, species=species)
    u = np.empty((eddies * per_eddy + 1, 2 * n, 3))
    for k in range(u.shape[0]):
        u[k] = sim.advance(k * T / per_eddy).snapshot().velocity
    return dict(u=u, species=species, per_eddy=per_eddy, eddies=eddies, stats=sim.statistics())


def test_statistics_match_the_snapshots(velocity_run):
    """The engine's streaming <u_p²>(t) equals the variance computed here from the snapshots (to round-off)."""
    u, species, st = velocity_run["u"], velocity_run["species"], velocity_run["stats"]
    for j in range(2):
        lat = u[:, species == j][:, :, [0, 2]]
        mine = (lat ** 2).mean(axis=(1, 2)) - (lat.mean(axis=1) ** 2).sum(axis=-1) / 2
        np.testing.assert_allclose(st.lateral_velocity_variance[:, j], mine, rtol=1e-10, atol=1e-18)


@pytest.mark.parametrize("component", ["lateral", "streamwise"])
@pytest.mark.parametrize("j", [0, 1], ids=["tau=T/2", "tau=2T"])
def test_particle_velocity_variance_at_each_eddy_phase(velocity_run, j, component):
    """<u_p²> at phase s = m T/8 of the synchronised eddies against (A).

    Each particle's u² is averaged over the 40 eddies at fixed phase; the estimate is the mean over particles
    (and over x and z for the lateral components), its standard error the spread across particles / sqrt(count)
    (about 0.1-0.2 %). Tolerance: 4 standard errors. (A) varies by up to 50 % over the phase for tau = T/2, so a
    phase-blind formula would fail here.
    """
    u, species, per_eddy, eddies = (velocity_run[k] for k in ("u", "species", "per_eddy", "eddies"))
    tau = TAUS[j]
    cols, sigma2 = ([0, 2], SIGMA2) if component == "lateral" else ([1], SIGMA2_V)
    sel = u[:, species == j][:, :, cols]
    for m in range(per_eddy):
        per_particle = (sel[m:eddies * per_eddy:per_eddy] ** 2).mean(axis=0).ravel()
        estimate = per_particle.mean() / sigma2
        stderr = per_particle.std(ddof=1) / math.sqrt(per_particle.size) / sigma2
        expected = phase_variance(tau, m * T / per_eddy)
        assert abs(estimate - expected) < 4 * stderr, (m, estimate, expected, stderr)
        assert stderr < 1e-2 * expected      # the test can resolve a 4 % error


@pytest.mark.parametrize("j", [0, 1], ids=["tau=T/2", "tau=2T"])
def test_particle_velocity_variance_averaged_over_an_eddy(velocity_run, j, capsys):
    """<u_p²> averaged over a window of length T against (B) = sigma² (1 - (tau/T)(1 - e^(-T/tau))).

    The window average is Simpson's rule over the 9 samples of each eddy (both boundaries included). Tolerance:
    4 standard errors (spread across particles) plus Simpson's own error on this grid, computed from (A) itself.
    """
    u, species, per_eddy, eddies = (velocity_run[k] for k in ("u", "species", "per_eddy", "eddies"))
    tau = TAUS[j]
    lat = u[:, species == j][:, :, [0, 2]]
    s = np.linspace(0, T, per_eddy + 1)
    windows = np.stack([simpson(lat[n * per_eddy:(n + 1) * per_eddy + 1] ** 2, x=s, axis=0) / T
                        for n in range(eddies)])
    per_particle = windows.mean(axis=0).ravel() / SIGMA2
    estimate = per_particle.mean()
    stderr = per_particle.std(ddof=1) / math.sqrt(per_particle.size)
    quadrature = abs(simpson(phase_variance(tau, s), x=s) / T - window_variance(tau))
    expected = window_variance(tau)
    with capsys.disabled():
        print(f"\n<u_p²>/sigma² over an eddy, tau/T = {tau / T:g}: engine {estimate:.5f} ± {stderr:.5f}, "
              f"closed form {expected:.5f} (ratio error {estimate / expected - 1:+.2%}; quadrature {quadrature:.1e})")
    assert abs(estimate - expected) < 4 * stderr + quadrature


@pytest.fixture(scope="module")
def dispersion_run():
    """20,000 particles per species, 60 eddies; snapshots every 10 eddies (per-particle X² for the errors)."""
    n = 20000
    x, v, d, rho, species = stationary_release(n, seed=77)
    sim = Simulation.from_arrays(homogeneous_params(5 * T), x, v, d, rho, seed=5, species=species)
    times = np.arange(1, 7) * 10 * T
    lateral_sq = np.stack([sim.advance(t).snapshot().position[:, [0, 2]] ** 2 for t in times])
    return dict(times=times, x2=lateral_sq, species=species, stats=sim.statistics())


@pytest.mark.parametrize("j", [0, 1], ids=["tau=T/2", "tau=2T"])
def test_dispersion_against_the_closed_form(dispersion_run, j):
    """<X²>(nT) against (C) at n = 10, 20, ..., 60, to 4 standard errors (spread of X² across particles).

    Also: the engine's streaming <X²> equals the mean computed from the snapshots (to round-off).
    """
    times, x2, species, st = (dispersion_run[k] for k in ("times", "x2", "species", "stats"))
    tau = TAUS[j]
    sel = x2[:, species == j]
    for i, t in enumerate(times):
        k = int(round(t / (5 * T)))
        assert st.time[k] == pytest.approx(t, rel=1e-12)
        per_particle = sel[i].ravel()
        assert st.lateral_dispersion[k, j] == pytest.approx(per_particle.mean(), rel=1e-10)
        stderr = per_particle.std(ddof=1) / math.sqrt(per_particle.size)
        expected = dispersion(tau, round(t / T))
        assert abs(per_particle.mean() - expected) < 4 * stderr, (t, per_particle.mean(), expected, stderr)


@pytest.mark.parametrize("j", [0, 1], ids=["tau=T/2", "tau=2T"])
def test_long_time_diffusivity(dispersion_run, j, capsys):
    """The slope of <X²> between 30 and 60 eddies against 2D = sigma² T, for both particle inertias.

    Per particle the slope is (X²(60T) - X²(30T)) / 30T; the estimate is the mean over particles and x, z, the
    standard error their spread / sqrt(count) (about 1.2 %). Tolerance: 4 standard errors. (C)'s own slope over this
    interval differs from sigma² T by r^30 terms (< 1e-6).
    """
    times, x2, species = (dispersion_run[k] for k in ("times", "x2", "species"))
    sel = x2[:, species == j]
    per_particle = ((sel[5] - sel[2]) / (times[5] - times[2])).ravel()
    slope = per_particle.mean()
    stderr = per_particle.std(ddof=1) / math.sqrt(per_particle.size)
    with capsys.disabled():
        print(f"\nd<X²>/dt, tau/T = {TAUS[j] / T:g}: engine {slope:.4e} ± {stderr:.1e} m²/s, "
              f"2D = sigma² T = {SIGMA2 * T:.4e} (error {slope / (SIGMA2 * T) - 1:+.2%})")
    assert abs(slope - SIGMA2 * T) < 4 * stderr
    assert stderr < 0.02 * SIGMA2 * T


def test_stationary_start_spreads_the_eddy_changes_over_a_lifetime():
    """Params.eddy_start = "stationary" (the default): the first eddy of every particle keeps a uniform fraction of
    its lifetime, so the eddy changes of a species that is not crossing-limited are spread uniformly over an eddy
    lifetime instead of all falling at t = T, 2T, ...

    Compares against: the uniform distribution on [0, T) (Kolmogorov-Smirnov, scipy), applied to the times of every
    particle's first eddy change modulo T (measured from the eddy counts at fine snapshots: 4,000 particles, one
    sample per T/64). Significance 1e-3, so the test fails by chance once in a thousand runs of a different seed;
    the seed is fixed. The synchronised start (the paper's) is checked to fail the same test, all at phase ~0.
    """
    from scipy.stats import kstest

    n, per = 4000, 64
    x = np.zeros((n, 3))
    x[:, 0] = np.arange(n) * 1e-3
    v = np.zeros((n, 3))
    d = np.full(n, 20e-6)
    rho = np.full(n, 1000.0)
    for start in ("stationary", "synchronised"):
        p = homogeneous_params(T / per).replace(eddy_start=start)
        sim = Simulation.from_arrays(p, x, v, d, rho, seed=5)
        first = np.full(n, np.nan)
        last = sim.snapshot().fluid_velocity_seen[:, 0].copy()
        for k in range(1, 2 * per + 1):
            t = k * T / per
            u = sim.advance(t).snapshot().fluid_velocity_seen[:, 0]
            first[(u != last) & np.isnan(first)] = t      # the first change lies in (t - T/per, t]
            last = u.copy()
        assert np.all(np.isfinite(first)), "a particle kept its first eddy for two lifetimes"
        phase = (first % T) / T
        p_value = kstest(phase, "uniform").pvalue
        if start == "stationary":
            assert p_value > 1e-3, f"first eddy changes not uniform over the lifetime (KS p = {p_value:.2e})"
        else:
            assert p_value < 1e-10, "the synchronised start should put every change at the same phase"
