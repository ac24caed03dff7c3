"""Neighbour search: all pairs of particles whose balls overlap, with a cell grid (periodic where the domain is).

Each particle i has a ball (centre p_i, radius e_i); a pair is a candidate when |p_j - p_i| <= e_i + e_j (minimum
periodic image). The grid's cells are at least 2 e wide for the particles it is sized for, so those pairs lie in the
same or adjacent cells, and a half-stencil sweep (13 neighbour cells and the own cell) finds each pair once, in the
same order every time. Particles with larger balls find their partners with :func:`scan_far`, which visits only the
cells that a ball of the search radius touches. A periodic dimension with fewer than 4 cells is one cell (pairs
there are measured by their minimum image); the grid holds at most 8N + 64 cells (wider cells otherwise).

The grid is a workspace allocated once for N particles (:func:`new_grid`) and rebuilt in place
(:func:`build_grid`); :func:`pairs_within` is the same search in one call, for tests, benchmarks and the
release's overlap check.
"""

import math
from typing import NamedTuple

import numpy as np

from .jit import kernel


class Grid(NamedTuple):
    """A cell grid over N points (arrays allocated once, rebuilt in place)."""
    ncell: np.ndarray        # (3,) int64 cells per axis
    inv: np.ndarray          # (3,) 1/m, cells per metre
    lo: np.ndarray           # (3,) m, grid origin of the open axes
    periods: np.ndarray      # (3,) m, 0 = open
    per: np.ndarray          # (3,) bool, periodic axis of 4 or more cells (neighbours across the boundary: one period)
    one: np.ndarray          # (3,) bool, periodic axis of one cell (pairs by their minimum image)
    cell_xyz: np.ndarray     # (N, 3) int64, the cell of each point
    cell_of: np.ndarray      # (N,) int64, its linear index
    cell_start: np.ndarray   # (8N + 65,) int64, start of each cell in cell_items (prefix sums of the counts)
    fill: np.ndarray         # (8N + 64,) int64, scratch of the counting sort
    cell_items: np.ndarray   # (N,) int64, the points in cell order
    wrapped: np.ndarray      # (N, 3) m, the positions wrapped into the periodic box
    sp: np.ndarray           # (N, 3) m, their positions (wrapped into the periodic box) in cell order
    sr: np.ndarray           # (N,) m, their ball radii in cell order
    total: np.ndarray        # (1,) int64, number of cells in use


def new_grid(n) -> Grid:
    cells = 8 * n + 64
    return Grid(np.ones(3, np.int64), np.ones(3), np.zeros(3), np.zeros(3), np.zeros(3, np.bool_),
                np.zeros(3, np.bool_), np.zeros((n, 3), np.int64), np.zeros(n, np.int64),
                np.zeros(cells + 1, np.int64), np.zeros(cells, np.int64), np.zeros(n, np.int64), np.zeros((n, 3)),
                np.zeros((n, 3)), np.zeros(n), np.zeros(1, np.int64))


@kernel()
def extended(a, n, size):
    """A copy of a[:n] in a new int64 array of ``size`` (explicit copies: slice assignments cost seconds of
    compilation)."""
    b = np.empty(size, np.int64)
    for q in range(n):
        b[q] = a[q]
    return b


@kernel()
def minimum_image(d, period):
    """The coordinate difference ``d`` (m) brought to its nearest periodic image (period 0: open axis)."""
    if period > 0.0:
        return d - period * math.floor(d / period + 0.5)
    return d


