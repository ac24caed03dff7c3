"""Pair kernels: the contact time of two spheres along their exact trajectories, and the rough-sphere impulse.

Contact time. With Dx(t) = x_j(t) - x_i(t) (minimum periodic image) and sigma = r_i + r_j, the overlap function
f(t) = |Dx|² - sigma² has f'' = 2 (|Dv|² + Dx . Da), and over a window every term is bounded: each particle's
velocity is a + B e^(-h/tau), B its slip v - a at the window's start and h the time since, so with Dc = a_j - a_i
(the terminal velocities' difference) |Dv| <= |Dc| + |B_i| + |B_j| and |Da| <= |B_i|/tau_i + |B_j|/tau_j. Two
particles that see the same fluid velocity and met it together (coherent eddies) have nearly equal slips, and then
the bounds of the relative motion itself are far tighter: writing B_j e_j - B_i e_i = (B_j - B_i) e_j + B_i (e_j - e_i)
with e = e^(-h/tau), and since |e_j - e_i| <= min(1, |ln(tau_j/tau_i)|/e) and |e_j/tau_j - e_i/tau_i| <=
|1/tau_j - 1/tau_i| for every h >= 0 (the derivatives in tau are at most 1/(e tau) and 1/tau²),
|Dv| <= |Dc| + |B_j - B_i| + |B_i| min(1, |ln(tau_j/tau_i)|/e) and |Da| <= |B_j - B_i|/tau_j + |B_i| |1/tau_j - 1/tau_i|
(or the same with i and j exchanged). For pairs that see the same fluid velocity (one cell of coherent eddies) the
search takes the smaller of the two bounds of each; other pairs keep the first (their slips are unrelated).

From any time t with f > 0, the quadratic lower bound
f + f' h - F2 h²/2 (F2 = 2 max|Dx| max|Da| >= -f'', since |Dv|² >= 0) has its first root at h* = (f' + sqrt(f'² + 2 F2 f)) / F2, and f has no root before t + h*
(Bannerman, Strobl, Formella & Poeschel 2014, "Stable algorithm for event detection in event-driven particle
dynamics"). Stepping by h* (with the bound re-evaluated at each step) therefore cannot skip an earlier root;
it converges onto the first root like Newton's method from the safe side, and past a near miss it accelerates
geometrically. States that are already touching or overlapping follow the same paper's rules: approaching
(f' < 0) collides at once; receding waits until it stops receding (f' >= 0 can only turn negative after f'/F2).

Impulse (paper eqs. 4-6, the model), n the unit vector from i to j at contact, m* the reduced mass,
g = (v_i - v_j) + (r_i w_i + r_j w_j) x n the contact-point relative velocity:
    J = -(1 + e) m* (g.n) n - (1 + beta) (2/7) m* g_t
    v_i += J/m_i, v_j -= J/m_j, w_i += r_i (n x J)/I_i, w_j += r_j (n x J)/I_j,   I = (2/5) m r²
beta = +1 reverses the slip (the paper's perfectly rough spheres), -1 leaves it (smooth), 0 stops it (sticking).
"""

import math


from .jit import kernel
from .layout import (A, DIAMETER, MASS, OMEGA, P_BETA, P_INELASTIC, P_PERIODS, P_RESTITUTION, P_ROTATION, T0, TAU, UF,
                     V0, X0)
from .motion import path_weights
from .neighbours import minimum_image

# contact is declared when the gap is below GAP_TOLERANCE * sigma. Near the root the safe steps converge like
# Newton's method, so a tight tolerance costs one or two more steps; where round-off of positions (of order 1 m in
# double precision) exceeds it, the step that crosses the root sees f < 0 while approaching and stops there.
GAP_TOLERANCE = 1e-14
MAX_ITERATIONS = 100000


