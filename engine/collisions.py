"""Four-way coupling: exact hard-sphere collisions, processed in exact time order with the particles' own events.

Order of operations in one block [t0, t1) (t1 - t0 <= Params.collision_block; a block may span sample times: its
events are processed up to each sample time, the sample is taken, and the block goes on):

1. Evaluate every trajectory at t0 (positions p, velocities; in parallel over fixed chunks of the particles) and the
   block frame velocity W (the mean velocity: collisions depend only on relative motion, and the puff as a whole
   rises at several m/s).
2. Give each particle a reserve r_i >= max |x_i(t) - p_i - W (t - t0)| over the block along its current trajectory
   (closed-form bound of the exponential solution).
3. Sort the particles into a cell grid (periodic where the domain is) and list the candidate pairs:
   |p_j - p_i| <= r_i + r_j + sigma_ij (minimum image). Any pair that can touch in the block is a candidate.
4. Predict the first contact in [t0, t1) of every candidate pair (engine/contact.py) whose straight relative path
   comes within sigma plus the two paths' curvature bounds (the others cannot touch before one of them changes
   path, and that event re-predicts them), queue those found and the particles' own events (eddy changes, drag
   refreshes) before t1 in one binary heap keyed by time.
5. Pop events in time order; an event is valid only if the trajectory versions (stamps) it was predicted from are
   unchanged. A collision applies the impulse; an own event draws the new eddy. Then only the particles it touched
   are re-predicted against their candidates. If a new trajectory could leave the particle's reserve, the reserve
   grows and the particle's candidates are searched again, so no pair can be missed.

Events at exactly t1 belong to the next block.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from .contact import MAX_ITERATIONS, _image, contact_time, resolve, separate_pressed
from .kernels import own_event, sample_pass, sample_pass_serial
from .motion import move_to, set_drag

# particles whose reserve exceeds FAST_RESERVE x the mean are "fast": the grid's cells are sized for the others, and
# the fast ones find their partners further out (and among themselves, on a grid of their own)
FAST_RESERVE = 2.0
# chunks of the pair sweep (run in parallel; a fixed number, so the pairs come in the same order on any thread count)
SWEEP_CHUNKS = 16
# below these sizes a parallel region costs more than it saves (on the project's 2-core virtual machine, with
# OpenMP's passive waiting, an empty parallel region took 17 us right after another and 35-42 us after half a
# millisecond of serial work; the pair sweep costs ~4 ns a distance check with its loops, a block's exclusion test
# ~30 ns a pair, a sample ~25 ns a particle): distance checks of a pair sweep, candidate pairs of a block, particles
# of a statistics sample (and of a block's first pass, about as costly a particle). Measured on copper with collisions (12,800 particles, paired runs): first contacts and samples
# in parallel from 2,000 pairs and 4,000 particles took 0.92-0.97 of the time with the earlier 10,000 and 100,000.
PARALLEL_CHECKS = 200_000
PARALLEL_PAIRS = 2_000
PARALLEL_SAMPLE = 4_000

# counters
(C_COLLISIONS, C_OWN, C_PREDICTIONS, C_ITERATIONS, C_ROOT_FAILURES, C_REQUERIES, C_BLOCKS, C_SKIPPED, C_PAIRS,
 C_EXCLUDED, C_PRESSED) = range(11)
N_COUNTERS = 11
COUNTER_NAMES = ("collisions", "own_events", "predictions", "root_iterations", "root_failures", "reserve_requeries",
                 "blocks", "non_approaching_contacts", "candidate_pairs", "excluded_without_prediction",
                 "pressed_separations")
# pressed_separations counts collisions of pairs pressed together that left with the Params.contact_duration speed
# root_failures counts contact searches that stopped undecided after MAX_ITERATIONS steps and were resumed later

KIND_COLLISION = 0
KIND_OWN = 1
KIND_RECHECK = 2   # a contact search that stopped undecided: resume it at its time
EXCLUDED = -2      # iterations of a candidate pair ruled out without a contact search


class Block(NamedTuple):
    """One collision block in progress: what steps 1-4 built, and the event queue that step 5 consumes."""
    p: np.ndarray            # (N, 3) positions at the block start
    reserve: np.ndarray      # (N,) m, travel reserves
    ncell: np.ndarray        # (3,) int64
    inv: np.ndarray          # (3,) 1/m, cells per metre
    lo: np.ndarray           # (3,) m, grid origin of the open dimensions
    cell_xyz: np.ndarray     # (N, 3) int64
    cell_start: np.ndarray   # (cells + 1,) int64
    cell_items: np.ndarray   # (N,) int64
    pi: np.ndarray           # scratch pair lists
    pj: np.ndarray
    nb_start: np.ndarray     # (N + 1,) candidate partners (CSR)
    nb_list: np.ndarray
    ov_head: np.ndarray      # (N,) partners found during the block (linked lists)
    ov_next: np.ndarray
    ov_val: np.ndarray
    n_ov: np.ndarray         # (N,) int64
    ht: np.ndarray           # event heap: times
    hd: np.ndarray           # event heap: kind, a, b, stamp a, stamp b
    scal: np.ndarray         # t0, t1, d_max, r_cell, frame velocity (3), largest reserve so far
    ints: np.ndarray         # heap size, overflow size


@nb.njit(cache=True)
def _empty_block(n):
    z = np.zeros(1, np.int64)
    return Block(np.zeros((1, 3)), np.zeros(1), np.ones(3, np.int64), np.ones(3),
                 np.zeros(3), np.zeros((1, 3), np.int64), np.zeros(2, np.int64), z.copy(), z.copy(), z.copy(),
                 np.zeros(2, np.int64), z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(1),
                 np.zeros((1, 5), np.int64), np.zeros(8), np.zeros(2, np.int64))


# ---------------------------------------------------------------------------- event heap
# A binary min-heap of event times ht (cap,) with their data hd (cap, 5): kind, a, b, stamp of a, stamp of b.
@nb.njit(cache=True)
def _heap_grow(ht, hd):
    cap = ht.shape[0]
    ht2 = np.empty(2 * cap)
    hd2 = np.empty((2 * cap, 5), np.int64)
    ht2[:cap] = ht
    hd2[:cap] = hd
    return ht2, hd2


@nb.njit(cache=True, inline="always")
def _heap_push(ht, hd, n, t, kind, a, b, sa, sb):
    """Insert an event (capacity checked by the caller). Returns the new size."""
    pos = n
    while pos > 0:
        parent = (pos - 1) >> 1
        if ht[parent] <= t:
            break
        ht[pos] = ht[parent]
        for c in range(5):
            hd[pos, c] = hd[parent, c]
        pos = parent
    ht[pos] = t
    hd[pos, 0] = kind
    hd[pos, 1] = a
    hd[pos, 2] = b
    hd[pos, 3] = sa
    hd[pos, 4] = sb
    return n + 1


@nb.njit(cache=True, _nrt=False)
def _heap_pop(ht, hd, n):
    """Remove the root (the caller has read it). Returns the new size."""
    n -= 1
    if n == 0:
        return 0
    t = ht[n]
    pos = 0
    while True:
        child = 2 * pos + 1
        if child >= n:
            break
        if child + 1 < n and ht[child + 1] < ht[child]:
            child += 1
        if ht[child] >= t:
            break
        ht[pos] = ht[child]
        for c in range(5):
            hd[pos, c] = hd[child, c]
        pos = child
    ht[pos] = t
    for c in range(5):
        hd[pos, c] = hd[n, c]
    return n


# ---------------------------------------------------------------------------- reserves
@nb.njit(cache=True, inline="always")
def _lag_factor(span, tau):
    """An upper bound of span - tau (1 - e^(-span/tau)) (>= 0): how far a path relaxing with time constant tau falls
    behind its initial velocity over span, per unit of slip. Below span/tau = 0.5 the series x²/2 - x³/6 + x⁴/24
    (an upper bound: the next term is negative) in units of tau, one exponential fewer per particle and block."""
    x = span / tau
    if x < 0.5:
        return tau * (x * x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0))))
    return max(span + tau * math.expm1(-x), 0.0)


@nb.njit(cache=True, _nrt=False)
def _travel_bound(t0, v0, a, tau, i, t, w0, w1, w2, span, ballistic):
    """Upper bound of |x_i(t+s) - x_i(t) - W s| for 0 <= s <= span along i's current trajectory (re-based or not)."""
    s = t - t0[i]
    if ballistic:
        dv2 = 0.0
        acc2 = 0.0
        for c in range(3):
            v = v0[i, c] + a[i, c] * s
            w = w0 if c == 0 else (w1 if c == 1 else w2)
            dv2 += (v - w) ** 2
            acc2 += a[i, c] ** 2
        return math.sqrt(dv2) * span + 0.5 * math.sqrt(acc2) * span * span
    ti = tau[i]
    decay = math.exp(-s / ti)
    dv2 = 0.0
    slip2 = 0.0
    for c in range(3):
        ac = a[i, c]
        v = ac + (v0[i, c] - ac) * decay
        w = w0 if c == 0 else (w1 if c == 1 else w2)
        dv2 += (v - w) ** 2
        slip2 += (ac - v) ** 2
    # x - x(t) - W s = (v - W) s + (a - v)(s - tau (1 - e^(-s/tau))), both terms monotone in s
    return math.sqrt(dv2) * span + math.sqrt(slip2) * _lag_factor(span, ti)