@kernel(_nrt=False)
def build_grid(g, p, extent, cell, periods):
    """Sort the points p (N, 3) with ball radii ``extent`` (N,) into grid ``g`` with cells at least ``cell`` (m) wide;
    ``periods`` (3,) m, 0 = open. Returns the sweep's work (about the sum of squared cell counts)."""
    n = p.shape[0]
    max_cells = g.fill.shape[0]
    lo = g.lo
    hi0 = -math.inf
    hi1 = -math.inf
    hi2 = -math.inf
    lo[0] = math.inf
    lo[1] = math.inf
    lo[2] = math.inf
    for i in range(n):   # one pass over the rows (a column's min() is a strided pass each)
        x = p[i, 0]
        y = p[i, 1]
        z = p[i, 2]
        lo[0] = min(lo[0], x)
        lo[1] = min(lo[1], y)
        lo[2] = min(lo[2], z)
        hi0 = max(hi0, x)
        hi1 = max(hi1, y)
        hi2 = max(hi2, z)
    ncell = g.ncell
    inv = g.inv
    while True:
        total = 1
        for c in range(3):
            g.periods[c] = periods[c]
            if periods[c] > 0.0:
                # a periodic axis of fewer than 4 cells is one cell: with 3, cells 0 and 2 are neighbours only across
                # the boundary, and a pair whose cut exceeds L/3 there may be nearest through the other side
                ncell[c] = int(periods[c] / cell)
                if ncell[c] < 4:
                    ncell[c] = 1
                inv[c] = ncell[c] / periods[c]
            else:
                hi = hi0 if c == 0 else (hi1 if c == 1 else hi2)
                ncell[c] = int((hi - lo[c]) / cell) + 1
                inv[c] = 1.0 / cell
            total *= ncell[c]
        if total <= max_cells:
            break
        cell *= 1.2
    g.total[0] = total
    for c in range(3):
        g.per[c] = periods[c] > 0.0
        g.one[c] = g.per[c] and ncell[c] == 1
    cell_start = g.cell_start
    for k in range(total + 1):
        cell_start[k] = 0
    for i in range(n):
        for c in range(3):
            x = p[i, c]
            if periods[c] > 0.0:
                x -= periods[c] * math.floor(x / periods[c])
                k = int(x * inv[c])
            else:
                k = int((x - lo[c]) * inv[c])
            g.wrapped[i, c] = x
            g.cell_xyz[i, c] = min(max(k, 0), ncell[c] - 1)
        k = (g.cell_xyz[i, 0] * ncell[1] + g.cell_xyz[i, 1]) * ncell[2] + g.cell_xyz[i, 2]
        g.cell_of[i] = k
        cell_start[k + 1] += 1
    work = 0
    for k in range(total):
        m = cell_start[k + 1]
        work += m * m
        cell_start[k + 1] = m + cell_start[k]
        g.fill[k] = cell_start[k]
    # points in cell order, with their wrapped positions and radii: contiguous memory for the sweep
    for i in range(n):
        k = g.cell_of[i]
        q = g.fill[k]
        g.fill[k] = q + 1
        g.cell_items[q] = i
        for c in range(3):
            g.sp[q, c] = g.wrapped[i, c]
        g.sr[q] = extent[i]
    return work


@kernel(_nrt=False)
def sweep(g, out_i, out_j, cap):
    """The half-stencil sweep of grid ``g``: pairs (i, j) of points in the same or adjacent cells with
    |p_j - p_i| <= e_i + e_j, written to out_i/out_j[:cap]. Returns their number (above cap: only cap were written;
    sweep again with more room)."""
    return sweep_rows(np.int64(0), g.ncell[0] * g.ncell[1], g.sp, g.sr, g.cell_start, g.cell_items, g.ncell, g.per,
                       g.one, g.periods, out_i, out_j, np.int64(0), cap)


@kernel()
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


@kernel()
def _slab_gap(u, k, inv, all_cells):
    """Distance (m) from continuous cell coordinate u to the cell slab [k, k + 1) along one axis."""
    if all_cells:
        return 0.0
    return max(k - u, u - (k + 1), 0.0) / inv


@kernel(_nrt=False)
def cell_index(x, y, z, ncell, inv, lo, periods):
    """The linear index of the grid cell that holds point (x, y, z) (wrapped into the periodic box; clipped to the
    grid along open axes)."""
    k = 0
    for c in range(3):
        v = x if c == 0 else (y if c == 1 else z)
        if periods[c] > 0.0:
            v -= periods[c] * math.floor(v / periods[c])
            kc = int(v * inv[c])
        else:
            kc = int((v - lo[c]) * inv[c])
        kc = min(max(kc, 0), ncell[c] - 1)
        k = k * ncell[c] + kc
    return k


