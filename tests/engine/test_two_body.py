"""Two-body collisions against hand-computed results.

References (none of them is the engine's code):
- contact times: closed forms of straight-line motion (the smaller root of |Dx0 + Dv t|² = sigma²), and for drag
  the exact exponential trajectories of the paper's eq. 2 written out here, with the root found by scipy's brentq;
- post-collision velocities and spins: ``expected_collision`` solves the physical conditions of a rough-sphere
  impact as one linear system (numpy.linalg.solve): total linear momentum conserved, each sphere's angular momentum
  about the contact point conserved (the impulse acts there), normal contact velocity reversed and scaled by e,
  tangential contact velocity -beta times its value (contact velocities from v + omega x r, not from the engine's
  formula). Textbook limits (equal masses head-on: exchange; smooth oblique: 90 degrees) are checked on the solver too.

Tolerances: contact times 1e-9 relative (the engine's contract against the brute-force reference); velocities and spins 1e-8 of the speed scale (the
contact normal is fixed by the contact time; a relative time error of 1e-9 moves it by about that much).
"""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from engine import Params, Simulation

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RTOL_TIME = 1e-9
RTOL_VEL = 1e-8
D = 1e-4          # m, default diameter
RHO = 1000.0      # kg/m³, default density


def ballistic(**changes):
    """No fluid, no gravity: straight lines between collisions."""
    base = dict(drag="none", turbulence=False, gravity=0.0, collisions=True, record_collisions=True,
                stations=(), lag_window=0.0, sample_interval=1e-3)
    base.update(changes)
    return Params(**base)


def masses(d, rho):
    d = np.asarray(d, float)
    m = np.asarray(rho, float) * math.pi * d ** 3 / 6.0
    return m, 0.4 * m * (0.5 * d) ** 2


def expected_collision(m1, m2, r1, r2, v1, v2, w1, w2, n, e, beta, rotation=True):
    """Post-collision (v1, v2, w1, w2) of a rough-sphere impact from its physical conditions (see module doc).

    n: unit vector from sphere 1 to sphere 2 at contact. Unknowns y = (v1', v2', w1', w2') (12), equations:
    momentum (3), angular momentum of each sphere about the contact point (3 + 3), normal restitution (1),
    tangential restitution along two tangent directions (2).
    """
    n = np.asarray(n, float) / np.linalg.norm(n)
    i1 = 0.4 * m1 * r1 * r1
    i2 = 0.4 * m2 * r2 * r2
    v1, v2, w1, w2 = (np.asarray(a, float) for a in (v1, v2, w1, w2))
    t1 = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(t1) < 0.5:
        t1 = np.cross(n, [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    eye = np.eye(3)

    def cross_matrix(a):
        """[a]x with [a]x b = a x b."""
        return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])

    # contact point c: sphere 1 reaches it at +r1 n from its centre, sphere 2 at -r2 n
    arm1 = r1 * n
    arm2 = -r2 * n

    def contact_velocity_rows():
        """Rows mapping y to the relative contact-point velocity (v1 + w1 x arm1) - (v2 + w2 x arm2)."""
        rows = np.zeros((3, 12))
        rows[:, 0:3] = eye
        rows[:, 3:6] = -eye
        rows[:, 6:9] = -cross_matrix(arm1)      # w x a = -a x w
        rows[:, 9:12] = cross_matrix(arm2)
        return rows

    g_before = (v1 + np.cross(w1, arm1)) - (v2 + np.cross(w2, arm2))
    a = np.zeros((12, 12))
    b = np.zeros(12)
    # momentum
    a[0:3, 0:3] = m1 * eye
    a[0:3, 3:6] = m2 * eye
    b[0:3] = m1 * v1 + m2 * v2
    # angular momentum about the contact point: I w + m (x - c) x v, with x1 - c = -arm1, x2 - c = -arm2
    a[3:6, 6:9] = i1 * eye
    a[3:6, 0:3] = m1 * cross_matrix(-arm1)
    b[3:6] = i1 * w1 + m1 * np.cross(-arm1, v1)
    a[6:9, 9:12] = i2 * eye
    a[6:9, 3:6] = m2 * cross_matrix(-arm2)
    b[6:9] = i2 * w2 + m2 * np.cross(-arm2, v2)
    rows = contact_velocity_rows()
    a[9] = n @ rows
    b[9] = -e * (n @ g_before)
    if rotation:
        a[10] = t1 @ rows
        b[10] = -beta * (t1 @ g_before)
        a[11] = t2 @ rows
        b[11] = -beta * (t2 @ g_before)
    else:
        # no rotation carried: smooth spheres (no tangential impulse): the tangential centre velocities are kept
        a[10, 0:3] = m1 * t1
        b[10] = m1 * (t1 @ v1)
        a[11, 0:3] = m1 * t2
        b[11] = m1 * (t2 @ v1)
    y = np.linalg.solve(a, b)
    return y[0:3], y[3:6], y[6:9], y[9:12]