# ---------------------------------------------------------------------------- the block
@nb.njit(cache=True)
def _grow_pairs(pi, pj, n):
    pi2 = np.empty(2 * n + 1024, np.int64)
    pj2 = np.empty(2 * n + 1024, np.int64)
    pi2[:n] = pi[:n]
    pj2[:n] = pj[:n]
    return pi2, pj2


@nb.njit(cache=True, inline="always")
def _axis_range(x, lo, inv, n, period, reach):
    """Cells along one axis that a ball of radius ``reach`` around coordinate x can touch: (u, k_lo, k_hi, all) with
    u the continuous cell coordinate of x and k_lo..k_hi unwrapped cell numbers (clipped where the axis is open);
    all: a periodic axis covered once round (then k_lo..k_hi = 0..n-1 and no cell is nearer than another)."""
    if period > 0.0:
        u = (x - period * math.floor(x / period)) * inv
    else:
        u = (x - lo) * inv
    r = reach * inv * (1.0 + 1e-9) + 1e-9   # a hair wider than the ball: round-off cannot lose a cell
    k_lo = int(math.floor(u - r))
    k_hi = int(math.floor(u + r))
    if period > 0.0:
        if k_hi - k_lo + 1 >= n:
            return u, 0, n - 1, True
        return u, k_lo, k_hi, False
    return u, max(k_lo, 0), min(k_hi, n - 1), False


@nb.njit(cache=True, inline="always")
def _slab_gap(u, k, inv, all_cells):
    """Distance (m) from continuous cell coordinate u to the cell slab [k, k + 1) along one axis."""
    if all_cells:
        return 0.0
    return max(k - u, u - (k + 1), 0.0) / inv


@nb.njit(cache=True, _nrt=False)
def _scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, i, reach,
              skip_near, pi, pj, n_pairs):
    """Candidates of particle i among the particles of the cells that the ball of radius ``reach`` around it touches,
    appended to pi/pj from n_pairs. Returns the new count; where it exceeds the room, only those that fitted were
    written (see _scan_far_into). Allocates nothing (called per particle: no reference counting, see _nrt).

    r_skip: partners of a larger reserve are left out (at a block's build: the fast ones, found on their own grid;
    inf: none). skip_near: leave out cells within one cell of i's (the stencil pass already checked them).
    Cells are visited x, then y, then z, each in ascending offset from i's; those of a z column as contiguous runs.
    """
    n0 = ncell[0]
    n1 = ncell[1]
    n2 = ncell[2]
    l0 = periods[0]
    l1 = periods[1]
    l2 = periods[2]
    cx0 = cell_xyz[i, 0]
    cy0 = cell_xyz[i, 1]
    cz0 = cell_xyz[i, 2]
    xi = p[i, 0]
    yi = p[i, 1]
    zi = p[i, 2]
    ux, x_lo, x_hi, x_all = _axis_range(xi, lo[0], inv[0], n0, l0, reach)
    uy, y_lo, y_hi, y_all = _axis_range(yi, lo[1], inv[1], n1, l1, reach)
    uz, z_lo, z_hi, z_all = _axis_range(zi, lo[2], inv[2], n2, l2, reach)
    if skip_near and not (x_all or y_all or z_all) and x_lo >= cx0 - 1 and x_hi <= cx0 + 1 and y_lo >= cy0 - 1 \
            and y_hi <= cy0 + 1 and z_lo >= cz0 - 1 and z_hi <= cz0 + 1:
        return n_pairs   # the ball stays within the cells next to i's: nothing beyond them to search
    reach2 = (reach * (1.0 + 1e-9)) ** 2
    for kx in range(x_lo, x_hi + 1):
        gx = _slab_gap(ux, kx, inv[0], x_all)
        cx = kx % n0 if l0 > 0.0 else kx
        dcx = abs(cx - cx0)
        if l0 > 0.0:
            dcx = min(dcx, n0 - dcx)
        for ky in range(y_lo, y_hi + 1):
            gy = _slab_gap(uy, ky, inv[1], y_all)
            rem2 = reach2 - gx * gx - gy * gy
            if rem2 < 0.0:
                continue
            cy = ky % n1 if l1 > 0.0 else ky
            dcy = abs(cy - cy0)
            if l1 > 0.0:
                dcy = min(dcy, n1 - dcy)
            near = skip_near and dcx <= 1 and dcy <= 1
            # the z cells this column's slice of the ball touches
            if z_all:
                k_lo = 0
                k_hi = n2 - 1
            else:
                rz = math.sqrt(rem2) * inv[2] + 1e-9
                k_lo = max(z_lo, int(math.floor(uz - rz)))
                k_hi = min(z_hi, int(math.floor(uz + rz)))
            base = (cx * n1 + cy) * n2
            # runs of consecutive stored cells: split where the axis wraps and around i's own z cells (near)
            kz = k_lo
            while kz <= k_hi:
                cz = kz % n2 if l2 > 0.0 else kz
                if near:
                    dcz = abs(cz - cz0)
                    if l2 > 0.0:
                        dcz = min(dcz, n2 - dcz)
                    if dcz <= 1:
                        kz += 1
                        continue
                # extend the run while the next cell is stored next to this one and is not skipped
                run = 1
                while kz + run <= k_hi:
                    c2 = (kz + run) % n2 if l2 > 0.0 else kz + run
                    if c2 != cz + run:
                        break
                    if near:
                        d2 = abs(c2 - cz0)
                        if l2 > 0.0:
                            d2 = min(d2, n2 - d2)
                        if d2 <= 1:
                            break
                    run += 1
                for q in range(cell_start[base + cz], cell_start[base + cz + run]):
                    j = cell_items[q]
                    if j == i or reserve[j] > r_skip:
                        continue
                    dx = _image(p[j, 0] - xi, l0)
                    dy = _image(p[j, 1] - yi, l1)
                    dz = _image(p[j, 2] - zi, l2)
                    cut = 0.5 * (diameter[i] + diameter[j]) + reserve[i] + reserve[j]
                    if dx * dx + dy * dy + dz * dz <= cut * cut:
                        if n_pairs < pi.shape[0]:
                            pi[n_pairs] = i
                            pj[n_pairs] = j
                        n_pairs += 1
                kz += run
    return n_pairs


