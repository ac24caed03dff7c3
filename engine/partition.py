"""Coherent eddies (Params.eddy_model = "coherent"): the eddy a particle sees is the cell of a random space-filling
partition that occupies its position, so particles in the same cell see the same fluid velocity.

The partition
    Space is cut into generations, and each generation into a lattice of boxes (its cells) that moves with the mean
    flow V (along y). A generation has a random offset (three uniforms, a fraction of a cell per axis) and one cell
    size L and lifetime T, those of the turbulence where the generation starts: L = L_I, T = T_I of engine/flow.py.
    Each cell holds one Gaussian fluctuation (sigma_lat z0, sigma_str z1, sigma_lat z2) with the generation's
    variances; z is a hash of (generation, cell index) through the counter-based generator (engine/rng.py): nothing
    is stored, and the same seed gives the same partition however the run is cut. A periodic axis of period W holds
    m = max(1, round(W / L)) cells of side W / m, and the velocity hashes the index modulo m, so the partition is
    periodic with the domain (with W <= L/2 a single cell spans the period: the box is smaller than an eddy).
    - Homogeneous turbulence: generations follow each other in time, g = floor(t / T + phi): all cells of a
      generation are born together and live exactly T.
    - Decaying turbulence: the flow is frozen, its local scales depend on the height only, and the mean flow
      carries the fluid upwards through them. A generation is the layer of heights s_g <= y/M - xi0 < s_(g+1) with
      s_g = q^(g - phi), q = 1 + C/n; the layers are fixed in the laboratory and the cells move up through them. The
      fluid crosses a layer in exactly (s_(g+1) - s_g) M / V = C M s_g / (n V) = T_I(s_g): a cell lives T_I of the
      height where it is born, and its L_I and variances are those of that height, as an eddy of the independent
      model takes them where it starts. T_I grows with the height, so the generations are geometric in height.
    phi, uniform in [0, 1) from the seed (Params.eddy_start = "stationary"; 0 for "synchronised", homogeneous only),
    is the phase of the generations: a particle's first eddy has a uniform fraction of its life left.

A particle's eddy changes exactly when it leaves its cell: through one of the six faces (into the neighbouring cell
of the same generation), through one of its layer's heights (into the generation above or below), or at the
generation's end time (homogeneous). It has left a face when its centre is one radius beyond it (it has wholly
left the cell). Without that margin a face where both cells' velocities point at it would hold a light particle
for ever: it crosses, turns back in the other cell, crosses again, ever closer (infinitely many exits in a finite
time, as a hollow-glass puff showed at once); with it each exit takes a path of at least one diameter. The price:
a particle within a radius of a face may still see the cell it came from.

Between events the trajectory is the exact relaxation x(s) = x0 + a s + (v0 - a) tau (1 - e^(-s/tau)) of
engine/motion.py, and the distance to a boundary moving at w is
g(s) = alpha + beta s + gamma (1 - e^(-s/tau)): g' = beta + (gamma/tau) e^(-s/tau) is monotone, so g has at most one
extremum and at most two roots. The first root is bracketed from that shape (a linear or closed-form bound on each
monotone piece) and refined by safeguarded Newton steps (:func:`first_crossing`); the time returned is the first at
which the particle is on or past the boundary. A collision or a drag refresh changes the path: the crossing is
found again then (engine/events.py: next_refresh). So only a crossing before the path's next refresh is searched
for: a boundary that the bound on g' puts beyond it costs no root search. For copper, whose refreshes come well
before most exits, that takes a path's exit search from about 195 ns to 35 ns.

What it keeps, and where it differs from the independent model (engine/eddies.py)
    - One-particle velocity law: the same Gaussian with the same variances: the particle's cell is drawn
      independently of its own history, each cell's normals are independent of the particle.
    - Eddy lifetime: a particle that moves with the cells (the mean flow) keeps each eddy for T_I(s_g), where the
      eddy's generation starts, as in the independent model, which keeps it for T_I at the height where it starts.
      With decaying turbulence a particle rising at V_p < V stays in a layer V / V_p longer (a few per cent for
      these particles, whose settling speed is a few per cent of V); the stationary first eddy's remaining life is
      uniform in log-height instead of in time (the first eddy only).
    - Crossing: the independent model ends an eddy after the particle has moved L_I relative to the eddy's own fluid
      (the slip u - u_p, eddy velocity included); here the particle leaves when it leaves its box, which moves with
      the mean flow only (a space-filling partition cannot move each cell with its own velocity). So a particle
      crosses cells at its velocity relative to the mean flow: a heavy particle (u_p near V - settling) through its
      settling, as there; a tracer-like one (u_p near V + u') through its own eddy velocity, which in the
      independent model never makes it cross. Crossing is part of the model: eddy_crossing must be True.
    - Two points at separation r (same time, same generation) share a cell with probability
      prod_i max(0, 1 - |r_i| / l_i) (uniform lattice offset; for a periodic axis with m >= 2 cells, r_i the
      minimum image; with m = 1 the factor is 1), and the seen velocities' correlation is that probability: 1 at
      r << L_I, 0 beyond one cell. Across a layer height (decaying) the generations differ: the probability has
      the further factor max(0, 1 - |Psi(y1) - Psi(y2)|), Psi = ln(s) / ln(q), negligible over a cell.
    - Velocity differences across a face are as large as between independent eddies, so the structure function
      grows linearly with r from 0 (real turbulence: as r² below the Kolmogorov scale): close pairs still meet
      different velocities where a face separates them.
"""