def straight_contact_time(dx, dv, sigma):
    """First t >= 0 with |dx + dv t| = sigma while approaching (closed form); inf if none. dx = x2 - x1."""
    dx = np.asarray(dx, float)
    dv = np.asarray(dv, float)
    a = dv @ dv
    b = dx @ dv
    c = dx @ dx - sigma * sigma
    disc = b * b - a * c
    if a == 0.0 or b >= 0.0 or disc < 0.0:
        return math.inf
    # the smaller root, written without cancellation: t = c / (-b + sqrt(disc))
    return c / (-b + math.sqrt(disc))


def run_pair(params, x, v, d=(D, D), rho=(RHO, RHO), t_end=None, t_obs=None):
    """Run the engine; returns (log, snapshot at t_end)."""
    sim = Simulation.from_arrays(params, np.array(x, float), np.array(v, float), np.array(d, float),
                                 np.array(rho, float))
    sim.advance(t_end)
    return sim.collision_log(), sim.snapshot()


def assert_close(got, want, scale, what):
    got = np.asarray(got, float)
    want = np.asarray(want, float)
    err = float(np.max(np.abs(got - want)))
    assert err <= RTOL_VEL * scale, f"{what}: got {got.tolist()}, expected {want.tolist()} (max error {err:.3e}, " \
                                    f"allowed {RTOL_VEL * scale:.3e})"


def assert_time(got, want, what="contact time"):
    assert abs(got - want) <= RTOL_TIME * abs(want), (
        f"{what}: engine {got!r} s, closed form {want!r} s, relative error {abs(got - want) / abs(want):.3e} "
        f"(allowed {RTOL_TIME:g})")


# ------------------------------------------------------------------ the reference solver itself
def test_expected_collision_solver_limits():
    """The solver reproduces textbook cases: exchange of velocities head-on (equal masses, e = 1); 90 degrees
    between the outgoing velocities of smooth equal spheres; 1D restitution formula; spin from a rough impact
    with slip reversed (beta = +1) conserves energy."""
    m, i = masses(D, RHO)
    r = D / 2
    z = np.zeros(3)
    v1, v2, w1, w2 = expected_collision(m, m, r, r, [1.0, 0, 0], [-1.0, 0, 0], z, z, [1.0, 0, 0], 1.0, 1.0)
    np.testing.assert_allclose(v1, [-1, 0, 0], atol=1e-14)
    np.testing.assert_allclose(v2, [1, 0, 0], atol=1e-14)
    np.testing.assert_allclose(w1, 0, atol=1e-9)
    n = np.array([math.cos(0.3), math.sin(0.3), 0.0])
    v1, v2, w1, w2 = expected_collision(m, m, r, r, [1.0, 0, 0], z, z, z, n, 1.0, -1.0)
    assert abs(v1 @ v2) < 1e-14 and np.allclose(w1, 0) and np.allclose(w2, 0)
    m2 = 3.0 * m
    v1, v2, _, _ = expected_collision(m, m2, r, r, [2.0, 0, 0], [0.5, 0, 0], z, z, [1.0, 0, 0], 0.4, 1.0)
    u1 = (m * 2.0 + m2 * 0.5 - m2 * 0.4 * 1.5) / (m + m2)
    u2 = (m * 2.0 + m2 * 0.5 + m * 0.4 * 1.5) / (m + m2)
    np.testing.assert_allclose([v1[0], v2[0]], [u1, u2], rtol=1e-14)
    v1, v2, w1, w2 = expected_collision(m, m, r, r, [1.0, 0, 0], z, z, z, n, 1.0, 1.0)
    e_before = 0.5 * m
    e_after = 0.5 * m * (v1 @ v1 + v2 @ v2) + 0.5 * i * (w1 @ w1 + w2 @ w2)
    assert abs(e_after - e_before) < 1e-13 * e_before and np.linalg.norm(w1) > 0