@nb.njit(cache=True, inline="always")
def _scan_far_into(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, i, reach,
                   skip_near, pi, pj, n_pairs):
    """_scan_far with room made as needed. Returns (pi, pj, n_pairs)."""
    m = _scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, i, reach,
                  skip_near, pi, pj, n_pairs)
    if m > pi.shape[0]:
        size = max(2 * pi.shape[0], m + 1024)
        pi2 = np.empty(size, np.int64)
        pj2 = np.empty(size, np.int64)
        pi2[:n_pairs] = pi[:n_pairs]
        pj2[:n_pairs] = pj[:n_pairs]
        pi = pi2
        pj = pj2
        m = _scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, i,
                      reach, skip_near, pi, pj, n_pairs)
    return pi, pj, m


@nb.njit(cache=True, inline="always")
def _cells_near(cell_xyz, ncell, periods, i, j):
    """Whether particles i and j sit in the same or adjacent cells (those pairs the stencil pass checks)."""
    for c in range(3):
        dd = abs(cell_xyz[i, c] - cell_xyz[j, c])
        if periods[c] > 0.0:
            dd = min(dd, ncell[c] - dd)
        if dd > 1:
            return False
    return True


@nb.njit(cache=True, _nrt=False)
def _neighbours_contain(nb_start, nb_list, ov_head, ov_next, ov_val, i, j):
    for q in range(nb_start[i], nb_start[i + 1]):
        if nb_list[q] == j:
            return True
    q = ov_head[i]
    while q >= 0:
        if ov_val[q] == j:
            return True
        q = ov_next[q]
    return False


@nb.njit(cache=True)
def _ov_add(ov_head, ov_next, ov_val, ov_n, i, j):
    if ov_n == ov_next.shape[0]:
        nn = np.empty(2 * ov_n + 256, np.int64)
        nv = np.empty(2 * ov_n + 256, np.int64)
        nn[:ov_n] = ov_next[:ov_n]
        nv[:ov_n] = ov_val[:ov_n]
        ov_next, ov_val = nn, nv
    ov_val[ov_n] = j
    ov_next[ov_n] = ov_head[i]
    ov_head[i] = ov_n
    return ov_next, ov_val, ov_n + 1


@nb.njit(cache=True, _nrt=False)
def _predict_into(t0, x0, v0, a, tau, diameter, stamp, ballistic, lat, vert, i, j, t, t1, counters, ht, hd, hn):
    """Predict pair (i, j) in [t, t1) and queue a contact found. Returns the heap size (capacity: caller)."""
    tc, its = contact_time(t0, x0, v0, a, tau, diameter, i, j, t, t1, ballistic, lat, vert)
    return _queue_contact(tc, its, i, j, t1, stamp, counters, ht, hd, hn)


@nb.njit(cache=True, inline="always")
def _queue_contact(tc, its, i, j, t1, stamp, counters, ht, hd, hn):
    """Count a contact search of pair (i, j) and queue its result: the collision if before t1, or a re-check where
    the search stopped undecided (its < 0). Returns the heap size (capacity: caller)."""
    counters[C_PREDICTIONS] += 1
    if its < 0:
        counters[C_ROOT_FAILURES] += 1
        counters[C_ITERATIONS] += MAX_ITERATIONS
        return _heap_push(ht, hd, hn, tc, KIND_RECHECK, i, j, stamp[i], stamp[j])
    counters[C_ITERATIONS] += its
    if tc < t1:
        hn = _heap_push(ht, hd, hn, tc, KIND_COLLISION, i, j, stamp[i], stamp[j])
    return hn