@kernel(_nrt=False)
def pair_state(F, i, j, t, ballistic, lateral_period, vertical_period):
    """Pieces of the overlap function of pair (i, j) at time t:
    (|Dx|², Dx.Dv, |Dv|², |Da|², |b_i|², |b_j|², E_i, E_j, |B_j - B_i|²).

    Dx = x_j - x_i (minimum image), Dv = v_j - v_i; relaxation: Da the difference of the terminal velocities, b the
    initial slips v0 - a, E the decay factors e^(-s/tau) at t and B = b E the slips at t; ballistic: Da the difference
    of the accelerations, b = 0, E = 1, B = 0. F: the state table (engine/layout.py).
    """
    wai, wbi, wci, wdi = path_weights(t - F[i, T0], F[i, TAU], ballistic)
    waj, wbj, wcj, wdj = path_weights(t - F[j, T0], F[j, TAU], ballistic)
    dx2 = 0.0
    dxdv = 0.0
    dv2 = 0.0
    da2 = 0.0
    bi2 = 0.0
    bj2 = 0.0
    db2 = 0.0
    for c in range(3):
        ai = F[i, A + c]
        aj = F[j, A + c]
        v0i = F[i, V0 + c]
        v0j = F[j, V0 + c]
        d = (F[j, X0 + c] + waj * aj + wbj * v0j) - (F[i, X0 + c] + wai * ai + wbi * v0i)
        d = minimum_image(d, vertical_period if c == 1 else lateral_period)
        dv = (wcj * aj + wdj * v0j) - (wci * ai + wdi * v0i)
        dacc = aj - ai
        dx2 += d * d
        dxdv += d * dv
        dv2 += dv * dv
        da2 += dacc * dacc
        if not ballistic:
            bi2 += (v0i - ai) ** 2
            bj2 += (v0j - aj) ** 2
            db2 += ((v0j - aj) * wdj - (v0i - ai) * wdi) ** 2
    if ballistic:
        return dx2, dxdv, dv2, da2, 0.0, 0.0, 1.0, 1.0, 0.0
    return dx2, dxdv, dv2, da2, bi2, bj2, wdi, wdj, db2


@kernel(_nrt=False)
def contact_tolerance(sigma, scale):
    """f_tol: contact is declared within f_tol of f = |Dx|² - sigma² = 0, the tolerance of GAP_TOLERANCE but never
    below the round-off of f for positions of magnitude ``scale`` (the sum of the pair's |x0| components)."""
    sigma2 = sigma * sigma
    return max(2.0 * GAP_TOLERANCE * sigma2, 2.0 * sigma * 4.0 * 2.220446049250313e-16 * scale)


@kernel(_nrt=False)
def _size_and_scale(F, i, j):
    """(sigma, scale) of pair (i, j): the contact distance and the sum of the |x0| components (contact_tolerance)."""
    sigma = 0.5 * (F[i, DIAMETER] + F[j, DIAMETER])
    scale = 0.0
    for c in range(3):
        scale += abs(F[i, X0 + c]) + abs(F[j, X0 + c])
    return sigma, scale


@kernel(_nrt=False)
def _contact_tolerance(F, i, j):
    """(sigma, sigma², f_tol) of pair (i, j): see :func:`contact_tolerance`."""
    sigma, scale = _size_and_scale(F, i, j)
    return sigma, sigma * sigma, contact_tolerance(sigma, scale)


@kernel(_nrt=False)
def straight_root(dx2, dxdv, dv2, sigma, scale):
    """The first contact along a straight relative path Dx + Dv y (|Dx|² = dx2, Dx.Dv = dxdv, |Dv|² = dv2), as
    the path parameter y: the smaller root of |Dx + Dv y|² = sigma² in the stable form
    y* = (|Dx|² - sigma²) / (-Dx.Dv + sqrt((Dx.Dv)² - |Dv|² (|Dx|² - sigma²))); 0 for a pair touching (within
    :func:`contact_tolerance`, ``scale`` as there) and approaching; inf for a pair that is not approaching or whose
    line passes further than sigma."""
    if not dxdv < 0.0:
        return math.inf        # receding or at rest relative to each other: a straight path never closes in
    f = dx2 - sigma * sigma
    if f <= contact_tolerance(sigma, scale):
        return 0.0             # touching and approaching: contact now
    disc = dxdv * dxdv - dv2 * f
    if disc < 0.0:
        return math.inf        # the line passes further than sigma
    return f / (math.sqrt(disc) - dxdv)