# ------------------------------------------------------------------ straight lines
@pytest.mark.parametrize("e", [1.0, 0.5, 0.0])
def test_head_on_equal_spheres(e):
    """Equal spheres 3 sigma apart, +-u: contact at (3 sigma - sigma) / 2u, velocities -+ e u (1D restitution)."""
    u = 0.1
    x = [[0.0, 0.0, 0.0], [3 * D, 0.0, 0.0]]
    v = [[u, 0.0, 0.0], [-u, 0.0, 0.0]]
    t_c = (3 * D - D) / (2 * u)
    log, snap = run_pair(ballistic(restitution=e), x, v, t_end=2 * t_c)
    assert len(log) == 1 and (log["i"][0], log["j"][0]) == (0, 1)
    assert_time(log["time"][0], t_c)
    assert_close(snap.velocity, [[-e * u, 0, 0], [e * u, 0, 0]], u, "head-on velocities")
    assert_close(snap.angular_velocity, np.zeros((2, 3)), u / D, "head-on spins")
    assert list(snap.collision_count) == [1, 1]


def test_head_on_short_approach():
    """The same head-on pair released 0.5 % of sigma apart (gap 5e-7 m, closing speed 0.3 m/s): contact at
    gap / closing speed = 1.667e-6 s exactly; 1e-9 relative is 1.7e-15 s, i.e. a gap of 5e-16 m = 5e-12 sigma."""
    u = 0.15
    gap = 0.005 * D
    x = [[0.0, 0.0, 0.0], [D + gap, 0.0, 0.0]]
    v = [[u, 0.0, 0.0], [-u, 0.0, 0.0]]
    log, snap = run_pair(ballistic(), x, v, t_end=1e-5)
    t_c = straight_contact_time(np.subtract(x[1], x[0]), np.subtract(v[1], v[0]), D)
    assert len(log) == 1
    assert_close(snap.velocity, [[-u, 0, 0], [u, 0, 0]], u, "velocities")
    assert_time(log["time"][0], t_c)


@pytest.mark.parametrize("beta", [1.0, 0.0, -1.0])
@pytest.mark.parametrize("e", [1.0, 0.7])
def test_oblique_unequal_spheres(e, beta):
    """A 100 um, 1000 kg/m³ sphere hits a 60 um, 8000 kg/m³ one moving across its path, in 3D (impact parameter
    0.45 sigma in y and 0.3 sigma in z): contact time by the closed form; velocities and spins by the solver."""
    d = np.array([100e-6, 60e-6])
    rho = np.array([1000.0, 8000.0])
    sigma = 0.5 * d.sum()
    x = np.array([[0.0, 0.0, 0.0], [2.5 * sigma, 0.45 * sigma, 0.3 * sigma]])
    v = np.array([[0.2, 0.01, 0.0], [-0.05, 0.0, 0.03]])
    t_c = straight_contact_time(x[1] - x[0], v[1] - v[0], sigma)
    assert math.isfinite(t_c)
    log, snap = run_pair(ballistic(restitution=e, tangential_restitution=beta), x, v, d, rho, t_end=2 * t_c)
    assert len(log) == 1
    assert_time(log["time"][0], t_c)
    n = (x[1] + v[1] * t_c) - (x[0] + v[0] * t_c)
    m, _ = masses(d, rho)
    z = np.zeros(3)
    v1, v2, w1, w2 = expected_collision(m[0], m[1], d[0] / 2, d[1] / 2, v[0], v[1], z, z, n, e, beta)
    scale = 0.2
    assert_close(snap.velocity, [v1, v2], scale, "velocities")
    assert_close(snap.angular_velocity * (d[:, None] / 2), np.array([w1, w2]) * (d[:, None] / 2), scale,
                 "spins (as r omega)")