@nb.njit(cache=True)
def _sweep_rows(r0, r1, sp, sr, cell_start, cell_items, ncell, per, one, periods, out_i, out_j, off, cap):
    """Pairs of pair_grid's half-stencil sweep for the particles in (x, y) rows r0..r1-1 (row = cx n_y + cy), written
    to out_i/out_j[off:off + cap]; returns their number (which may exceed cap: then only cap were written)."""
    n0 = ncell[0]
    n1 = ncell[1]
    n2 = ncell[2]
    # loop invariants as scalars (array reads could not be kept in registers across the stores below)
    per0 = per[0]
    per1 = per[1]
    per2 = per[2]
    one0 = one[0]
    one1 = one[1]
    one2 = one[2]
    l0 = periods[0]
    l1 = periods[1]
    l2 = periods[2]
    m = 0
    for row0 in range(r0, r1):
        cx0 = row0 // n1
        cy0 = row0 - cx0 * n1
        # every x-y neighbour row of this one lies inside the grid (no wrap, no image), no dimension of one cell
        inner_row = cx0 + 1 < n0 and 1 <= cy0 and cy0 + 1 < n1 and not (one0 or one1 or one2)
        for cz0 in range(n2):
            k = row0 * n2 + cz0
            a0 = cell_start[k]
            a1 = cell_start[k + 1]
            if a0 == a1:
                continue
            if inner_row and 1 <= cz0 <= n2 - 2:
                # an inner cell (no neighbour across a boundary): the same rows and order as below, without the
                # wrapping and the images
                for row in range(5):
                    if row < 3:
                        base = ((cx0 + 1) * n1 + cy0 + row - 1) * n2
                    elif row == 3:
                        base = (row0 + 1) * n2
                    else:
                        base = row0 * n2
                    b0 = cell_start[base + cz0 - 1] if row < 4 else a0
                    b1 = cell_start[base + cz0 + 2]
                    if b0 == b1:
                        continue
                    for qa in range(a0, a1):
                        xa = sp[qa, 0]
                        ya = sp[qa, 1]
                        za = sp[qa, 2]
                        ra = sr[qa]
                        ia = cell_items[qa]
                        for qb in range(qa + 1 if row == 4 else b0, b1):
                            cut = ra + sr[qb]
                            dx = sp[qb, 0] - xa
                            dy = sp[qb, 1] - ya
                            dz = sp[qb, 2] - za
                            if dx * dx + dy * dy + dz * dz <= cut * cut:
                                if m < cap:
                                    out_i[off + m] = ia
                                    out_j[off + m] = cell_items[qb]
                                m += 1
                continue
            for row in range(5):
                if row < 3:
                    cx = cx0 + 1
                    cy = cy0 + row - 1
                elif row == 3:
                    cx = cx0
                    cy = cy0 + 1
                else:
                    cx = cx0
                    cy = cy0
                sx = 0.0
                sy = 0.0
                if row < 3 and one0 or (row < 4 and row != 1 and one1):
                    continue   # that neighbour is the cell itself (a periodic dimension of one cell)
                if cx >= n0:
                    if not per0:
                        continue
                    cx -= n0
                    sx = l0
                if cy < 0 or cy >= n1:
                    if not per1:
                        continue
                    sy = -l1 if cy < 0 else l1
                    cy = cy + n1 if cy < 0 else cy - n1
                base = (cx * n1 + cy) * n2
                # the row's z range in up to three pieces: below the wrap, the main part, above the wrap
                z_lo = cz0 - 1 if row < 4 else cz0
                z_hi = cz0 + 1
                if one2:
                    z_lo = 0
                    z_hi = 0
                elif not per2:
                    z_lo = max(z_lo, 0)
                    z_hi = min(z_hi, n2 - 1)
                for piece in range(3):
                    sz = 0.0
                    if piece == 0:
                        if z_lo >= 0:
                            continue
                        b0 = cell_start[base + n2 - 1]
                        b1 = cell_start[base + n2]
                        sz = -l2
                    elif piece == 1:
                        m0 = max(z_lo, 0)
                        m1 = min(z_hi, n2 - 1)
                        if m1 < m0:
                            continue
                        b0 = cell_start[base + m0]
                        b1 = cell_start[base + m1 + 1]
                    else:
                        if z_hi < n2:
                            continue
                        b0 = cell_start[base]
                        b1 = cell_start[base + 1]
                        sz = l2
                    if b0 == b1:
                        continue
                    for qa in range(a0, a1):
                        xa = sp[qa, 0] - sx
                        ya = sp[qa, 1] - sy
                        za = sp[qa, 2] - sz
                        ra = sr[qa]
                        ia = cell_items[qa]
                        start = b0
                        if row == 4 and piece == 1:
                            start = qa + 1   # own cell: the particles after qa; then the next cell
                        # (a periodic dimension of one cell takes its minimum image)
                        for qb in range(start, b1):
                            cut = ra + sr[qb]
                            dx = sp[qb, 0] - xa
                            dy = sp[qb, 1] - ya
                            dz = sp[qb, 2] - za
                            if one0:
                                dx -= l0 * math.floor(dx / l0 + 0.5)
                            if one1:
                                dy -= l1 * math.floor(dy / l1 + 0.5)
                            if one2:
                                dz -= l2 * math.floor(dz / l2 + 0.5)
                            if dx * dx + dy * dy + dz * dz <= cut * cut:
                                if m < cap:
                                    out_i[off + m] = ia
                                    out_j[off + m] = cell_items[qb]
                                m += 1
    return m

@nb.njit(parallel=True, cache=True)
def _sweep_chunks(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods, cap):
    """The sweep of each chunk of rows into its own part (of capacity cap[c]) of one buffer, chunks in parallel.
    Returns (out_i, out_j, counts); a count above its capacity means that chunk must be swept again with more room."""
    return _sweep_chunks_body(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods, cap)


@nb.njit(cache=True)
def _sweep_chunks_serial(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods, cap):
    """As _sweep_chunks on the calling thread (the same chunks, so the same pairs in the same order)."""
    return _sweep_chunks_body(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods, cap)


@nb.njit(cache=True, inline="always")
def _sweep_chunks_body(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods, cap):
    n_chunks = row_lo.shape[0] - 1
    off = np.zeros(n_chunks + 1, np.int64)
    for c in range(n_chunks):
        off[c + 1] = off[c] + cap[c]
    out_i = np.empty(off[n_chunks], np.int64)
    out_j = np.empty(off[n_chunks], np.int64)
    counts = np.zeros(n_chunks, np.int64)
    for c in nb.prange(n_chunks):
        counts[c] = _sweep_rows(row_lo[c], row_lo[c + 1], sp, sr, cell_start, cell_items, ncell, per, one, periods,
                                out_i, out_j, off[c], cap[c])
    return out_i, out_j, counts


@nb.njit(cache=True, inline="always")
def _inverse_periods(periods):
    """1 / period for each periodic dimension (0 where open): wraps and images by multiplication."""
    inv_per = np.zeros(3)
    for c in range(3):
        if periods[c] > 0.0:
            inv_per[c] = 1.0 / periods[c]
    return inv_per