import math

import numpy as np
from numba.extending import overload

from .flow import ORIGIN_TOLERANCE, turbulence_from
from .jit import JIT_OPTIONS, kernel
from .layout import (A, CELL, CELL_HI, CELL_LO, DIAMETER, ENTRY, EXIT, GEN, GEN_END, GEN_HI, GEN_LO, P_FLOW, P_ORIGIN_X,
                     P_ORIGIN_Y, P_ORIGIN_Z, P_PART_KEY, P_PERIODS, P_PHASE, T_EDDY, TAU, UF, V0, X0)
from .rng import cell_normals, generation_offsets

NO_BOUNDARY = -1
LAYER_LOW = 6       # exit codes 0..5: the faces, 2 axis + (0 lower, 1 upper)
LAYER_HIGH = 7
GENERATION_END = 8
MAX_NEWTON = 200   # Newton steps of one crossing search (a few are needed: it converges quadratically)


@kernel()
def partition_key_of(P):
    """The partition's 64-bit key from its two exact halves in P."""
    return (np.uint64(P[P_PART_KEY]) << np.uint64(32)) | np.uint64(P[P_PART_KEY + 1])


@kernel()
def layer_log_ratio(P):
    """ln q, q = 1 + C/n: successive generations' heights above the virtual origin (decaying turbulence)."""
    return math.log1p(P[P_FLOW + 7] / P[P_FLOW + 6])


@kernel()
def generation_of(P, y_abs, t):
    """(g, ok): the generation at absolute height y_abs (m) and time t (s); ok False where the decaying
    turbulence is undefined (at or below the virtual origin)."""
    phase = P[P_PHASE]
    if P[P_FLOW] == 1.0:
        return np.int64(math.floor(t / P[P_FLOW + 10] + phase)), True
    s = y_abs / P[P_FLOW + 2] - P[P_FLOW + 5]
    if not s > ORIGIN_TOLERANCE:
        return np.int64(0), False
    return np.int64(math.floor(math.log(s) / layer_log_ratio(P) + phase)), True


