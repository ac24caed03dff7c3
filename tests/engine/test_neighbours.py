"""The engine's cell-grid pair search (engine.neighbours) against all pairs checked by numpy.

Reference: every pair (i < j) with |minimum image of p_j - p_i| <= extent_i + extent_j, from the full distance matrix.
Cases: random points and extents in boxes that are periodic in none, some or all dimensions, with periods of one
cell (minimum image pair by pair), of three cells (every cell a neighbour of every other across the boundary) and of
many, points given outside the box (the grid wraps them), and cells from exactly the largest cut to 1.5 times it.
Exact comparison of the pair sets: a pair search is right or wrong, there is no tolerance.
"""

import numpy as np
import pytest

from engine.neighbours import build_grid, new_grid, pairs_within, scan_far_into, sweep


def pair_grid(p, extent, cell, periods):
    """The grid of engine.neighbours over p, and its sweep: (pi, pj, n, grid)."""
    g = new_grid(len(p))
    build_grid(g, np.asarray(p, float), np.asarray(extent, float), float(cell), np.asarray(periods, float))
    cap = 1
    while True:
        pi = np.zeros(cap, np.int64)
        pj = np.zeros(cap, np.int64)
        n = sweep(g, pi, pj, cap)
        if n <= cap:
            return pi, pj, n, g
        cap = n   # the sweep reports the room it needed: again with exactly that much


def all_pairs(p, extent, periods):
    d = p[None, :, :] - p[:, None, :]
    for c in range(3):
        if periods[c] > 0:
            d[..., c] -= periods[c] * np.round(d[..., c] / periods[c])
    close = np.sqrt((d ** 2).sum(-1)) <= extent[:, None] + extent[None, :]
    i, j = np.nonzero(np.triu(close, 1))
    return set(zip(i.tolist(), j.tolist()))


def grid_pairs(p, extent, cell, periods):
    pi, pj, n = pair_grid(p, extent, cell, periods)[:3]
    a = np.minimum(pi[:n], pj[:n])
    b = np.maximum(pi[:n], pj[:n])
    found = list(zip(a.tolist(), b.tolist()))
    assert len(set(found)) == n, "a pair was reported twice"
    return set(found)


@pytest.mark.parametrize("seed", range(6))
def test_pair_grid_finds_exactly_the_close_pairs(seed):
    rng = np.random.default_rng(seed)
    for trial in range(40):
        n = int(rng.integers(2, 250))
        side = rng.uniform(1.0, 5.0)
        periods = np.array([side if rng.random() < 0.6 else 0.0,
                            side * rng.uniform(0.5, 2.0) if rng.random() < 0.5 else 0.0,
                            side if rng.random() < 0.6 else 0.0])
        box = np.where(periods > 0, periods, side)
        p = rng.uniform(0, 1, (n, 3)) * box
        if rng.random() < 0.3:
            p += rng.integers(-3, 4, 3) * box          # images of the box: the grid must wrap them
        extent = rng.uniform(0.01, 0.15, n) * side / rng.choice([1, 2, 5, 10])
        cell = 2 * extent.max() * rng.uniform(1.0, 1.5)
        ncell = pair_grid(p, extent, cell, periods)[3].ncell
        got = grid_pairs(p, extent, cell, periods)
        want = all_pairs(p, extent, periods)
        assert got == want, (f"trial {trial}: n = {n}, periods {periods.tolist()}, cells {ncell.tolist()}: "
                             f"{len(got - want)} extra, {len(want - got)} missed")


