"""Motion of single particles with the turbulence off, against closed forms and independent integrators.

References used here (none of them is the engine's own code):
- the closed-form solution of the paper's eq. 1 for a constant fluid velocity and a constant drag factor, written
  out again below (``closed_form``);
- the terminal velocity from the force balance solved with scipy's brentq (tests/conftest.py);
- scipy.integrate.solve_ivp of eq. 1 with f = 1 + 0.15 Re_p^0.687 re-evaluated continuously (DOP853, rtol 1e-12).
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from engine import Params, Simulation, terminal_velocity

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RHO, NU, G = 1.205, 14.93e-6, 9.81
MU = RHO * NU


def quiet(**changes):
    """Params for one particle without turbulence or collisions; no stations (no R11 bookkeeping)."""
    base = dict(turbulence=False, collisions=False, drag="stokes", stations=(), lag_window=0.0)
    base.update(changes)
    return Params(**base)


def closed_form(t, x0, u0, fluid, tau, g_eff):
    """Eq. 1 with u and tau fixed: du/dt = (u - u_p)/tau - g_eff y_hat, solved by hand.

    Terminal velocity a = u - g_eff tau y_hat; u_p(t) = a + (u0 - a) exp(-t/tau);
    x(t) = x0 + a t + (u0 - a) tau (1 - exp(-t/tau)).
    """
    a = np.asarray(fluid, float) - np.array([0.0, g_eff * tau, 0.0])
    decay = math.exp(-t / tau)
    velocity = a + (np.asarray(u0) - a) * decay
    position = np.asarray(x0) + a * t + (np.asarray(u0) - a) * tau * (1.0 - decay)
    return position, velocity


def stokes_time(d, rho_p):
    return rho_p * d * d / (18.0 * MU)


@pytest.mark.parametrize("mean_flow", [0.0, 6.55], ids=["still-air", "uniform-flow"])
def test_stokes_particle_matches_closed_form(mean_flow):
    """One glass sphere (87 µm, 2500 kg/m³, tau ≈ 57 ms), Stokes drag, observed at several times up to 6 tau.

    Compares against: the closed form of eq. 1 (written above, independently of engine/motion.py).
    Tolerance: 1e-12 relative to the scale of the motion; the engine evaluates the same exact solution, so only
    round-off (of exp/expm1 and of re-basing the trajectory at the start) separates the two.
    """
    d, rho_p = 87e-6, 2500.0
    tau = stokes_time(d, rho_p)
    g_eff = G * (1.0 - RHO / rho_p)
    x0 = np.array([0.01, 0.5, -0.02])
    u0 = np.array([0.3, -0.2, 0.1])          # lateral velocities decay, vertical relaxes to V - v_t
    fluid = np.array([0.0, mean_flow, 0.0])
    sim = Simulation.from_arrays(quiet(mean_flow=mean_flow), [x0], [u0], [d], [rho_p])
    for t in [0.0, 1e-4, 0.003, 0.02, 0.0571, 0.1, 0.2, 0.35]:
        sim.advance(t)
        snap = sim.snapshot()
        x_ref, u_ref = closed_form(t, x0, u0, fluid, tau, g_eff)
        assert snap.time == t
        np.testing.assert_allclose(snap.velocity[0], u_ref, rtol=0, atol=1e-12 * (1 + mean_flow))
        np.testing.assert_allclose(snap.position[0], x_ref, rtol=0, atol=1e-12 * (1 + mean_flow))
        np.testing.assert_array_equal(snap.fluid_velocity_seen[0], fluid)
    # the streaming statistics sample the same trajectory on the sample grid
    st = sim.statistics()
    k = np.arange(len(st.time))
    heights = [closed_form(t, x0, u0, fluid, tau, g_eff)[0][1] for t in st.time]
    np.testing.assert_allclose(st.time, k * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(st.mean_height[:, 0], heights, rtol=1e-12)
    lateral = [closed_form(t, x0, u0, fluid, tau, g_eff)[0] - x0 for t in st.time]
    dispersion = [(dx[0] ** 2 + dx[2] ** 2) / 2 for dx in lateral]
    np.testing.assert_allclose(st.lateral_dispersion[:, 0], dispersion, rtol=1e-10, atol=1e-20)


@pytest.mark.parametrize("drag", ["stokes", "schiller-naumann"])
def test_stiff_particle_with_long_intervals(drag, terminal_speed):
    """tau_p = 1 ms observed every 0.1 s (100 tau): no blow-up, and exactly the terminal velocity.

    Compares against: the closed form (Stokes) and, for Schiller-Naumann with f refreshed every 0.1 s, the brentq
    terminal velocity (reached once the refreshes have converged, after a few intervals). After 100 tau, exp(-100) ≈ 4e-44, so the velocity must equal the terminal velocity to
    round-off (1e-13 relative) and the position x0 + a t + (u0 - a) tau to 1e-12 relative. An explicit scheme with
    this step would have blown up (|1 - dt/tau| = 99).
    """
    rho_p = 2500.0
    d = math.sqrt(18.0 * MU * 1e-3 / rho_p)       # tau_St = 1 ms
    tau = stokes_time(d, rho_p)
    assert tau == pytest.approx(1e-3, rel=1e-12)
    x0 = np.array([0.0, 0.5, 0.0])
    u0 = np.array([2.0, -3.0, 1.0])
    mean_flow = 6.55
    params = quiet(drag=drag, mean_flow=mean_flow, sample_interval=0.1,
                   drag_refresh_interval=0.1 if drag == "schiller-naumann" else None)
    sim = Simulation.from_arrays(params, [x0], [u0], [d], [rho_p])
    v_t = terminal_speed(d, rho_p, drag=drag)
    for step in range(1, 11):
        sim.advance(0.1 * step)
        snap = sim.snapshot()
        assert np.all(np.isfinite(snap.position)) and np.all(np.isfinite(snap.velocity))
        # Stokes: terminal from the first observation on. Schiller-Naumann: f is refreshed every 0.1 s from the slip
        # of the previous interval (a fixed-point iteration on v = g' tau_St / f(v), contraction ~1e-3 here), so
        # the terminal velocity is exact after a few refreshes.
        if drag == "stokes" or step >= 5:
            np.testing.assert_allclose(snap.velocity[0], [0.0, mean_flow - v_t, 0.0], rtol=1e-13, atol=1e-13)
    if drag == "stokes":
        x_ref, u_ref = closed_form(1.0, x0, u0, [0.0, mean_flow, 0.0], tau, G * (1 - RHO / rho_p))
        np.testing.assert_allclose(snap.position[0], x_ref, rtol=1e-12)
    st = sim.statistics()
    assert np.all(np.isfinite(st.mean_height)) and np.all(np.isfinite(st.lateral_velocity_variance))


def test_ballistic_particle_is_a_parabola():
    """drag = "none": x = x0 + u0 t - g (1 - rho/rho_p) t²/2 y_hat, exactly (compares against the parabola)."""
    rho_p = 1000.0
    g_eff = G * (1 - RHO / rho_p)
    x0, u0 = np.array([0.0, 1.0, 0.0]), np.array([0.2, 3.0, -0.1])
    sim = Simulation.from_arrays(quiet(drag="none"), [x0], [u0], [50e-6], [rho_p])
    for t in [0.01, 0.1, 0.5]:
        snap = sim.advance(t).snapshot()
        np.testing.assert_allclose(snap.position[0], x0 + u0 * t - [0, 0.5 * g_eff * t * t, 0], rtol=1e-13)
        np.testing.assert_allclose(snap.velocity[0], u0 - [0, g_eff * t, 0], rtol=1e-13)


def test_terminal_velocity_of_the_four_particles(snyder_lumley_particles, terminal_speed, capsys):
    """Terminal settling speeds with Schiller-Naumann drag for the four Snyder & Lumley particles.

    Compares against: the force balance solved with brentq (tests/conftest.py), both for engine.terminal_velocity
    and for the long-time velocity of simulated particles (f refreshed every 1 ms, run for > 15 tau_St, so the
    remaining transient is below e^-15 ≈ 3e-7). Tolerance 0.5 % (the accuracy the drag model promises); measured agreement is
    at round-off. The rounded speeds "about 1.65, 19.6, 44.3, 48.4 cm/s" came from slightly different constants, so
    they are only checked to 1 %.
    """
    names = list(snyder_lumley_particles)
    d = np.array([snyder_lumley_particles[n][0] for n in names])
    rho_p = np.array([snyder_lumley_particles[n][1] for n in names])
    reference = np.array([terminal_speed(di, ri) for di, ri in zip(d, rho_p)])
    engine_vt = terminal_velocity(Params(), d, rho_p)
    np.testing.assert_allclose(engine_vt, reference, rtol=5e-3)
    np.testing.assert_allclose(engine_vt, reference, rtol=1e-10)   # in fact they agree to round-off
    np.testing.assert_allclose(reference, [0.0165, 0.196, 0.443, 0.484], rtol=1e-2)

    # simulated: four particles released at rest in still air, nonlinear drag refreshed every ms
    n = len(names)
    params = quiet(drag="schiller-naumann", mean_flow=0.0, drag_refresh_interval=1e-3, sample_interval=0.05)
    sim = Simulation.from_arrays(params, np.zeros((n, 3)), np.zeros((n, 3)), d, rho_p)
    t_end = 16 * float(np.max(stokes_time(d, rho_p)))
    simulated = -sim.advance(t_end).snapshot().velocity[:, 1]
    np.testing.assert_allclose(simulated, reference, rtol=5e-3)
    np.testing.assert_allclose(simulated, reference, rtol=1e-5)
    with capsys.disabled():
        print("\nterminal velocity (cm/s)   brentq      engine.terminal_velocity   simulated")
        for name, r, e, s in zip(names, reference, engine_vt, simulated):
            print(f"  {name:14s}          {100 * r:9.5f}   {100 * e:9.5f}                  {100 * s:9.5f}")


@pytest.mark.parametrize("mean_flow", [0.0, 6.55], ids=["still-air", "uniform-flow"])
def test_frozen_drag_factor_misses_the_terminal_velocity(mean_flow, terminal_speed):
    """Why the drag factor must be refreshed between events: with turbulence off and f evaluated only at eddy changes
    and collisions (Params.drag_refresh = "eddies-and-collisions", the paper's choice), a particle released at rest
    keeps the f of its first slip for ever.

    Compares against: the brentq terminal velocities (Stokes and Schiller-Naumann) of a glass sphere.
    - In still air the first slip is zero, so f = 1: the particle ends at the *Stokes* terminal speed, 29 % too fast.
    - In uniform flow (V = 6.55 m/s) the first slip is V, Re_p ≈ 38, f ≈ 2.8: it ends ≈ 55 % too slow,
      at g' tau_St / f(V d / nu).
    With refresh every ms the same particle reaches the right speed (to 1e-6 here).
    """
    d, rho_p = 87e-6, 2500.0
    g_eff = G * (1 - RHO / rho_p)
    t_end = 20 * stokes_time(d, rho_p)
    right = terminal_speed(d, rho_p)
    frozen = Simulation.from_arrays(quiet(drag="schiller-naumann", mean_flow=mean_flow, sample_interval=0.05,
                                          drag_refresh="eddies-and-collisions"),
                                    [[0, 0.5, 0]], [[0, 0, 0]], [d], [rho_p])
    v_frozen = mean_flow - frozen.advance(t_end).snapshot().velocity[0, 1]
    if mean_flow == 0.0:
        expected = terminal_speed(d, rho_p, drag="stokes")
    else:
        re = mean_flow * d / NU
        expected = g_eff * stokes_time(d, rho_p) / (1 + 0.15 * re ** 0.687)
    assert v_frozen == pytest.approx(expected, rel=1e-6)
    assert abs(v_frozen / right - 1) > 0.25
    refreshed = Simulation.from_arrays(quiet(drag="schiller-naumann", mean_flow=mean_flow, sample_interval=0.05,
                                             drag_refresh="eddies-and-collisions", drag_refresh_interval=1e-3),
                                       [[0, 0.5, 0]], [[0, 0, 0]], [d], [rho_p])
    v_refreshed = mean_flow - refreshed.advance(t_end).snapshot().velocity[0, 1]
    assert v_refreshed == pytest.approx(right, rel=1e-6)


def test_schiller_naumann_trajectory_converges_at_first_order():
    """A glass sphere with slip in all three components, Schiller-Naumann drag refreshed every h (and at no other
    time: drag_refresh = "eddies-and-collisions", with no eddies or collisions here).

    Compares against: scipy.integrate.solve_ivp (DOP853, rtol 1e-12, atol 1e-15) of eq. 1 with f re-evaluated
    continuously from the instantaneous slip. Holding f fixed for h makes a local error O(h²) per refresh and a
    global error O(h): halving h must halve the error (observed ratio within 1.8..2.2), and at h = 0.25 ms the
    velocity error is below 0.5 % of the initial slip. The reference's own error (~1e-12) is far below these.
    """
    d, rho_p, V = 87e-6, 2500.0, 6.55
    tau_st, g_eff = stokes_time(d, rho_p), G * (1 - RHO / rho_p)
    x0, u0 = np.array([0.0, 0.5, 0.0]), np.array([0.5, 0.0, -0.3])

    def rhs(t, y):
        slip = np.array([0.0, V, 0.0]) - y[3:]
        f = 1 + 0.15 * (np.linalg.norm(slip) * d / NU) ** 0.687
        return np.concatenate([y[3:], slip * f / tau_st - [0.0, g_eff, 0.0]])

    times = [0.01, 0.03, 0.1]
    ref = solve_ivp(rhs, (0, times[-1]), np.concatenate([x0, u0]), method="DOP853", rtol=1e-12, atol=1e-15,
                    t_eval=times)
    assert ref.success
    errors = []
    for h in [2e-3, 1e-3, 5e-4, 2.5e-4]:
        sim = Simulation.from_arrays(quiet(drag="schiller-naumann", mean_flow=V, drag_refresh_interval=h,
                                           drag_refresh="eddies-and-collisions", sample_interval=0.01),
                                     [x0], [u0], [d], [rho_p])
        err_v = err_x = 0.0
        for j, t in enumerate(times):
            snap = sim.advance(t).snapshot()
            err_v = max(err_v, np.abs(snap.velocity[0] - ref.y[3:, j]).max())
            err_x = max(err_x, np.abs(snap.position[0] - ref.y[:3, j]).max())
        errors.append((h, err_v, err_x))
    for (h1, v1, x1), (h2, v2, x2) in zip(errors, errors[1:]):
        assert 1.8 < v1 / v2 < 2.2, errors
        assert 1.8 < x1 / x2 < 2.2, errors
    assert errors[-1][1] < 5e-3 * np.linalg.norm(u0 - [0, V, 0])


@pytest.mark.parametrize("mean_flow", [0.0, 6.55], ids=["still-air", "uniform-flow"])
def test_error_bound_refresh_reaches_the_terminal_velocity(snyder_lumley_particles, terminal_speed, mean_flow):
    """The default drag refresh (Params.drag_refresh = "error-bound"): the four Snyder & Lumley particles released at
    rest (in still air, and at rest in the mean flow) reach their Schiller-Naumann terminal velocity within 0.5 %.

    Compares against: the brentq terminal velocities of conftest.py (force balance, written from the physics). The
    bound: at convergence the f in use is within drag_tolerance (0.4 %) of f at the actual slip, so the speed is
    within 0.4 % / (1 + Re f'/f) of the terminal one; 0.5 % is the accuracy the default promises. The refreshes are
    counted (a particle that never refreshed would be at the Stokes or the frozen speed, 2-29 % off).
    """
    for name, (d, rho_p) in snyder_lumley_particles.items():
        sim = Simulation.from_arrays(quiet(drag="schiller-naumann", mean_flow=mean_flow, sample_interval=0.05),
                                     [[0, 0.5, 0]], [[0, 0, 0]], [d], [rho_p])
        t_end = 30 * stokes_time(d, rho_p)
        v = mean_flow - sim.advance(t_end).snapshot().velocity[0, 1]
        right = terminal_speed(d, rho_p)
        assert abs(v / right - 1) < 5e-3, f"{name}: {v:.6g} m/s against {right:.6g} m/s"
        assert sim.counters["own_events"] >= 1, f"{name}: the drag was never refreshed"