@kernel(_nrt=False)
def contact_time(F, i, j, t_start, t_end, ballistic, lateral_period, vertical_period):
    """First time in [t_start, t_end) at which spheres i and j come into contact while approaching; inf if none.

    F: the state table (engine/layout.py); periods 0 for open dimensions.
    Returns (time, iterations). A pair already touching or overlapping and approaching at t_start returns t_start.
    iterations = -1: the search stopped after MAX_ITERATIONS steps at the returned time, before which there is no
    contact; it must be resumed from there (the collision engine queues it as a re-check event).
    """
    sigma, sigma2, f_tol = _contact_tolerance(F, i, j)
    ti = F[i, TAU]
    tj = F[j, TAU]
    # pairs that see the same fluid velocity (one cell of coherent eddies) take the bounds of their relative motion as
    # well (see the module docstring); the terms that depend on the two time constants only
    shared = (not ballistic and F[i, UF] == F[j, UF] and F[i, UF + 1] == F[j, UF + 1]
              and F[i, UF + 2] == F[j, UF + 2])
    inv_gap = abs(1.0 / tj - 1.0 / ti) if shared else 0.0
    e_gap = min(1.0, abs(math.log(tj / ti)) / math.e) if shared and ti != tj else 0.0
    t = t_start
    for it in range(MAX_ITERATIONS):
        dx2, dxdv, dv2, da2, bi2, bj2, ei, ej, db2 = pair_state(F, i, j, t, ballistic, lateral_period,
                                                                vertical_period)
        f = dx2 - sigma2
        fp = 2.0 * dxdv
        remaining = t_end - t
        # bound on |f''| from t to t_end
        if ballistic:
            vb = math.sqrt(dv2) + math.sqrt(da2) * remaining
            ab = math.sqrt(da2)
        else:
            bi = math.sqrt(bi2) * ei
            bj = math.sqrt(bj2) * ej
            vb = math.sqrt(da2) + bi + bj
            ab = bi / ti + bj / tj
            if shared:
                db = math.sqrt(db2)
                vb = min(vb, math.sqrt(da2) + db + min(bi, bj) * e_gap)
                ab = min(ab, db / tj + bi * inv_gap, db / ti + bj * inv_gap)
        xb = math.sqrt(dx2) + vb * remaining
        # f'' = 2 (|Dv|² + Dx.Da) >= -2 |Dx| |Da| >= -F2: only the negative side limits a safe step
        f2 = 2.0 * xb * ab
        if f <= f_tol and fp < 0.0:
            # touching (within tolerance) and approaching: contact now, or after the last Newton step on the way
            if f > 0.0 and t > t_start:
                t += f / -fp
            return t, it
        if f > 0.0:
            # apart: no root before the first root of the lower bound f + f' h - F2 h²/2
            if f2 > 0.0:
                root = math.sqrt(fp * fp + 2.0 * f2 * f)
                # (f' + root) / F2, written without the cancellation of f' + root when f' < 0 (approaching)
                h = (fp + root) / f2 if fp >= 0.0 else 2.0 * f / (root - fp)
            elif fp < 0.0:
                h = f / -fp
            else:
                return math.inf, it
        else:
            # touching or overlapping, not approaching: f' >= f'(t) - F2 h stays >= 0 for h <= f'/F2, and the pair
            # can only come back into contact after 2 f'/F2 (the lower bound of f returns to 0). A pair at rest
            # relative to each other moves on by a tiny floor step, over which the overlap can grow by at most
            # F2 h²/2 (far below round-off).
            h = 2.0 * fp / f2 if f2 > 0.0 else math.inf
            h = max(h, 1e-9 * remaining + 1e-300)
        if not h < remaining:
            return math.inf, it
        # a step below the clock's round-off would not move t
        t += max(h, 4.0 * 2.220446049250313e-16 * abs(t))
    return t, -1   # not decided within MAX_ITERATIONS: no contact before t; the caller resumes the search there


@kernel(_nrt=False)
def relative_motion_is_straight(F, i, j, ballistic):
    """Whether the relative path of i and j is a straight line in some time variable: the same acceleration
    (ballistic), or the same tau and the same terminal velocity (relaxation: then Dx(t) = Dx + Dv tau (1 - e^(-s/tau)))."""
    if not ballistic and F[i, TAU] != F[j, TAU]:
        return False
    return F[i, A] == F[j, A] and F[i, A + 1] == F[j, A + 1] and F[i, A + 2] == F[j, A + 2]


@kernel(_nrt=False)
def straight_contact_time(F, i, j, t_start, t_end, ballistic, lateral_period, vertical_period):
    """contact_time for a pair whose relative motion is straight (see :func:`relative_motion_is_straight`), in closed
    form: with Dx, Dv at t_start, |Dx + Dv y|² = sigma² is a quadratic in y, its smaller root y* is taken in the stable
    form y* = (|Dx|² - sigma²) / (-Dx.Dv + sqrt((Dx.Dv)² - |Dv|² (|Dx|² - sigma²))), and the time follows from y:
    h = y (ballistic) or h = -tau ln(1 - y/tau) (relaxation; no contact where y* >= tau, the path's whole length).
    Touching pairs follow contact_time's rules (a straight relative path that is not approaching never returns).
    Returns (time, 0) like contact_time.
    """
    dx2, dxdv, dv2, _, _, _, _, _, _ = pair_state(F, i, j, t_start, ballistic, lateral_period, vertical_period)
    if not dxdv < 0.0:
        return math.inf, 0     # not approaching (tested first: the pair's size is then not needed)
    sigma, scale = _size_and_scale(F, i, j)
    y = straight_root(dx2, dxdv, dv2, sigma, scale)
    if y == 0.0:
        return t_start, 0
    if y == math.inf:
        return math.inf, 0
    if ballistic:
        h = y
    else:
        ti = F[i, TAU]
        if not y < ti:
            return math.inf, 0
        h = -ti * math.log1p(-y / ti)
    t = t_start + h
    if not t < t_end:
        return math.inf, 0
    return t, 0