@pytest.mark.parametrize("miss", [-1e-6, -1e-8, 1e-8, 1e-6])
def test_grazing(miss):
    """Impact parameter b = sigma (1 + miss): collides for miss < 0 (normal approach speed u sqrt(1 - (b/sigma)²)
    = 1.4e-3 u or 1.4e-4 u), passes untouched for miss > 0 (closest gap miss * sigma)."""
    u = 0.1
    b = D * (1.0 + miss)
    x = np.array([[0.0, 0.0, 0.0], [4 * D, b, 0.0]])
    v = np.array([[u, 0.0, 0.0], [0.0, 0.0, 0.0]])
    t_end = 8 * D / u
    log, snap = run_pair(ballistic(tangential_restitution=-1.0), x, v, t_end=t_end)
    if miss > 0:
        assert len(log) == 0, f"b = sigma (1 + {miss:g}) must miss; engine logged {log.tolist()}"
        assert_close(snap.velocity, v, u, "untouched velocities")
        return
    t_c = (4 * D - math.sqrt(D * D - b * b)) / u
    assert len(log) == 1, f"b = sigma (1 {miss:+g}) must collide once; engine logged {log.tolist()}"
    n = np.array([math.sqrt(D * D - b * b), b, 0.0])
    m, _ = masses([D, D], [RHO, RHO])
    z = np.zeros(3)
    v1, v2, _, _ = expected_collision(m[0], m[1], D / 2, D / 2, v[0], v[1], z, z, n, 1.0, -1.0)
    assert_close(snap.velocity, [v1, v2], u, "grazing velocities")
    assert_time(log["time"][0], t_c)


def test_inelastic_threshold_makes_slow_collisions_elastic():
    """e = 0.5 but a normal approach speed of 5e-8 m/s (below Params.inelastic_threshold = 1e-7 m/s): elastic."""
    u = 2.5e-8
    x = [[0.0, 0.0, 0.0], [D * (1 + 1e-6), 0.0, 0.0]]
    v = [[u, 0.0, 0.0], [-u, 0.0, 0.0]]
    t_c = 1e-6 * D / (2 * u)
    log, snap = run_pair(ballistic(restitution=0.5), x, v, t_end=1.5 * t_c)
    assert len(log) == 1
    assert_close(snap.velocity, [[-u, 0, 0], [u, 0, 0]], u, "elastic below the threshold")
    assert_time(log["time"][0], t_c)


# ------------------------------------------------------------------ periodic boundaries
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["x-lateral", "y-vertical", "z-lateral"])
def test_across_periodic_boundary(axis):
    """Period L = 1 mm: sphere 1 near the upper face moving +axis, sphere 2 near the lower face moving -axis: they
    meet through the boundary (centres 1.7 sigma apart through it, 0.3 sigma off-centre): closed form with the image
    shift.
    Positions are given outside [0, L) on purpose (the engine wraps them for collisions only); the snapshot keeps
    them unwrapped: x(t) = x0 + v t."""
    L = 1e-3
    u = 0.1
    x = np.zeros((2, 3))
    v = np.zeros((2, 3))
    x[0, axis] = L - 0.8 * D + 3 * L          # an image three periods up
    x[1, axis] = 0.9 * D - 2 * L              # an image two periods down
    x[1, (axis + 1) % 3] = 0.3 * D            # off-centre: an oblique contact
    v[0, axis] = u
    v[1, axis] = -u
    shift = np.zeros(3)
    shift[axis] = 6 * L                       # the image of sphere 2 just above sphere 1 (1.7 sigma away)
    dx = x[1] + shift - x[0]
    t_c = straight_contact_time(dx, v[1] - v[0], D)
    assert math.isfinite(t_c)
    params = ballistic(lateral_period=L, vertical_period=L)
    log, snap = run_pair(params, x, v, t_end=2 * t_c)
    assert len(log) == 1
    assert_time(log["time"][0], t_c)
    n = dx + (v[1] - v[0]) * t_c
    m, _ = masses([D, D], [RHO, RHO])
    z = np.zeros(3)
    v1, v2, w1, w2 = expected_collision(m[0], m[1], D / 2, D / 2, v[0], v[1], z, z, n, 1.0, 1.0)
    assert_close(snap.velocity, [v1, v2], u, "velocities")
    assert_close(snap.angular_velocity * D / 2, np.array([w1, w2]) * D / 2, u, "spins (as r omega)")
    # unwrapped positions: straight lines before and after the collision
    x_c = x + v * t_c
    want = x_c + np.array([v1, v2]) * t_c
    assert np.max(np.abs(snap.position - want)) <= 1e-9 * D, "snapshot positions are not the unwrapped lines"