@nb.njit(cache=True)
def pair_grid(p, extent, cell, periods):
    """All pairs (i, j) with |p_j - p_i| <= extent_i + extent_j (minimum image), found with a cell grid.

    p (N, 3) m; extent (N,) m; cell: the smallest cell width, at least 2 max(extent) for the pairs that matter
    (pairs of larger extents than cell/2 are only found if within adjacent cells); periods (3,) m, 0 = open.
    A periodic dimension with fewer than 4 cells is one cell; the grid holds at most 8N + 64 cells (wider cells
    otherwise). Returns (pi, pj, n_pairs, ncell, inv, lo, cell_xyz, cell_start, cell_items).
    """
    n = p.shape[0]
    # a periodic dimension with fewer than 4 cells is one cell: with 3, cells 0 and 2 are neighbours only across the
    # boundary, and a pair of cut above L/3 there may be nearest through the other side (pairs are measured by shifted
    # images below, exact for 4 or more cells)
    lo = np.zeros(3)
    hi = np.zeros(3)
    for c in range(min(n, 1) * 3):
        lo[c] = p[0, c]
        hi[c] = p[0, c]
    for i in range(1, n):   # one pass over the rows (a column's min() is a strided pass each)
        for c in range(3):
            x = p[i, c]
            if x < lo[c]:
                lo[c] = x
            if x > hi[c]:
                hi[c] = x
    ncell = np.empty(3, np.int64)
    inv = np.empty(3)
    while True:
        for c in range(3):
            if periods[c] > 0.0:
                ncell[c] = int(periods[c] / cell)
                if ncell[c] < 4:
                    ncell[c] = 1
                inv[c] = ncell[c] / periods[c]
            else:
                ncell[c] = int((hi[c] - lo[c]) / cell) + 1
                inv[c] = 1.0 / cell
        total = ncell[0] * ncell[1] * ncell[2]
        if total <= 8 * n + 64:
            break
        cell *= 1.2
    cell_xyz = np.empty((n, 3), np.int64)
    cell_of = np.empty(n, np.int64)
    wrapped = np.empty((n, 3))   # positions wrapped into the periodic box
    cell_start = np.zeros(total + 1, np.int64)
    inv_per = _inverse_periods(periods)
    for i in range(n):
        for c in range(3):
            x = p[i, c]
            if periods[c] > 0.0:
                # wrapped with a multiplication: round-off may leave x a hair outside [0, L), the cell index is
                # clipped below
                x -= periods[c] * math.floor(x * inv_per[c])
                k = int(x * inv[c])
            else:
                k = int((x - lo[c]) * inv[c])
            wrapped[i, c] = x
            cell_xyz[i, c] = min(max(k, 0), ncell[c] - 1)
        k = (cell_xyz[i, 0] * ncell[1] + cell_xyz[i, 1]) * ncell[2] + cell_xyz[i, 2]
        cell_of[i] = k
        cell_start[k + 1] += 1
    # the counts' prefix sums, and the sweep's work (~ the sum of squared counts)
    work = 0
    for k in range(total):
        m = cell_start[k + 1]
        work += m * m
        cell_start[k + 1] = m + cell_start[k]
    fill = cell_start[:-1].copy()
    cell_items = np.empty(n, np.int64)
    # particles in cell order, wrapped positions: contiguous memory for the pair sweep
    sp = np.empty((n, 3))
    sr = np.empty(n)     # radius + reserve
    for i in range(n):
        k = cell_of[i]
        q = fill[k]
        fill[k] = q + 1
        cell_items[q] = i
        for c in range(3):
            sp[q, c] = wrapped[i, c]
        sr[q] = extent[i]
    n0 = ncell[0]
    n1 = ncell[1]
    n2 = ncell[2]
    # a periodic dimension of 3 or more cells: a neighbour cell across the boundary is its image shifted by one
    # period (the minimum image for pairs closer than a cell width); of one cell: the minimum image pair by pair
    per = np.empty(3, np.bool_)
    one = np.empty(3, np.bool_)
    for c in range(3):
        per[c] = periods[c] > 0.0
        one[c] = per[c] and ncell[c] == 1
    # the sweep in chunks of (x, y) rows holding about equal numbers of particles, each chunk into its own part of
    # one buffer (in parallel); the chunks in row order give the pairs in the same order for any number of threads
    n_rows = n0 * n1
    n_chunks = SWEEP_CHUNKS if n >= 4 * SWEEP_CHUNKS else 1
    row_lo = np.empty(n_chunks + 1, np.int64)
    row_lo[0] = 0
    r = 0
    for c in range(1, n_chunks):
        goal = (n * c) // n_chunks
        while r < n_rows and cell_start[r * n2] < goal:
            r += 1
        row_lo[c] = r
    row_lo[n_chunks] = n_rows
    cap = np.empty(n_chunks, np.int64)
    for c in range(n_chunks):
        cap[c] = 6 * (cell_start[row_lo[c + 1] * n2] - cell_start[row_lo[c] * n2]) + 256
    # in parallel where the sweep is long enough to repay waking the other threads (~ 14 checks per particle pair
    # of a cell); the chunks, and so the pairs and their order, are the same either way
    parallel = 14 * work >= PARALLEL_CHECKS
    for attempt in range(2):
        if parallel:
            out_i, out_j, counts = _sweep_chunks(row_lo, sp, sr, cell_start, cell_items, ncell, per, one, periods,
                                                 cap)
        else:
            out_i, out_j, counts = _sweep_chunks_serial(row_lo, sp, sr, cell_start, cell_items, ncell, per, one,
                                                        periods, cap)
        if not np.any(counts > cap):
            break
        cap = np.maximum(cap, counts)   # a chunk denser than its room: sweep again with the counts known
    n_pairs = 0
    for c in range(n_chunks):
        n_pairs += counts[c]
    pi = np.empty(max(n_pairs, 2 * n + 1024), np.int64)
    pj = np.empty(max(n_pairs, 2 * n + 1024), np.int64)
    off = 0
    m = 0
    for c in range(n_chunks):
        for q in range(counts[c]):
            pi[m] = out_i[off + q]
            pj[m] = out_j[off + q]
            m += 1
        off += cap[c]
    return pi, pj, n_pairs, ncell, inv, lo, cell_xyz, cell_start, cell_items


@nb.njit(parallel=True, cache=True)
def _first_contacts(t0, x0, v0, a, tau, diameter, ballistic, lat, vert, pi, pj, n_pairs, p, vel, lag, periods, t_start,
                    t_end):
    """Contact searches of a block's candidate pairs in [t_start, t_end), in parallel: (times, iterations), iterations
    EXCLUDED where a cheap bound rules the contact out (the straight relative path Dx(t0) + Dv(t0) (t - t0) stays
    further than sigma + lag_i + lag_j, the bound on each path's curvature), -1 where the search stopped undecided
    (see contact_time)."""
    return _first_contacts_body(t0, x0, v0, a, tau, diameter, ballistic, lat, vert, pi, pj, n_pairs, p, vel, lag,
                                periods, t_start, t_end)


@nb.njit(cache=True)
def _first_contacts_serial(t0, x0, v0, a, tau, diameter, ballistic, lat, vert, pi, pj, n_pairs, p, vel, lag, periods, t_start,
                    t_end):
    """As _first_contacts on the calling thread."""
    return _first_contacts_body(t0, x0, v0, a, tau, diameter, ballistic, lat, vert, pi, pj, n_pairs, p, vel, lag,
                                periods, t_start, t_end)


@nb.njit(cache=True, inline="always")
def _first_contacts_body(t0, x0, v0, a, tau, diameter, ballistic, lat, vert, pi, pj, n_pairs, p, vel, lag, periods, t_start,
                    t_end):
    tc = np.empty(n_pairs)
    its = np.empty(n_pairs, np.int64)
    span = t_end - t_start
    # the minimum image with a multiplication instead of a division (a bound only: an image that differs by
    # round-off near half a period cannot matter for pairs closer than a few cells)
    inv_per = _inverse_periods(periods)
    for q in nb.prange(n_pairs):
        i = pi[q]
        j = pj[q]
        d2 = 0.0
        dv2 = 0.0
        ddv = 0.0
        for c in range(3):
            d = p[j, c] - p[i, c]
            if periods[c] > 0.0:
                d -= periods[c] * math.floor(d * inv_per[c] + 0.5)
            d2 += d * d
            dv = vel[j, c] - vel[i, c]
            dv2 += dv * dv
            ddv += d * dv
        # |Dx(t) - Dx(t0) - Dv(t0) s| <= lag_i + lag_j: no contact if the straight relative path stays further than
        # sigma + the lags over the block (closest approach at s* = -Dx.Dv/|Dv|² clipped to [0, span])
        s = 0.0
        if ddv < 0.0 and dv2 > 0.0:
            s = min(-ddv / dv2, span)
        closest2 = d2 + 2.0 * ddv * s + dv2 * s * s
        reach = 1.02 * (lag[i] + lag[j]) + 0.5 * (diameter[i] + diameter[j])
        if closest2 > 1.0000001 * reach * reach:
            tc[q] = math.inf
            its[q] = EXCLUDED
            continue
        tc[q], its[q] = contact_time(t0, x0, v0, a, tau, diameter, i, j, t_start, t_end, ballistic, lat, vert)
    return tc, its