@kernel(_nrt=False)
def predict_contact(F, i, j, t_start, t_end, ballistic, lateral_period, vertical_period, closed_form):
    """The first contact of i and j in [t_start, t_end) (see contact_time): in closed form where the relative motion
    is straight and ``closed_form`` is on (Params.contact_solver = "auto"), by the safe root search otherwise."""
    if closed_form and relative_motion_is_straight(F, i, j, ballistic):
        return straight_contact_time(F, i, j, t_start, t_end, ballistic, lateral_period, vertical_period)
    return contact_time(F, i, j, t_start, t_end, ballistic, lateral_period, vertical_period)


@kernel()
def _line_of_centres(F, i, j, lateral_period, vertical_period):
    """The unit vector from i to j (minimum image), both based at the same time."""
    d0 = minimum_image(F[j, X0] - F[i, X0], lateral_period)
    d1 = minimum_image(F[j, X0 + 1] - F[i, X0 + 1], vertical_period)
    d2 = minimum_image(F[j, X0 + 2] - F[i, X0 + 2], lateral_period)
    return unit_vector(d0, d1, d2)


@kernel(_nrt=False)
def unit_vector(d0, d1, d2):
    """d / |d|."""
    norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / norm, d1 / norm, d2 / norm


@kernel(_nrt=False)
def contact_slip(F, i, j, n0, n1, n2):
    """(g0, g1, g2, g.n): the contact-point relative velocity g = (v_i - v_j) + (r_i w_i + r_j w_j) x n of pair
    (i, j) with unit normal n from i to j (velocities and spins of F, as at the contact), and its normal component,
    > 0 where the pair approaches: what :func:`resolve` acts on, for a driver that must predict a touching pair
    exactly as resolve will treat it."""
    ri = 0.5 * F[i, DIAMETER]
    rj = 0.5 * F[j, DIAMETER]
    wx = ri * F[i, OMEGA] + rj * F[j, OMEGA]
    wy = ri * F[i, OMEGA + 1] + rj * F[j, OMEGA + 1]
    wz = ri * F[i, OMEGA + 2] + rj * F[j, OMEGA + 2]
    g0 = F[i, V0] - F[j, V0] + (wy * n2 - wz * n1)
    g1 = F[i, V0 + 1] - F[j, V0 + 1] + (wz * n0 - wx * n2)
    g2 = F[i, V0 + 2] - F[j, V0 + 2] + (wx * n1 - wy * n0)
    # normal approach speed of the centres (rotation does not move the centres along n)
    return g0, g1, g2, g0 * n0 + g1 * n1 + g2 * n2