@kernel()
def generation_scales(P, g):
    """Generation g: (ok, var_lat, var_str, l_x, l_y, l_z, m_x, m_y, m_z, y_lo, y_hi, t_lo, t_hi).

    l: cell sides (m); m: cells per period of each axis (0: not periodic); y_lo, y_hi: the layer's absolute heights
    (+-inf for homogeneous turbulence); t_lo, t_hi: its times (+-inf for decaying turbulence)."""
    phase = P[P_PHASE]
    inf = math.inf
    if P[P_FLOW] == 1.0:
        var_lat, var_str, k, eps, t_i = turbulence_from(P, P_FLOW, 0.0)
        y_lo = -inf
        y_hi = inf
        t_lo = (float(g) - phase) * t_i
        t_hi = (float(g) + 1.0 - phase) * t_i
    else:
        lq = layer_log_ratio(P)
        M = P[P_FLOW + 2]
        xi0 = P[P_FLOW + 5]
        s_lo = math.exp((float(g) - phase) * lq)
        s_hi = math.exp((float(g) + 1.0 - phase) * lq)
        y_lo = M * (xi0 + s_lo)
        y_hi = M * (xi0 + s_hi)
        t_lo = -inf
        t_hi = inf
        if not s_lo > ORIGIN_TOLERANCE:
            return False, 0.0, 0.0, 1.0, 1.0, 1.0, 0, 0, 0, y_lo, y_hi, t_lo, t_hi
        var_lat, var_str, k, eps, t_i = turbulence_from(P, P_FLOW, y_lo)
    if not (t_i > 0.0 and var_lat >= 0.0 and k > 0.0):
        return False, 0.0, 0.0, 1.0, 1.0, 1.0, 0, 0, 0, y_lo, y_hi, t_lo, t_hi
    length = math.sqrt(2.0 * k / 3.0) * t_i
    lx, mx = _fit(length, P[P_PERIODS])
    ly, my = _fit(length, P[P_PERIODS + 1])
    lz, mz = _fit(length, P[P_PERIODS + 2])
    return True, var_lat, var_str, lx, ly, lz, mx, my, mz, y_lo, y_hi, t_lo, t_hi


@kernel()
def _fit(length, period):
    """(side, cells per period) of one axis: length itself on an open axis (0 cells per period), else period / m with
    m = max(1, round(period / length))."""
    if not period > 0.0:
        return length, np.int64(0)
    m = max(np.int64(1), np.int64(round(period / length)))
    return period / m, m


@kernel()
def _wrap(index, m):
    """The cell index modulo the cells per period (unchanged on an open axis)."""
    if m <= 0:
        return index
    r = index % m
    return r + m if r < 0 else r


@kernel()
def cell_of(P, g, l_x, l_y, l_z, x_abs, y_abs, z_abs, t):
    """The lattice indices (unwrapped) of the cell of generation g that holds the absolute point (x, y, z) at time t:
    the lattice moves with the mean flow V along y."""
    ux, uy, uz = generation_offsets(partition_key_of(P), g)
    V = P[P_FLOW + 1]
    ix = np.int64(math.floor((x_abs - ux * l_x) / l_x))
    iy = np.int64(math.floor((y_abs - V * t - uy * l_y) / l_y))
    iz = np.int64(math.floor((z_abs - uz * l_z) / l_z))
    return ix, iy, iz


@kernel(_nrt=False)
def enter_cell(F, I, i, P, g, ix, iy, iz, entry):
    """Put particle i into the cell (ix, iy, iz) of generation g, entered through boundary ``entry``: its bounds,
    its generation's bounds and the fluid velocity it sees. False if the turbulence there is undefined."""
    (ok, var_lat, var_str, lx, ly, lz, mx, my, mz, y_lo, y_hi, t_lo, t_hi) = generation_scales(P, g)
    if not ok:
        return False
    ux, uy, uz = generation_offsets(partition_key_of(P), g)
    ox = P[P_ORIGIN_X]
    oy = P[P_ORIGIN_Y]
    oz = P[P_ORIGIN_Z]
    F[i, CELL_LO] = (ux + float(ix)) * lx - ox
    F[i, CELL_HI] = (ux + float(ix) + 1.0) * lx - ox
    F[i, CELL_LO + 1] = (uy + float(iy)) * ly - oy           # at t = 0; the lattice moves with V
    F[i, CELL_HI + 1] = (uy + float(iy) + 1.0) * ly - oy
    F[i, CELL_LO + 2] = (uz + float(iz)) * lz - oz
    F[i, CELL_HI + 2] = (uz + float(iz) + 1.0) * lz - oz
    # an axis with one cell per period has no faces: beyond them lies the same cell
    if mx == 1:
        F[i, CELL_LO] = -math.inf
        F[i, CELL_HI] = math.inf
    if my == 1:
        F[i, CELL_LO + 1] = -math.inf
        F[i, CELL_HI + 1] = math.inf
    if mz == 1:
        F[i, CELL_LO + 2] = -math.inf
        F[i, CELL_HI + 2] = math.inf
    F[i, GEN_LO] = y_lo - oy
    F[i, GEN_HI] = y_hi - oy
    F[i, GEN_END] = t_hi
    F[i, ENTRY] = float(entry)
    I[i, GEN] = g
    I[i, CELL] = ix
    I[i, CELL + 1] = iy
    I[i, CELL + 2] = iz
    z0, z1, z2 = cell_normals(partition_key_of(P), g, _wrap(ix, mx), _wrap(iy, my), _wrap(iz, mz))
    s_lat = math.sqrt(var_lat)
    F[i, UF] = s_lat * z0
    F[i, UF + 1] = P[P_FLOW + 1] + math.sqrt(var_str) * z1
    F[i, UF + 2] = s_lat * z2
    return True