def test_pair_grid_finds_wide_pairs_in_adjacent_cells():
    """Cuts up to 0.45 of the period but cells as small as 0.2 of it: pair_grid's contract for pairs wider than a cell
    is that those in the same or adjacent cells (minimum image) are found; the engine relies on it for the fast
    particles. Reference: all close pairs from numpy, kept where the cells it reports (cell_xyz) are adjacent. Periods
    of 3, 4 and 5 cells exercise the case where every cell is a neighbour of every other across the boundary."""
    rng = np.random.default_rng(11)
    for trial in range(200):
        n = int(rng.integers(2, 60))
        period = 1.0
        periods = np.array([period if rng.random() < 0.7 else 0.0, period if rng.random() < 0.5 else 0.0,
                            period if rng.random() < 0.7 else 0.0])
        p = rng.uniform(0, 1, (n, 3)) * period
        cell = period / rng.choice([3.0, 4.0, 5.0, 3.5])
        extent = rng.uniform(0.0, 0.225, n) * period
        g = pair_grid(p, extent, cell, periods)[3]
        ncell, cell_xyz = g.ncell, g.cell_xyz[:n]
        near = np.ones((n, n), bool)
        for c in range(3):
            dd = np.abs(cell_xyz[:, c][:, None] - cell_xyz[:, c][None, :])
            if periods[c] > 0:
                dd = np.minimum(dd, ncell[c] - dd)
            near &= dd <= 1
        want = {(i, j) for i, j in all_pairs(p, extent, periods) if near[i, j]}
        got = grid_pairs(p, extent, cell, periods)
        assert want <= got, (f"trial {trial}: periods {periods.tolist()}, cells {ncell.tolist()}: missed "
                             f"{sorted(want - got)[:5]}")
        assert got <= all_pairs(p, extent, periods), f"trial {trial}: reported pairs farther than their cut"


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("skip_near", [False, True])
def test_far_scan_finds_every_partner_within_reach(seed, skip_near):
    """engine.neighbours.scan_far_into, the search of one particle's partners far out on the grid (fast particles at
    a block's build, reserve re-searches in a block), against numpy: every j != i with |minimum image of p_j - p_i|
    <= (d_i + d_j)/2 + r_i + r_j, for a search radius that covers the largest such cut; with skip_near, less those in
    the same or adjacent cells (the stencil pass finds them). Grids periodic in none, some or all dimensions; the pair
    buffers start with room for one pair, so that the scan must make room and search again. Exact set comparison."""
    rng = np.random.default_rng(100 + seed)
    for trial in range(30):
        n = int(rng.integers(2, 300))
        side = rng.uniform(1.0, 4.0)
        periods = np.array([side if rng.random() < 0.6 else 0.0, side if rng.random() < 0.5 else 0.0,
                            side if rng.random() < 0.6 else 0.0])
        box = np.where(periods > 0, periods, side)
        p = rng.uniform(0, 1, (n, 3)) * box + rng.integers(-2, 3, 3) * box * (periods > 0)
        diameter = rng.uniform(0.005, 0.02, n) * side
        reserve = rng.uniform(0.0, 0.05, n) * side
        i = int(rng.integers(n))
        reserve[i] = rng.uniform(0.05, 0.25) * side                  # a fast particle: a wide search
        cell = (diameter.max() + 2 * np.sort(reserve)[-2]) * rng.uniform(1.0, 1.3)
        g = pair_grid(p, 0.5 * diameter + reserve, cell, periods)[3]
        ncell, cell_xyz = g.ncell, g.cell_xyz
        reach = diameter.max() + reserve[i] + np.delete(reserve, i).max()
        pi = np.zeros(1, np.int64)
        pj = np.zeros(1, np.int64)
        pi, pj, m = scan_far_into(diameter, p, reserve, np.inf, (periods[0], periods[1], periods[2]), g.ncell, g.inv,
                                  g.lo, g.cell_xyz, g.cell_start, g.cell_items, np.arange(n), np.zeros(n, np.int64), i,
                                  reach, skip_near, pi, pj, 0)
        assert np.all(pi[:m] == i)
        got = pj[:m].tolist()
        assert len(set(got)) == m, "a partner was reported twice"
        d = p - p[i]
        for c in range(3):
            if periods[c] > 0:
                d[:, c] -= periods[c] * np.round(d[:, c] / periods[c])
        close = np.sqrt((d ** 2).sum(1)) <= 0.5 * (diameter + diameter[i]) + reserve + reserve[i]
        close[i] = False
        if skip_near:
            gap = np.abs(cell_xyz - cell_xyz[i])
            gap = np.where(periods > 0, np.minimum(gap, ncell - gap), gap)
            close &= ~np.all(gap <= 1, axis=1)
        want = set(np.nonzero(close)[0].tolist())
        assert set(got) == want, (f"trial {trial}: n = {n}, periods {periods.tolist()}, cells {ncell.tolist()}: "
                                  f"{len(set(got) - want)} extra, {len(want - set(got))} missed")


def test_pairs_within_is_the_same_search_in_one_call():
    """engine.neighbours.pairs_within (the one-call search that benchmarks time against cKDTree and freud) against
    numpy on a periodic box and an open one. Exact set comparison."""
    rng = np.random.default_rng(21)
    for periods in (np.array([2.0, 0.0, 2.0]), np.zeros(3), np.array([3.0, 3.0, 3.0])):
        n = 400
        p = rng.uniform(0, 2.0, (n, 3))
        extent = rng.uniform(0.02, 0.1, n)
        pi, pj = pairs_within(p, extent, periods)
        got = set(zip(np.minimum(pi, pj).tolist(), np.maximum(pi, pj).tolist()))
        assert len(got) == len(pi)
        assert got == all_pairs(p, extent, periods)


@pytest.mark.parametrize("seed", range(3))
def test_k_nearest_against_numpy(seed):
    """engine.neighbours.k_nearest (the stepped collision detection's "k nearest" rule) against a full distance
    matrix: the same neighbour sets (ties aside: distances are random floats) and distances, for boxes periodic in
    none, some or all axes, cells smaller and larger than the k-th neighbour distance, and points spread evenly or in a
    dense core with a sparse halo."""
    from engine.neighbours import k_nearest

    rng = np.random.default_rng(200 + seed)
    for trial in range(12):
        n = int(rng.integers(15, 400))
        side = rng.uniform(1.0, 3.0)
        periods = np.array([side if rng.random() < 0.6 else 0.0, side if rng.random() < 0.5 else 0.0,
                            side if rng.random() < 0.6 else 0.0])
        p = rng.uniform(0, side, (n, 3))
        if trial % 3 == 2:
            # a dense core and a sparse halo, as a spreading puff: the grid widens for the core
            core = rng.random(n) < 0.8
            p[core] = np.clip(0.5 * side + rng.normal(0.0, 0.02 * side, (int(core.sum()), 3)), 0.0, side * 0.999)
        k = int(rng.choice([1, 2, 6, 12]))
        cell = side * rng.uniform(0.05, 0.4)
        nbr, dist = k_nearest(p, k, periods, cell)
        d = p[None, :, :] - p[:, None, :]
        for c in range(3):
            if periods[c] > 0:
                d[..., c] -= periods[c] * np.round(d[..., c] / periods[c])
        r = np.sqrt((d ** 2).sum(-1))
        np.fill_diagonal(r, np.inf)
        want = np.argsort(r, axis=1)[:, :k]
        assert np.array_equal(np.sort(nbr, axis=1), np.sort(want, axis=1)), f"trial {trial}: other neighbours"
        np.testing.assert_allclose(dist, np.take_along_axis(r, want, axis=1), rtol=1e-12)