def test_lateral_period_only_is_not_vertical():
    """With only the lateral period set, two spheres one vertical period apart do not see each other."""
    L = 1e-3
    x = [[0.0, 0.0, 0.0], [0.0, L - 0.5 * D, 0.0]]
    v = [[0.0, -0.1, 0.0], [0.0, 0.1, 0.0]]
    log, _ = run_pair(ballistic(lateral_period=L), x, v, t_end=2e-3)
    assert len(log) == 0


# ------------------------------------------------------------------ spinning spheres, beta
def _periodic_contact(dx, dv, sigma, L, t_min=0.0):
    """Earliest approaching contact over the images dx + k L (|k_c| <= 3): closed form per image."""
    best = math.inf
    for kx in range(-3, 4):
        for ky in range(-3, 4):
            for kz in range(-3, 4):
                t = straight_contact_time(dx + L * np.array([kx, ky, kz]), dv, sigma)
                if t_min < t < best:
                    best = t
    return best


@pytest.mark.parametrize("beta", [1.0, 0.0, -1.0])
def test_spinning_spheres_recollide_across_boundary(beta):
    """Two unequal spheres in a fully periodic box: a first oblique impact (no spin before) sets both spinning
    (unless beta = -1); they fly apart, and meet again through the periodic boundary, now spinning. Both contact
    times from the closed form over the images; after each collision the velocities and spins equal the solver's,
    and the tangential contact-point velocity is -beta times its value before (normal: -e times)."""
    d = np.array([100e-6, 80e-6])
    rho = np.array([1000.0, 2500.0])
    sigma = 0.5 * d.sum()
    L = 4.2 * d.max()
    # nearly head-on along x (offsets 0.1 and 0.05 sigma): after the impact the pair separates mostly along x and
    # meets again through the boundary after about 1.5 ms
    x = np.array([[0.1 * L, 0.2 * L, 0.3 * L], [0.1 * L + 1.5 * sigma, 0.2 * L + 0.1 * sigma, 0.3 * L + 0.05 * sigma]])
    v = np.array([[0.13, 0.011, -0.007], [-0.05, 0.001, 0.003]])
    m, inertia = masses(d, rho)
    r = d / 2
    z = np.zeros(3)
    t1 = _periodic_contact(x[1] - x[0], v[1] - v[0], sigma, L)
    assert t1 < 1e-3
    n1 = (x[1] - x[0]) + (v[1] - v[0]) * t1
    n1 -= L * np.round(n1 / L)
    v1a, v2a, w1a, w2a = expected_collision(m[0], m[1], r[0], r[1], v[0], v[1], z, z, n1, 1.0, beta)
    xc1 = x + v * t1
    t2 = _periodic_contact(xc1[1] - xc1[0], v2a - v1a, sigma, L, t_min=1e-15) + t1
    assert t2 < 5e-3, "the configuration must recollide soon"
    xc2 = xc1 + np.array([v1a, v2a]) * (t2 - t1)
    n2 = xc2[1] - xc2[0]
    n2 -= L * np.round(n2 / L)
    assert abs(np.linalg.norm(n2) - sigma) < 1e-12 * sigma
    n2 /= np.linalg.norm(n2)
    if beta != -1.0:
        assert np.linalg.norm(w1a) > 1.0, "the spheres must be spinning before the second impact"
    v1b, v2b, w1b, w2b = expected_collision(m[0], m[1], r[0], r[1], v1a, v2a, w1a, w2a, n2, 1.0, beta)
    params = ballistic(tangential_restitution=beta, lateral_period=L, vertical_period=L)
    sim = Simulation.from_arrays(params, x, v, d, rho)
    sim.advance(0.5 * (t1 + t2))
    log1 = sim.collision_log()
    s1 = sim.snapshot()
    t3 = t2 + 1e-3 * (t2 - t1)
    sim.advance(t3)
    log2 = sim.collision_log()
    s2 = sim.snapshot()
    assert len(log1) == 1 and len(log2) == 2, f"logs {log1.tolist()} / {log2.tolist()}"
    assert_time(log1["time"][0], t1, "first contact")
    assert_time(log2["time"][1], t2, "second contact")
    scale = 0.15
    assert_close(s1.velocity, [v1a, v2a], scale, "velocities after the first impact")
    assert_close(s1.angular_velocity * r[:, None], np.array([w1a, w2a]) * r[:, None], scale, "spins after the first")
    assert_close(s2.velocity, [v1b, v2b], scale, "velocities after the second impact")
    assert_close(s2.angular_velocity * r[:, None], np.array([w1b, w2b]) * r[:, None], scale,
                 "spins after the second")
    # contact-point velocity at the second impact, before and after, from the engine's own velocities and spins

    def contact_velocity(vel, w):
        return (vel[0] + np.cross(w[0], r[0] * n2)) - (vel[1] + np.cross(w[1], -r[1] * n2))

    g_before = contact_velocity(s1.velocity, s1.angular_velocity)
    g_after = contact_velocity(s2.velocity, s2.angular_velocity)
    gn_b, gn_a = g_before @ n2, g_after @ n2
    gt_b, gt_a = g_before - gn_b * n2, g_after - gn_a * n2
    assert gn_b > 0
    assert abs(gn_a + gn_b) <= RTOL_VEL * scale, f"normal contact velocity {gn_b} -> {gn_a}, expected {-gn_b}"
    assert np.max(np.abs(gt_a + beta * gt_b)) <= RTOL_VEL * scale, (
        f"tangential contact velocity {gt_b.tolist()} -> {gt_a.tolist()}, expected -beta times it (beta = {beta})")