PATH_CHUNKS = 16   # fixed chunks of the particles for the block's first pass (sums independent of the threads)


@nb.njit(parallel=True, cache=True)
def _paths_at(t0, x0, v0, a, tau, ballistic, t, span):
    """Every trajectory at the block start t, in parallel: (p, vel, lag, vsum), see _paths_at_body."""
    return _paths_at_body(t0, x0, v0, a, tau, ballistic, t, span)


@nb.njit(cache=True)
def _paths_at_serial(t0, x0, v0, a, tau, ballistic, t, span):
    """As _paths_at on the calling thread (the same chunks, the same sums)."""
    return _paths_at_body(t0, x0, v0, a, tau, ballistic, t, span)


@nb.njit(cache=True, inline="always")
def _paths_at_body(t0, x0, v0, a, tau, ballistic, t, span):
    """Positions p and velocities vel (N, 3) at t (the formulas of engine/motion.py), lag (N,): the bound of
    |x_i(t + s) - p_i - v_i s| over 0 <= s <= span (the curvature of the path), and vsum (PATH_CHUNKS, 3): the
    velocities summed over fixed chunks of the particles."""
    n = t0.shape[0]
    p = np.empty((n, 3))
    vel = np.empty((n, 3))
    lag = np.empty(n)
    vsum = np.zeros((PATH_CHUNKS, 3))
    for ch in nb.prange(PATH_CHUNKS):
        u0 = 0.0
        u1 = 0.0
        u2 = 0.0
        for i in range(ch * n // PATH_CHUNKS, (ch + 1) * n // PATH_CHUNKS):
            s = t - t0[i]
            slip2 = 0.0
            if ballistic:
                acc2 = 0.0
                for c in range(3):
                    ac = a[i, c]
                    p[i, c] = x0[i, c] + v0[i, c] * s + 0.5 * ac * s * s
                    vel[i, c] = v0[i, c] + ac * s
                    acc2 += ac * ac
                lag[i] = 0.5 * math.sqrt(acc2) * span * span
            else:
                ti = tau[i]
                em1 = -math.expm1(-s / ti)
                for c in range(3):
                    ac = a[i, c]
                    b = v0[i, c] - ac
                    p[i, c] = x0[i, c] + ac * s + b * ti * em1
                    v = ac + b * (1.0 - em1)
                    vel[i, c] = v
                    slip2 += (ac - v) ** 2
                # x - x(t) - v(t) s = (a - v(t)) (s - tau (1 - e^(-s/tau))), monotone in s
                lag[i] = math.sqrt(slip2) * _lag_factor(span, ti)
            u0 += vel[i, 0]
            u1 += vel[i, 1]
            u2 += vel[i, 2]
        vsum[ch, 0] = u0
        vsum[ch, 1] = u1
        vsum[ch, 2] = u2
    return p, vel, lag, vsum


@nb.njit(cache=True)
def build_block(state, phys, t0, t1, counters):
    """Steps 1-4 of a block [t0, t1): reserves, candidate pairs, first predictions and own events queued.

    Returns (ok, Block); not ok: the block is too long for the periodic box (build a shorter one).
    """
    n = state.t0.shape[0]
    ballistic = phys.ballistic
    periods = (phys.lateral_period, phys.vertical_period, phys.lateral_period)
    lat = phys.lateral_period
    vert = phys.vertical_period
    # the innermost loops take plain arrays: a call carrying the whole State tuple costs more than its arithmetic
    s_t0 = state.t0
    s_x0 = state.x0
    s_v0 = state.v0
    s_a = state.a
    s_tau = state.tau
    s_d = state.diameter
    s_stamp = state.stamp
    s_te = state.t_eddy
    s_tr = state.t_refresh
    # positions and velocities at t0, and per particle two bounds over the block, in one pass (the transcendental
    # functions are shared): lag, the bound of |x_i(t) - p_i - v_i(t0) (t - t0)| (the curvature of the path), and
    # the reserve, the bound of |x_i(t) - p_i - W (t - t0)| with W the mean velocity (see _travel_bound)
    span = t1 - t0
    if n >= PARALLEL_SAMPLE:
        p, vel, lag, vsum = _paths_at(s_t0, s_x0, s_v0, s_a, s_tau, ballistic, t0, span)
    else:
        p, vel, lag, vsum = _paths_at_serial(s_t0, s_x0, s_v0, s_a, s_tau, ballistic, t0, span)
    w0 = 0.0
    w1 = 0.0
    w2 = 0.0
    for c in range(vsum.shape[0]):   # the chunks' sums in a fixed order: the same W on any number of threads
        w0 += vsum[c, 0]
        w1 += vsum[c, 1]
        w2 += vsum[c, 2]
    w0 /= n
    w1 /= n
    w2 /= n
    reserve = np.empty(n)
    r_sum = 0.0
    r_max = 0.0
    d_max = 0.0
    for i in range(n):
        dv2 = (vel[i, 0] - w0) ** 2 + (vel[i, 1] - w1) ** 2 + (vel[i, 2] - w2) ** 2
        # _travel_bound with W: |v(t0) - W| s plus the same curvature term
        r = 1.02 * (math.sqrt(dv2) * span + lag[i]) + 1e-12 * s_d[i]
        reserve[i] = r
        r_sum += r
        r_max = max(r_max, r)
        d_max = max(d_max, s_d[i])
    for c in range(3):
        if periods[c] > 0.0 and d_max + 2.0 * r_max > 0.45 * periods[c]:
            return False, _empty_block(n)
    counters[C_BLOCKS] += 1
    r_cell = min(r_max, FAST_RESERVE * r_sum / n)
    # the grid: cells at least d_max + 2 r_cell wide; candidate pairs by the half-stencil sweep
    extent = np.empty(n)
    for i in range(n):
        extent[i] = 0.5 * state.diameter[i] + reserve[i]
    periods_a = np.array(periods)
    pi, pj, n_pairs, ncell, inv, lo, cell_xyz, cell_start, cell_items = pair_grid(
        p, extent, d_max + 2.0 * r_cell, periods_a)
    # fast particles: slow partners further than one cell away from the main grid, fast partners from their own grid
    fast_list = np.empty(n, np.int64)
    n_fast = 0
    for i in range(n):
        if reserve[i] > r_cell:
            fast_list[n_fast] = i
            n_fast += 1
    for f in range(n_fast):
        i = fast_list[f]
        pi, pj, n_pairs = _scan_far_into(s_d, p, reserve, r_cell, periods, ncell, inv, lo, cell_xyz, cell_start,
                                    cell_items, i, d_max + reserve[i] + r_cell, True, pi, pj, n_pairs)
    # fast pairs: a grid of their own (cells wide enough for the largest reserve); pairs in adjacent cells of the main
    # grid were found by the stencil pass already
    if n_fast > 1:
        fl = fast_list[:n_fast]
        fp = np.empty((n_fast, 3))
        fe = np.empty(n_fast)
        fe_max = 0.0
        for f in range(n_fast):
            i = fl[f]
            for c in range(3):
                fp[f, c] = p[i, c]
            fe[f] = extent[i]
            fe_max = max(fe_max, extent[i])
        qi, qj, nq = pair_grid(fp, fe, 2.0 * fe_max, periods_a)[:3]
        for q in range(nq):
            i = fl[qi[q]]
            j = fl[qj[q]]
            if _cells_near(cell_xyz, ncell, periods, i, j):
                continue
            if n_pairs == pi.shape[0]:
                pi, pj = _grow_pairs(pi, pj, n_pairs)
            pi[n_pairs] = i
            pj[n_pairs] = j
            n_pairs += 1
    counters[C_PAIRS] += n_pairs
    # candidate lists (CSR, both directions) plus an overflow list for partners found later in the block
    nb_start = np.zeros(n + 1, np.int64)
    for q in range(n_pairs):
        nb_start[pi[q] + 1] += 1
        nb_start[pj[q] + 1] += 1
    for i in range(n):
        nb_start[i + 1] += nb_start[i]
    nb_fill = nb_start[:-1].copy()
    nb_list = np.empty(2 * n_pairs, np.int64)
    for q in range(n_pairs):
        nb_list[nb_fill[pi[q]]] = pj[q]
        nb_fill[pi[q]] += 1
        nb_list[nb_fill[pj[q]]] = pi[q]
        nb_fill[pj[q]] += 1
    ov_head = np.full(n, -1, np.int64)
    n_ov = np.zeros(n, np.int64)
    ov_next = np.empty(256, np.int64)
    ov_val = np.empty(256, np.int64)
    ov_n = 0
    # initial predictions and own events
    ht = np.empty(max(1024, 2 * n_pairs + n))
    hd = np.empty((ht.shape[0], 5), np.int64)
    hn = 0
    if n_pairs >= PARALLEL_PAIRS:
        tc, its = _first_contacts(s_t0, s_x0, s_v0, s_a, s_tau, s_d, ballistic, lat, vert, pi, pj, n_pairs, p, vel,
                                  lag, periods_a, t0, t1)
    else:
        tc, its = _first_contacts_serial(s_t0, s_x0, s_v0, s_a, s_tau, s_d, ballistic, lat, vert, pi, pj, n_pairs, p,
                                         vel, lag, periods_a, t0, t1)
    for q in range(n_pairs):
        if its[q] == EXCLUDED:
            counters[C_EXCLUDED] += 1
        else:
            hn = _queue_contact(tc[q], its[q], pi[q], pj[q], t1, s_stamp, counters, ht, hd, hn)
    for i in range(n):
        t_own = min(s_te[i], s_tr[i])
        if t_own < t1:
            hn = _heap_push(ht, hd, hn, t_own, KIND_OWN, i, -1, s_stamp[i], 0)
    scal = np.array([t0, t1, d_max, r_cell, w0, w1, w2, r_max])
    ints = np.array([hn, ov_n])
    return True, Block(p, reserve, ncell, inv, lo, cell_xyz, cell_start, cell_items, pi, pj,
                       nb_start, nb_list, ov_head, ov_next, ov_val, n_ov, ht, hd, scal, ints)


@nb.njit(cache=True)
def process_block(state, phys, blk, t_stop, counters, log_t, log_i, log_j, n_log):
    """Step 5 of a block: pop and apply its events in time order while they are before ``t_stop`` (<= the block's
    end). The block can be continued later from where it stopped, so where the caller stops does not matter.

    Returns (Block, log arrays, log length, status); status <= -3: particle -3 - status met undefined turbulence.
    """
    ballistic = phys.ballistic
    periods = (phys.lateral_period, phys.vertical_period, phys.lateral_period)
    lat = phys.lateral_period
    vert = phys.vertical_period
    s_t0 = state.t0
    s_x0 = state.x0
    s_v0 = state.v0
    s_a = state.a
    s_tau = state.tau
    s_d = state.diameter
    s_stamp = state.stamp
    s_te = state.t_eddy
    s_tr = state.t_refresh
    (p, reserve, ncell, inv, lo, cell_xyz, cell_start, cell_items, pi, pj, nb_start, nb_list,
     ov_head, ov_next, ov_val, n_ov, ht, hd, scal, ints) = blk
    t0 = scal[0]
    t1 = scal[1]
    d_max = scal[2]
    w0 = scal[4]
    w1 = scal[5]
    w2 = scal[6]
    r_max = scal[7]
    hn = ints[0]
    ov_n = ints[1]
    n_pairs = 0
    status = 0
    # the event loop
    touched = np.empty(2, np.int64)
    while hn > 0 and ht[0] < t_stop:
        t = ht[0]
        kind = hd[0, 0]
        a = hd[0, 1]
        b = hd[0, 2]
        sa = hd[0, 3]
        sb = hd[0, 4]
        hn = _heap_pop(ht, hd, hn)
        if s_stamp[a] != sa:
            continue
        if kind == KIND_RECHECK:
            if s_stamp[b] == sb:
                if hn + 1 > ht.shape[0]:
                    ht, hd = _heap_grow(ht, hd)
                hn = _predict_into(s_t0, s_x0, s_v0, s_a, s_tau, s_d, s_stamp, ballistic, lat, vert, a, b, t, t1,
                                   counters, ht, hd, hn)
            continue
        if kind == KIND_OWN:
            if not own_event(state, a, t, phys):
                status = -3 - a
                break
            counters[C_OWN] += 1
            touched[0] = a
            n_touched = 1
        else:
            if s_stamp[b] != sb:
                continue
            move_to(state, a, t, ballistic)
            move_to(state, b, t, ballistic)
            gn = resolve(state, a, b, t, phys)
            if not gn > 0.0:
                counters[C_SKIPPED] += 1
                continue
            counters[C_COLLISIONS] += 1
            state.collision_count[a] += 1
            state.collision_count[b] += 1
            set_drag(state, a, phys.drag_mode, phys.nu)
            set_drag(state, b, phys.drag_mode, phys.nu)
            if separate_pressed(state, a, b, phys.contact_duration, ballistic, phys.lateral_period,
                                phys.vertical_period):
                counters[C_PRESSED] += 1
                set_drag(state, a, phys.drag_mode, phys.nu)
                set_drag(state, b, phys.drag_mode, phys.nu)
            for q in (a, b):
                state.t_refresh[q] = t + phys.refresh
                state.stamp[q] += 1
            if phys.record:
                if n_log == log_t.shape[0]:
                    size2 = 2 * n_log + 1024
                    lt = np.empty(size2)
                    li = np.empty(size2, np.int64)
                    lj = np.empty(size2, np.int64)
                    lt[:n_log] = log_t[:n_log]
                    li[:n_log] = log_i[:n_log]
                    lj[:n_log] = log_j[:n_log]
                    log_t, log_i, log_j = lt, li, lj
                log_t[n_log] = t
                log_i[n_log] = min(a, b)
                log_j[n_log] = max(a, b)
                n_log += 1
            touched[0] = a
            touched[1] = b
            n_touched = 2
        # a new trajectory may travel further than the reserve the candidates were found with
        for q in range(n_touched):
            i = touched[q]
            off2 = 0.0
            for c in range(3):
                w = w0 if c == 0 else (w1 if c == 1 else w2)
                off2 += (state.x0[i, c] - p[i, c] - w * (t - t0)) ** 2   # x0 is at time t (re-based)
            need = math.sqrt(off2) + _travel_bound(s_t0, s_v0, s_a, s_tau, i, t, w0, w1, w2, t1 - t, ballistic)
            if need > reserve[i]:
                reserve[i] = 1.5 * need
                counters[C_REQUERIES] += 1
                # every partner, slow or fast, lies within d_max + reserve_i + the largest reserve of the block
                r_max = max(r_max, reserve[i])
                m0 = n_pairs
                pi, pj, n_pairs = _scan_far_into(s_d, p, reserve, math.inf, periods, ncell, inv, lo, cell_xyz, cell_start,
                                            cell_items, i, d_max + reserve[i] + r_max, False, pi, pj, n_pairs)
                for q2 in range(m0, n_pairs):
                    j = pj[q2]
                    if not _neighbours_contain(nb_start, nb_list, ov_head, ov_next, ov_val, i, j):
                        ov_next, ov_val, ov_n = _ov_add(ov_head, ov_next, ov_val, ov_n, i, j)
                        ov_next, ov_val, ov_n = _ov_add(ov_head, ov_next, ov_val, ov_n, j, i)
                        n_ov[i] += 1
                        n_ov[j] += 1
                n_pairs = m0
        for q in range(n_touched):
            i = touched[q]
            other = touched[0] if q == 1 else -1
            # capacity for every partner of i plus its own event
            need_cap = hn + (nb_start[i + 1] - nb_start[i]) + n_ov[i] + 1
            while need_cap > ht.shape[0]:
                ht, hd = _heap_grow(ht, hd)
            for r in range(nb_start[i], nb_start[i + 1]):
                j = nb_list[r]
                if j != other:
                    hn = _predict_into(s_t0, s_x0, s_v0, s_a, s_tau, s_d, s_stamp, ballistic, lat, vert, i, j, t, t1,
                                       counters, ht, hd, hn)
            r = ov_head[i]
            while r >= 0:
                j = ov_val[r]
                if j != other:
                    hn = _predict_into(s_t0, s_x0, s_v0, s_a, s_tau, s_d, s_stamp, ballistic, lat, vert, i, j, t, t1,
                                       counters, ht, hd, hn)
                r = ov_next[r]
            t_own = min(s_te[i], s_tr[i])
            if t_own < t1:
                hn = _heap_push(ht, hd, hn, t_own, KIND_OWN, i, -1, s_stamp[i], 0)
    scal[7] = r_max
    ints[0] = hn
    ints[1] = ov_n
    blk = Block(p, reserve, ncell, inv, lo, cell_xyz, cell_start, cell_items, pi, pj, nb_start,
                nb_list, ov_head, ov_next, ov_val, n_ov, ht, hd, scal, ints)
    return blk, log_t, log_i, log_j, n_log, status


# block length control: lengthen while the blocks find few candidate pairs per particle, shorten when many
PAIRS_LOW = 0.3
PAIRS_HIGH = 0.8


@nb.njit(cache=True)
def run_colliding(state, phys, obs, k, k_stop, t, t_end, dt_sample, block, counters, log_t, log_i, log_j, n_log,
                  blk, has_blk, ctl):
    """Advance colliding particles from t to t_end, taking samples k < k_stop at k * dt_sample.

    A block is built at the end of the previous one and may span samples (its events are processed up to each sample
    time, the sample is taken, and the block goes on). Its length ctl[0] adapts to the work: longer while blocks find
    fewer than PAIRS_LOW candidate pairs per particle, shorter above PAIRS_HIGH, never above ``block``
    (Params.collision_block). Nothing here depends on t_end: a block cut by t_end is carried over in ``blk`` and
    continued by the next call, so the result does not depend on how often the caller stops. A sample whose time
    exceeds the current time by round-off only (3 * 0.1 > 0.3) is taken there.

    Returns (next sample index, log arrays, log length, block, block in progress, status);
    status <= -3 names a bad particle (-3 - index).
    """
    n = state.t0.shape[0]
    while True:
        if has_blk:
            t_stop = min(t_end, blk.scal[1])
            if k < k_stop:
                t_stop = min(t_stop, k * dt_sample)
            if t_stop > t:
                blk, log_t, log_i, log_j, n_log, status = process_block(state, phys, blk, t_stop, counters, log_t,
                                                                         log_i, log_j, n_log)
                if status < 0:
                    return k, log_t, log_i, log_j, n_log, blk, has_blk, status
                t = t_stop
            if t >= blk.scal[1]:
                has_blk = False
                t = blk.scal[1]
        if k < k_stop and k * dt_sample <= t + 1e-12 * abs(t):
            if n >= PARALLEL_SAMPLE:
                sample_pass(state, phys, obs, k, k * dt_sample)
            else:
                sample_pass_serial(state, phys, obs, k, k * dt_sample)
            obs.collisions[k] = counters[C_COLLISIONS]
            k += 1
            continue
        if not t < t_end:
            return k, log_t, log_i, log_j, n_log, blk, has_blk, 0
        if has_blk:
            continue
        span = min(ctl[0], block)
        while True:
            pairs_before = counters[C_PAIRS]
            ok, blk = build_block(state, phys, t, t + span, counters)
            if ok:
                break
            span *= 0.5   # too long for the periodic box: the reserves must stay well below a period
        per_particle = (counters[C_PAIRS] - pairs_before) / n
        if per_particle < PAIRS_LOW:
            ctl[0] = min(span * 1.25, block)
        elif per_particle > PAIRS_HIGH:
            ctl[0] = span * 0.8
        else:
            ctl[0] = span
        has_blk = True


class Collider:
    """The Python side of the collision engine: counters, the collision log, the block loop."""

    def __init__(self, sim):
        self.sim = sim
        self.block = _empty_block(1)
        self.block_in_progress = False
        self.control = np.array([min(5e-4, sim.params.collision_block)])   # s, the next block's length
        self.counters = np.zeros(N_COUNTERS, np.int64)
        self.log_t = np.zeros(1024)
        self.log_i = np.zeros(1024, np.int64)
        self.log_j = np.zeros(1024, np.int64)
        self.n_log = 0

    def run(self, k, k_stop, t_end):
        sim = self.sim
        (k, self.log_t, self.log_i, self.log_j, self.n_log, self.block, self.block_in_progress,
         status) = run_colliding(sim._state, sim._phys, sim._obs, k, k_stop, sim._time, t_end,
                                 sim.params.sample_interval, sim.params.collision_block, self.counters, self.log_t,
                                 self.log_i, self.log_j, self.n_log, self.block, self.block_in_progress,
                                 self.control)
        if status < 0:
            raise RuntimeError(sim._undefined_turbulence(-3 - status))
        return k

    def log(self):
        out = np.zeros(self.n_log, dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
        out["time"] = self.log_t[:self.n_log]
        out["i"] = self.log_i[:self.n_log]
        out["j"] = self.log_j[:self.n_log]
        return out

    def counter_dict(self):
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self.counters)}