@kernel(_nrt=False)
def coherent_eddy(F, I, i, t, P, first):
    """Particle i (re-based at t) meets its next cell: the one holding it at t (``first``), or the one beyond the
    boundary F[i, EXIT] whose crossing is now. False if the turbulence there is undefined."""
    ox = P[P_ORIGIN_X]
    oy = P[P_ORIGIN_Y]
    oz = P[P_ORIGIN_Z]
    x = F[i, X0] + ox
    y = F[i, X0 + 1] + oy
    z = F[i, X0 + 2] + oz
    code = np.int64(NO_BOUNDARY) if first else np.int64(F[i, EXIT])
    if code < 0 or code >= LAYER_LOW:
        if code < 0:
            g, ok = generation_of(P, y, t)
            if not ok:
                return False
            entry = np.int64(NO_BOUNDARY)
        elif code == LAYER_LOW:
            g = I[i, GEN] - 1
            entry = np.int64(LAYER_HIGH)
        elif code == LAYER_HIGH:
            g = I[i, GEN] + 1
            entry = np.int64(LAYER_LOW)
        else:
            g = I[i, GEN] + 1
            entry = np.int64(NO_BOUNDARY)
        (ok, var_lat, var_str, lx, ly, lz, mx, my, mz, y_lo, y_hi, t_lo, t_hi) = generation_scales(P, g)
        if not ok:
            return False
        ix, iy, iz = cell_of(P, g, lx, ly, lz, x, y, z, t)
        return enter_cell(F, I, i, P, g, ix, iy, iz, entry)
    axis = code // 2
    step = np.int64(1) if code % 2 == 1 else np.int64(-1)
    ix = I[i, CELL]
    iy = I[i, CELL + 1]
    iz = I[i, CELL + 2]
    if axis == 0:
        ix += step
    elif axis == 1:
        iy += step
    else:
        iz += step
    # entered through the face opposite the one left
    return enter_cell(F, I, i, P, I[i, GEN], ix, iy, iz, 2 * axis + (1 - code % 2))


@kernel()
def _g(alpha, beta, gam, tau, s):
    return alpha + beta * s + gam * (-math.expm1(-s / tau))