@kernel(_nrt=False)
def scan_linked(diameter, p, reserve, periods, ncell, inv, lo, head, nxt, item, ver, version, i, reach, pi, pj,
                n_pairs):
    """scan_far over a grid of linked lists (the same cells as a Grid; head[cell] -> slot, nxt[slot] -> slot, -1 ends
    a list; slot -> item[slot] at version ver[slot], valid while version[item] is still ver): candidates of particle i
    among the valid entries of the cells that the ball of radius ``reach`` around it touches. Returns the new count
    (above the room: only those that fitted were written)."""
    n0 = ncell[0]
    n1 = ncell[1]
    n2 = ncell[2]
    ux, x_lo, x_hi, x_all = _axis_range(p[i, 0], lo[0], inv[0], n0, periods[0], reach)
    uy, y_lo, y_hi, y_all = _axis_range(p[i, 1], lo[1], inv[1], n1, periods[1], reach)
    uz, z_lo, z_hi, z_all = _axis_range(p[i, 2], lo[2], inv[2], n2, periods[2], reach)
    for kx in range(x_lo, x_hi + 1):
        cx = kx % n0 if periods[0] > 0.0 else kx
        for ky in range(y_lo, y_hi + 1):
            cy = ky % n1 if periods[1] > 0.0 else ky
            for kz in range(z_lo, z_hi + 1):
                cz = kz % n2 if periods[2] > 0.0 else kz
                q = head[(cx * n1 + cy) * n2 + cz]
                while q >= 0:
                    j = item[q]
                    if j != i and ver[q] == version[j]:
                        dx = minimum_image(p[j, 0] - p[i, 0], periods[0])
                        dy = minimum_image(p[j, 1] - p[i, 1], periods[1])
                        dz = minimum_image(p[j, 2] - p[i, 2], periods[2])
                        cut = 0.5 * (diameter[i] + diameter[j]) + reserve[i] + reserve[j]
                        if dx * dx + dy * dy + dz * dz <= cut * cut:
                            if n_pairs < pi.shape[0]:
                                pi[n_pairs] = i
                                pj[n_pairs] = j
                            n_pairs += 1
                    q = nxt[q]
    return n_pairs


@kernel(_nrt=False)
def scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, ids, moved, i,
              reach, skip_near, pi, pj, n_pairs):
    """Candidates of particle i among the particles of the cells that the ball of radius ``reach`` around it touches,
    appended to pi/pj from n_pairs. Returns the new count; where it exceeds the room, only those that fitted were
    written (see scan_far_into). Allocates nothing (called per particle: no reference counting, see _nrt).

    ids maps the grid's points to particles (a grid over a subset of the particles); cell_xyz[i] is read only with
    skip_near; particles with moved > 0 are left out (their entry in this grid no longer holds them). r_skip: partners of a larger reserve are left out (at a block's build: the fast ones, found on their own grid;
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
                    j = ids[cell_items[q]]
                    if j == i or reserve[j] > r_skip or moved[j] > 0:
                        continue
                    dx = minimum_image(p[j, 0] - xi, l0)
                    dy = minimum_image(p[j, 1] - yi, l1)
                    dz = minimum_image(p[j, 2] - zi, l2)
                    cut = 0.5 * (diameter[i] + diameter[j]) + reserve[i] + reserve[j]
                    if dx * dx + dy * dy + dz * dz <= cut * cut:
                        if n_pairs < pi.shape[0]:
                            pi[n_pairs] = i
                            pj[n_pairs] = j
                        n_pairs += 1
                kz += run
    return n_pairs


@kernel(_nrt=False)
def sweep_rows(r0, r1, sp, sr, cell_start, cell_items, ncell, per, one, periods, out_i, out_j, off, cap):
    """Pairs of the half-stencil sweep (see :func:`sweep`) for the particles in (x, y) rows r0..r1-1 (row = cx n_y + cy), written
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


@kernel()
def scan_far_into(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, ids, moved,
                  i, reach, skip_near, pi, pj, n_pairs):
    """scan_far with room made as needed. Returns (pi, pj, n_pairs)."""
    m = scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, ids, moved, i,
                 reach, skip_near, pi, pj, n_pairs)
    if m > pi.shape[0]:
        size = max(2 * pi.shape[0], m + 1024)
        pi = extended(pi, n_pairs, size)
        pj = extended(pj, n_pairs, size)
        m = scan_far(diameter, p, reserve, r_skip, periods, ncell, inv, lo, cell_xyz, cell_start, cell_items, ids,
                     moved, i, reach, skip_near, pi, pj, n_pairs)
    return pi, pj, m