@kernel(_nrt=False)
def resolve(F, i, j, P):
    """Apply the collision impulse to pair (i, j), both re-based at the contact time. Returns the normal approach
    speed g.n.

    A pair that is not approaching (g.n <= 0) is left unchanged and the (non-positive) value is returned.
    """
    n0, n1, n2 = _line_of_centres(F, i, j, P[P_PERIODS], P[P_PERIODS + 1])
    ri = 0.5 * F[i, DIAMETER]
    rj = 0.5 * F[j, DIAMETER]
    mi = F[i, MASS]
    mj = F[j, MASS]
    g0, g1, g2, gn = contact_slip(F, i, j, n0, n1, n2)
    if not gn > 0.0:
        return gn
    e = P[P_RESTITUTION] if gn > P[P_INELASTIC] else 1.0
    beta = P[P_BETA]
    rotation = P[P_ROTATION] != 0.0
    mstar = mi * mj / (mi + mj)
    gt0 = g0 - gn * n0
    gt1 = g1 - gn * n1
    gt2 = g2 - gn * n2
    cn = -(1.0 + e) * mstar * gn
    ct = -(1.0 + beta) * (2.0 / 7.0) * mstar if rotation else 0.0
    j0 = cn * n0 + ct * gt0
    j1 = cn * n1 + ct * gt1
    j2 = cn * n2 + ct * gt2
    F[i, V0] += j0 / mi
    F[i, V0 + 1] += j1 / mi
    F[i, V0 + 2] += j2 / mi
    F[j, V0] -= j0 / mj
    F[j, V0 + 1] -= j1 / mj
    F[j, V0 + 2] -= j2 / mj
    # the pair must leave receding in the stored numbers: where e gn is below the round-off of the velocities
    # (e = 0, or an elastic bounce at a round-off-level approach speed), the new g.n could still be >= 0 and the
    # same contact would be found again at once, without end. Raise the separation speed to a few ulps instead.
    floor = 64.0 * 2.220446049250313e-16 * (abs(F[i, V0]) + abs(F[i, V0 + 1]) + abs(F[i, V0 + 2])
                                           + abs(F[j, V0]) + abs(F[j, V0 + 1]) + abs(F[j, V0 + 2])
                                           + abs(F[i, A]) + abs(F[i, A + 1]) + abs(F[i, A + 2])
                                           + abs(F[j, A]) + abs(F[j, A + 1]) + abs(F[j, A + 2]))
    after = ((F[i, V0] - F[j, V0]) * n0 + (F[i, V0 + 1] - F[j, V0 + 1]) * n1
             + (F[i, V0 + 2] - F[j, V0 + 2]) * n2)
    if after > -floor:
        extra = (after + floor) * mstar
        F[i, V0] -= extra * n0 / mi
        F[i, V0 + 1] -= extra * n1 / mi
        F[i, V0 + 2] -= extra * n2 / mi
        F[j, V0] += extra * n0 / mj
        F[j, V0 + 1] += extra * n1 / mj
        F[j, V0 + 2] += extra * n2 / mj
    if rotation:
        # n x J
        c0 = n1 * j2 - n2 * j1
        c1 = n2 * j0 - n0 * j2
        c2 = n0 * j1 - n1 * j0
        ii = 0.4 * mi * ri * ri
        ij = 0.4 * mj * rj * rj
        F[i, OMEGA] += ri * c0 / ii
        F[i, OMEGA + 1] += ri * c1 / ii
        F[i, OMEGA + 2] += ri * c2 / ii
        F[j, OMEGA] += rj * c0 / ij
        F[j, OMEGA + 1] += rj * c1 / ij
        F[j, OMEGA + 2] += rj * c2 / ij
    return gn


@kernel(_nrt=False)
def separate_pressed(F, i, j, t_c, ballistic, lateral_period, vertical_period):
    """After the impulse of pair (i, j) (both based at the contact time, drag set): where the pair's own accelerations
    press it together, raise its normal separation speed to A t_c / 2, so that it stays apart for about t_c
    (Params.contact_duration). Returns True where it acted.

    A is the relative normal acceleration towards each other that the pair would have without its relative normal
    velocity (both at their centre-of-mass normal velocity): the drag that merely slows a separating pair is not a
    force pressing it together. The extra impulse lies along the line of centres and is equal and opposite:
    momentum and angular momentum are unchanged; the kinetic energy rises by at most m* (A t_c)² / 8.
    """
    if not t_c > 0.0:
        return False
    n0, n1, n2 = _line_of_centres(F, i, j, lateral_period, vertical_period)
    mi = F[i, MASS]
    mj = F[j, MASS]
    mstar = mi * mj / (mi + mj)
    approach = 0.0      # (v_i - v_j) . n: > 0 approaching
    for c in range(3):
        approach += (F[i, V0 + c] - F[j, V0 + c]) * (n0 if c == 0 else (n1 if c == 1 else n2))
    press = 0.0         # (dv_i/dt - dv_j/dt) . n at zero relative normal velocity: > 0 pressed together
    for c in range(3):
        n = n0 if c == 0 else (n1 if c == 1 else n2)
        if ballistic:
            press += (F[i, A + c] - F[j, A + c]) * n
        else:
            vi = F[i, V0 + c] - mstar / mi * approach * n
            vj = F[j, V0 + c] + mstar / mj * approach * n
            press += ((F[i, A + c] - vi) / F[i, TAU] - (F[j, A + c] - vj) / F[j, TAU]) * n
    if not press > 0.0:
        return False
    wanted = 0.5 * press * t_c
    extra = wanted + approach    # the separation speed is -approach
    if not extra > 0.0:
        return False
    for c in range(3):
        n = n0 if c == 0 else (n1 if c == 1 else n2)
        F[i, V0 + c] -= mstar / mi * extra * n
        F[j, V0 + c] += mstar / mj * extra * n
    return True