# ------------------------------------------------------------------ drag on
def exp_path(x0, v0, a, tau, t):
    """Paper eq. 2 with the fluid velocity and f fixed: position and velocity at time t (s)."""
    decay = math.exp(-t / tau)
    return x0 + a * t + (v0 - a) * tau * (1.0 - decay), a + (v0 - a) * decay


def test_stokes_pair_in_still_fluid():
    """Stokes drag, no gravity, still fluid (mean_flow = 0), unequal spheres (tau 4.7 ms and 30 ms) approaching
    obliquely and slowing down: the contact time is the root of |x_2(t) - x_1(t)| = sigma on the exponential paths
    (brentq, 1e-15); post-collision state from the solver; afterwards both relax again along exponentials."""
    rho_f, nu = 1.205, 14.93e-6
    mu = rho_f * nu
    d = np.array([40e-6, 100e-6])
    rho = np.array([1600.0, 1000.0])
    tau = rho * d * d / (18 * mu)
    sigma = 0.5 * d.sum()
    x = np.array([[0.0, 0.0, 0.0], [3.0 * sigma, 0.4 * sigma, -0.2 * sigma]])
    v = np.array([[0.12, 0.0, 0.0], [-0.03, 0.0, 0.0]])
    zero = np.zeros(3)

    def gap(t):
        p1, _ = exp_path(x[0], v[0], zero, tau[0], t)
        p2, _ = exp_path(x[1], v[1], zero, tau[1], t)
        return np.linalg.norm(p2 - p1) - sigma

    ts = np.linspace(0, 0.05, 20001)
    g = np.array([gap(t) for t in ts])
    k = int(np.argmax(g <= 0))
    assert k > 0, "the pair must touch"
    t_c = brentq(gap, ts[k - 1], ts[k], xtol=1e-20, rtol=1e-15)
    params = Params(drag="stokes", turbulence=False, gravity=0.0, mean_flow=0.0, collisions=True,
                    record_collisions=True, stations=(), lag_window=0.0)
    t_end = t_c + 0.01
    sim = Simulation.from_arrays(params, x, v, d, rho)
    sim.advance(t_end)
    log = sim.collision_log()
    snap = sim.snapshot()
    assert len(log) == 1
    assert_time(log["time"][0], t_c)
    p1, u1 = exp_path(x[0], v[0], zero, tau[0], t_c)
    p2, u2 = exp_path(x[1], v[1], zero, tau[1], t_c)
    m, _ = masses(d, rho)
    v1, v2, w1, w2 = expected_collision(m[0], m[1], d[0] / 2, d[1] / 2, u1, u2, zero, zero, p2 - p1, 1.0, 1.0)
    q1, s1 = exp_path(p1, v1, zero, tau[0], t_end - t_c)
    q2, s2 = exp_path(p2, v2, zero, tau[1], t_end - t_c)
    assert_close(snap.velocity, [s1, s2], 0.12, "velocities 10 ms after the collision")
    assert np.max(np.abs(snap.position - [q1, q2])) <= 1e-8 * sigma, "positions 10 ms after the collision"
    assert_close(snap.angular_velocity * d[:, None] / 2, np.array([w1, w2]) * d[:, None] / 2, 0.12,
                 "spins (the fluid exerts no torque)")