@kernel()
def first_crossing(alpha, beta, gam, tau, on_entry, limit):
    """The smallest s >= 0 at which g(s) = alpha + beta s + gam (1 - e^(-s/tau)) is <= 0 (inf: never, or not before
    ``limit``, another boundary's crossing), given g(0) = alpha >= 0 (the particle inside). ``on_entry``: the
    boundary the particle came in through, where a slightly negative alpha is round-off and counts as 0 (it leaves
    again only if it moves outwards). Since g' >= min(g'(0), beta), the crossing is not before alpha / -min(g'(0),
    beta): a boundary that cannot be reached before ``limit`` costs no root search.

    g' = beta + (gam/tau) e^(-s/tau) runs monotonically from d0 = beta + gam/tau to beta, so g has at most one
    extremum: the root is bracketed on a monotone piece (linear bounds from the slopes), then refined by Newton steps
    kept inside the bracket (bisection when a step leaves it). Returns the bracket's end with g <= 0."""
    if on_entry and alpha < 0.0:
        alpha = 0.0
    inf = math.inf
    if not tau < inf or gam == 0.0:
        # straight path: g = alpha + beta s
        if alpha <= 0.0 and (alpha < 0.0 or beta < 0.0):
            return 0.0
        if beta >= 0.0:
            return inf
        s = alpha / -beta
        if s > limit:
            return inf
        while alpha + beta * s > 0.0:
            s = s * (1.0 + 4e-16) + 1e-300
        return s
    d0 = beta + gam / tau
    if alpha <= 0.0:
        if alpha < 0.0 or d0 < 0.0 or (d0 == 0.0 and beta < 0.0):
            return 0.0
    if d0 >= 0.0 and beta >= 0.0:
        return inf
    if alpha > limit * -min(d0, beta):
        return inf
    if d0 < 0.0 and beta < 0.0:
        lo = 0.0
        hi = alpha / -max(d0, beta)
    elif d0 < 0.0:
        # decreasing to a minimum (beta > 0) or to the limit alpha + gam (beta = 0)
        if beta == 0.0:
            if not alpha + gam < 0.0:
                return inf
            lo = 0.0
            hi = -tau * math.log1p(alpha / gam)
        else:
            s_min = tau * math.log((-gam / tau) / beta)
            if _g(alpha, beta, gam, tau, s_min) > 0.0:
                return inf
            lo = 0.0
            hi = s_min
    else:
        # rising to a maximum at s_max, then falling with slope tending to beta < 0
        s_max = tau * math.log((gam / tau) / -beta)
        s1 = s_max + tau * math.log(2.0)       # from here on g' <= beta / 2
        g1 = _g(alpha, beta, gam, tau, s1)
        if g1 <= 0.0:
            lo = max(s_max, 0.0)
            hi = s1
        else:
            lo = s1
            hi = s1 + 2.0 * g1 / -beta
    return _refine(alpha, beta, gam, tau, lo, hi)


@kernel()
def _refine(alpha, beta, gam, tau, lo, hi):
    """The root of g on [lo, hi], where g(lo) > 0 (or lo = 0 on the boundary) and g is monotone decreasing; the end
    with g <= 0 is returned, within a few ulps of the root, or where g is flat against its terms, within the
    round-off of g over its slope (there the computed g is a step function of s).

    g'' = -(gam/tau²) e^(-s/tau) has one sign on the whole axis, so Newton's method started from the end where the
    tangent cannot overshoot (lo where g is convex, gam < 0; hi where it is concave) approaches the root from that
    side, quadratically, never leaving the bracket (a step that would, from round-off, is a bisection). Each point
    costs one expm1: g = alpha + beta s - gam m and g' = beta + (gam/tau)(1 + m), m = e^(-s/tau) - 1."""
    eps = 2.220446049250313e-16
    g_hi = _g(alpha, beta, gam, tau, hi)
    grow = 0
    while g_hi > 0.0 and grow < 200:
        # the linear bounds hold up to round-off: widen
        lo = hi
        hi = hi * 2.0 + 1e-300
        g_hi = _g(alpha, beta, gam, tau, hi)
        grow += 1
    if g_hi == 0.0:
        return hi
    from_lo = gam < 0.0
    x = lo if from_lo else hi
    for _ in range(MAX_NEWTON):
        m = math.expm1(-x / tau)
        gx = alpha + beta * x + gam * (-m)      # _g at x, the same operations
        if gx > 0.0:
            lo = x
        else:
            hi = x
            if gx == 0.0:
                return hi
        if not hi - lo > 4.0 * eps * hi:
            return hi
        d = beta + (gam / tau) * (1.0 + m)
        cand = x - gx / d if d < 0.0 else 0.5 * (lo + hi)
        if abs(cand - x) < 4.0 * eps * max(abs(x), 1e-300):
            break           # converged (a step that round-off puts on the bracket's end must not become a bisection)
        if not (lo < cand < hi):
            cand = 0.5 * (lo + hi)
        x = cand
    # converged onto one end of the bracket (round-off may put the last step on either side of the root): close the
    # bracket from there with steps of a few ulps of the root, doubling
    up = x == lo
    step = 2.0 * eps * max(abs(x), 1e-300)
    for _ in range(64):
        if not hi - lo > 8.0 * eps * hi:
            break
        probe = lo + step if up else hi - step
        if not (lo < probe < hi):
            probe = 0.5 * (lo + hi)
        if _g(alpha, beta, gam, tau, probe) > 0.0:
            lo = probe
        else:
            hi = probe
        step *= 2.0
    return hi