def pairs_within(p, extent, periods):
    """All pairs (i < j order as found) with |p_j - p_i| <= extent_i + extent_j (minimum image): (pi, pj) arrays.

    p (N, 3) m; extent (N,) m; periods (3,) m, 0 = open. Cells are sized for the largest extent. From Python: the
    grid is made here (compiled code calls :func:`pairs_in_grid` with :func:`new_grid_nb`), so that a run that
    never calls it from compiled code does not compile new_grid_nb (about 1.4 s)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    return pairs_in_grid(new_grid(p.shape[0]), p, np.ascontiguousarray(extent, dtype=np.float64),
                         np.ascontiguousarray(periods, dtype=np.float64))


@kernel()
def pairs_in_grid(g, p, extent, periods):
    """:func:`pairs_within` with the grid ``g`` given (room for N points)."""
    n = p.shape[0]
    e_max = 0.0
    for i in range(n):
        e_max = max(e_max, extent[i])
    build_grid(g, p, extent, max(2.0 * e_max, 1e-300), periods)
    cap = 4 * n + 1024
    while True:
        out_i = np.empty(cap, np.int64)
        out_j = np.empty(cap, np.int64)
        m = sweep(g, out_i, out_j, cap)
        if m <= cap:
            return out_i[:m].copy(), out_j[:m].copy()
        cap = m


@kernel()
def new_grid_nb(n):
    """:func:`new_grid` inside compiled code."""
    cells = 8 * n + 64
    return Grid(np.ones(3, np.int64), np.ones(3), np.zeros(3), np.zeros(3), np.zeros(3, np.bool_),
                np.zeros(3, np.bool_), np.zeros((n, 3), np.int64), np.zeros(n, np.int64),
                np.zeros(cells + 1, np.int64), np.zeros(cells, np.int64), np.zeros(n, np.int64), np.zeros((n, 3)),
                np.zeros((n, 3)), np.zeros(n), np.zeros(1, np.int64))


@kernel()
def k_nearest(p, k, periods, cell):
    """The k nearest neighbours of every point (minimum image): (nbr (N, k) int64, dist (N, k)), nearest first; -1 and
    inf where fewer than k other points exist.

    A cell grid of width ``cell`` (a radius that holds about k points is a good choice); for each point the cells in
    growing cubic shells are scanned until k points are known that are nearer than the shell's inner radius (no
    unscanned cell can hold a nearer one), keeping the k nearest by insertion."""
    n = p.shape[0]
    g = new_grid_nb(n)
    ext = np.full(n, 0.5 * cell)
    build_grid(g, p, ext, cell, periods)
    n0 = g.ncell[0]
    n1 = g.ncell[1]
    n2 = g.ncell[2]
    nbr = np.full((n, k), -1, np.int64)
    dist = np.full((n, k), np.inf)
    max_shell = max(n0, max(n1, n2))
    width = min(1.0 / g.inv[0], min(1.0 / g.inv[1], 1.0 / g.inv[2]))    # the cells as built (they may be wider)
    for i in range(n):
        cx0 = g.cell_xyz[i, 0]
        cy0 = g.cell_xyz[i, 1]
        cz0 = g.cell_xyz[i, 2]
        found = 0
        for shell in range(max_shell + 1):
            # the cells at Chebyshev distance exactly `shell` from i's cell
            for dx in range(-shell, shell + 1):
                for dy in range(-shell, shell + 1):
                    for dz in range(-shell, shell + 1):
                        if max(abs(dx), max(abs(dy), abs(dz))) != shell:
                            continue
                        cx = cx0 + dx
                        cy = cy0 + dy
                        cz = cz0 + dz
                        if g.per[0] or g.one[0]:
                            if 2 * abs(dx) > n0 and n0 > 1:
                                continue      # seen from the other side
                            cx %= n0
                        elif cx < 0 or cx >= n0:
                            continue
                        if g.per[1] or g.one[1]:
                            if 2 * abs(dy) > n1 and n1 > 1:
                                continue
                            cy %= n1
                        elif cy < 0 or cy >= n1:
                            continue
                        if g.per[2] or g.one[2]:
                            if 2 * abs(dz) > n2 and n2 > 1:
                                continue
                            cz %= n2
                        elif cz < 0 or cz >= n2:
                            continue
                        kk = (cx * n1 + cy) * n2 + cz
                        for q in range(g.cell_start[kk], g.cell_start[kk + 1]):
                            j = g.cell_items[q]
                            if j == i:
                                continue
                            d0 = minimum_image(p[j, 0] - p[i, 0], periods[0])
                            d1 = minimum_image(p[j, 1] - p[i, 1], periods[1])
                            d2 = minimum_image(p[j, 2] - p[i, 2], periods[2])
                            r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                            if found < k or r < dist[i, k - 1]:
                                # insertion into the sorted row (a point seen twice through small periods once)
                                dup = False
                                for m in range(min(found, k)):
                                    if nbr[i, m] == j:
                                        dup = True
                                if dup:
                                    continue
                                m = min(found, k - 1)
                                while m > 0 and dist[i, m - 1] > r:
                                    dist[i, m] = dist[i, m - 1]
                                    nbr[i, m] = nbr[i, m - 1]
                                    m -= 1
                                dist[i, m] = r
                                nbr[i, m] = j
                                found += 1
            # every point not yet scanned lies further than shell cells (minus the position within i's cell)
            if found >= k and dist[i, k - 1] <= shell * width:
                break
    return nbr, dist