def test_schiller_naumann_drag_factor_renewed_at_the_collision():
    """Schiller-Naumann drag with gravity and the mean flow, turbulence off, the paper's refresh (only at eddy changes
    and collisions): f is set from the slip at t = 0 and held until the collision, where it is evaluated again from
    each sphere's new slip. Both the
    contact time (brentq on the exponential paths) and the state 5 ms later are checked against that rule."""
    rho_f, nu, g, V = 1.205, 14.93e-6, 9.81, 6.55
    mu = rho_f * nu
    d = np.array([87e-6, 87e-6])
    rho = np.array([2500.0, 1000.0])
    sigma = d[0]
    uf = np.array([0.0, V, 0.0])
    x = np.array([[0.0, 0.5, 0.0], [0.3 * sigma, 0.5 + 4 * sigma, 0.0]])
    v = np.array([[0.0, V + 0.8, 0.0], [0.0, V - 0.6, 0.0]])

    def drag(vel, i):
        re = np.linalg.norm(uf - vel) * d[i] / nu
        f = 1.0 + 0.15 * re ** 0.687
        tau = rho[i] * d[i] ** 2 / (18 * mu * f)
        return tau, uf - np.array([0.0, g * (1 - rho_f / rho[i]) * tau, 0.0])

    paths = [drag(v[i], i) for i in range(2)]

    def gap(t):
        p = [exp_path(x[i], v[i], paths[i][1], paths[i][0], t)[0] for i in range(2)]
        return np.linalg.norm(p[1] - p[0]) - sigma

    ts = np.linspace(0, 0.01, 10001)
    gs = np.array([gap(t) for t in ts])
    k = int(np.argmax(gs <= 0))
    assert k > 0
    t_c = brentq(gap, ts[k - 1], ts[k], xtol=1e-20, rtol=1e-15)
    params = Params(drag="schiller-naumann", turbulence=False, collisions=True, record_collisions=True,
                    stations=(), lag_window=0.0, drag_refresh="eddies-and-collisions")
    t_end = t_c + 5e-3
    sim = Simulation.from_arrays(params, x, v, d, rho)
    sim.advance(t_end)
    log = sim.collision_log()
    snap = sim.snapshot()
    assert len(log) == 1
    assert_time(log["time"][0], t_c)
    state = [exp_path(x[i], v[i], paths[i][1], paths[i][0], t_c) for i in range(2)]
    m, _ = masses(d, rho)
    zero = np.zeros(3)
    v1, v2, _, _ = expected_collision(m[0], m[1], d[0] / 2, d[1] / 2, state[0][1], state[1][1], zero, zero,
                                      state[1][0] - state[0][0], 1.0, 1.0)
    after = []
    for i, vel in enumerate((v1, v2)):
        tau, a = drag(vel, i)
        after.append(exp_path(state[i][0], vel, a, tau, t_end - t_c))
    assert_close(snap.velocity, [after[0][1], after[1][1]], 1.0, "velocities 5 ms after the collision")
    assert np.max(np.abs(snap.position - [after[0][0], after[1][0]])) <= 1e-8 * sigma, "positions after 5 ms"