@kernel(_nrt=False)
def cell_exit(F, i, t, P, t_before):
    """Particle i (re-based at t, its drag set): the time of its first crossing of its cell's boundary into F[i,
    T_EDDY], and which boundary into F[i, EXIT], where that crossing is before ``t_before`` (the path's next change,
    a drag refresh: its exit is found again then). Boundaries that cannot be reached before it cost no root search,
    and if none is, F[i, T_EDDY] is a time after t_before (the generation's end, or inf)."""
    tau = F[i, TAU]
    V = P[P_FLOW + 1]
    entry = np.int64(F[i, ENTRY])
    h = 0.5 * F[i, DIAMETER]      # a boundary is crossed when the centre is one radius beyond it
    best = math.inf
    code = np.int64(NO_BOUNDARY)
    if F[i, GEN_END] < math.inf:
        best = max(F[i, GEN_END] - t, 0.0)
        code = np.int64(GENERATION_END)
    limit = max(t_before - t, 0.0)
    for c in range(3):
        x0 = F[i, X0 + c]
        a = F[i, A + c]
        gam = tau * (F[i, V0 + c] - a)
        w = V if c == 1 else 0.0
        if not F[i, CELL_HI + c] < math.inf:
            continue          # one cell per period along this axis
        lo = F[i, CELL_LO + c] + w * t
        hi = F[i, CELL_HI + c] + w * t
        s = first_crossing(x0 - lo + h, a - w, gam, tau, entry == 2 * c, min(best, limit))
        if s < best:
            best = s
            code = np.int64(2 * c)
        s = first_crossing(hi - x0 + h, w - a, -gam, tau, entry == 2 * c + 1, min(best, limit))
        if s < best:
            best = s
            code = np.int64(2 * c + 1)
    y0 = F[i, X0 + 1]
    ay = F[i, A + 1]
    gy = tau * (F[i, V0 + 1] - ay)
    if F[i, GEN_LO] > -math.inf:
        s = first_crossing(y0 - F[i, GEN_LO] + h, ay, gy, tau, entry == LAYER_LOW, min(best, limit))
        if s < best:
            best = s
            code = np.int64(LAYER_LOW)
    if F[i, GEN_HI] < math.inf:
        s = first_crossing(F[i, GEN_HI] - y0 + h, -ay, -gy, tau, entry == LAYER_HIGH, min(best, limit))
        if s < best:
            best = s
            code = np.int64(LAYER_HIGH)
    F[i, T_EDDY] = t + best
    F[i, EXIT] = float(code)


# Compiling only the eddy model in use. The eddy model is part of the type of P: a coherent-eddy scene's P is
# read-only (engine/state.py: physics_from, from Params.eddy_model, as P[P_EDDY_MODEL]), an independent-eddy scene's
# is writeable, and numba compiles each kernel that takes P once per type. The two places where the models differ
# (engine/eddies.py: new_eddy, engine/events.py: next_refresh) call the functions below, which numba resolves while
# compiling (an overload chooses the body from P's type): with a writeable P they are empty, so an independent-eddy
# scene never compiles the partition's kernels (copper without collisions, empty cache: 10.6 s of compilation
# before, 6.8 s after).
def enter_next_cell(F, I, i, t, P, first):
    """:func:`coherent_eddy` where P is a coherent-eddy scene's (read-only); False otherwise."""
    return coherent_eddy(F, I, i, t, P, first) if not P.flags.writeable else False


@overload(enter_next_cell, jit_options=JIT_OPTIONS)
def _enter_next_cell(F, I, i, t, P, first):
    if P.mutable:
        return lambda F, I, i, t, P, first: False
    return lambda F, I, i, t, P, first: coherent_eddy(F, I, i, t, P, first)


def find_cell_exit(F, i, t, P, t_before):
    """:func:`cell_exit` where P is a coherent-eddy scene's (read-only); nothing otherwise."""
    if not P.flags.writeable:
        cell_exit(F, i, t, P, t_before)


@overload(find_cell_exit, jit_options=JIT_OPTIONS)
def _find_cell_exit(F, i, t, P, t_before):
    if P.mutable:
        return lambda F, i, t, P, t_before: None
    return lambda F, i, t, P, t_before: cell_exit(F, i, t, P, t_before)