# ------------------------------------------------------------------ e = 0 and pressed pairs
@pytest.mark.parametrize("mass_ratio", [1.0, 3.0])
def test_perfectly_inelastic_head_on_sticks_once(mass_ratio):
    """e = 0, beta = -1, head-on at 0.1 m/s (approach speed far above Params.inelastic_threshold): the textbook
    perfectly inelastic collision, both leave with the centre-of-mass velocity (to 1e-12 of the speed: the engine
    leaves the pair receding by a few ulps so that the contact is not found again); exactly one collision."""
    u = 0.1
    rho = np.array([RHO, RHO * mass_ratio])
    x = [[0.0, 0.0, 0.0], [2 * D, 0.0, 0.0]]
    v = [[u, 0.0, 0.0], [-u, 0.0, 0.0]]
    m, _ = masses(np.full(2, D), rho)
    v_cm = (m[0] * u - m[1] * u) / (m[0] + m[1])
    log, snap = run_pair(ballistic(restitution=0.0, tangential_restitution=-1.0), x, v, t_end=0.02, rho=rho)
    assert len(log) == 1, f"log {log.tolist()}"
    assert np.allclose(snap.velocity, [[v_cm, 0, 0], [v_cm, 0, 0]], rtol=0, atol=1e-12 * u)
    assert snap.velocity[1, 0] - snap.velocity[0, 0] >= 0.0, "the pair must not approach after the collision"


def test_pressed_pair_touches_again_after_the_contact_duration():
    """Two touching spheres one above the other, Stokes drag, no turbulence, the upper one twice as dense: the lighter
    lower one relaxes to the upward flow faster, so drag presses the pair together. With Params.contact_duration t_c
    each collision sends the pair apart at A t_c / 2 (A its relative acceleration towards each other), and under a
    constant A it touches again after 2 w / A = t_c. A changes over t_c only by the relaxation of the velocities,
    t_c / tau ~ 1e-3 here (tau = 23 and 47 ms), so the intervals equal t_c to 1 %."""
    d = 87e-6
    t_c = 2e-5
    x = [[0.0, 0.5, 0.0], [0.0, 0.5 + d, 0.0]]
    v = [[0.0, 6.0, 0.0], [0.0, 6.0, 0.0]]
    params = Params(drag="stokes", turbulence=False, collisions=True, record_collisions=True, stations=(),
                    lag_window=0.0, sample_interval=1e-3, contact_duration=t_c)
    log, snap = run_pair(params, x, v, t_end=1e-3, d=np.full(2, d), rho=np.array([1000.0, 2000.0]))
    gaps = np.diff(log["time"])[1:]
    assert len(log) >= 45, f"{len(log)} collisions in 1 ms"
    assert np.all(np.abs(gaps / t_c - 1.0) < 0.01), f"intervals / t_c: {np.round(gaps / t_c, 4).tolist()}"


def test_contact_duration_does_not_act_on_a_pair_that_drag_only_slows():
    """Two 1 um spheres (tau = 3 us, below contact_duration / 2) meet head-on at +-1 m/s in still fluid, Stokes drag,
    no gravity: after the elastic impulse the drag only slows their separation, nothing presses them together, so the
    default contact_duration must not change the collision. Reference: the same run with contact_duration = 0
    (pure hard spheres); the velocities after the collision must be identical to the last bit."""
    d = 1e-6
    x = [[0.0, 0.5, 0.0], [2.0e-6, 0.5, 0.0]]
    v = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]
    runs = []
    for t_c in (1e-5, 0.0):
        params = Params(drag="stokes", turbulence=False, gravity=0.0, mean_flow=0.0, collisions=True,
                        record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3,
                        tangential_restitution=-1.0, contact_duration=t_c)
        sim = Simulation.from_arrays(params, np.array(x), np.array(v), np.full(2, d), np.full(2, 1000.0))
        sim.advance(2e-6)     # contact after 0.56 us (the gap of 1 um closes as 2 tau (1 - exp(-t/tau)))
        runs.append((sim.collision_log(), sim.snapshot().velocity, sim.counters))
    (log_on, vel_on, counters), (log_off, vel_off, _) = runs
    assert len(log_off) == 1 and len(log_on) == 1
    assert counters["pressed_separations"] == 0
    assert np.array_equal(vel_on, vel_off), f"{vel_on.tolist()} against {vel_off.tolist()}"
