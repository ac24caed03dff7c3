"""Coherent eddies (Params.eddy_model = "coherent", engine/partition.py) against references that are not the engine:
the partition written out again in tests/engine/brute_force.py (Partition), its closed-form two-point sharing
probability, the independent model's one-particle law, and the brute-force collision reference."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from engine import Params, Simulation
from engine.layout import T_EDDY

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import BruteForce, Partition  # noqa: E402
from test_collision_reference import assert_same_log, compare_logs, describe, lattice  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

M = 0.0254
HOMOGENEOUS = dict(turbulence_model="homogeneous", homogeneous_variance_lateral=0.04,
                   homogeneous_variance_streamwise=0.04, homogeneous_eddy_lifetime=0.01)   # L = 2 mm, T = 10 ms


def coherent(**changes):
    p = dict(collisions=False, eddy_model="coherent", stations=(), lag_window=0.0, sample_interval=1e-3)
    p.update(changes)
    return Params(**p)


def test_bad_eddy_model_is_refused():
    """A misspelt or non-string eddy_model, and the combinations the partition does not define, are refused with
    the field named."""
    for bad in ("coherant", "", None, 1):
        with pytest.raises(ValueError, match="Params.eddy_model"):
            Params(eddy_model=bad)
    with pytest.raises(ValueError, match="Params.eddy_crossing"):
        Params(eddy_model="coherent", eddy_crossing=False)
    with pytest.raises(ValueError, match="Params.vertical_period"):
        Params(eddy_model="coherent", vertical_period=0.01)
    with pytest.raises(ValueError, match="Params.mean_flow"):
        Params(eddy_model="coherent", mean_flow=-1.0)
    with pytest.raises(ValueError, match="Params.eddy_start"):
        Params(eddy_model="coherent", eddy_start="synchronised")
    Params(eddy_model="coherent", eddy_start="synchronised", **HOMOGENEOUS)   # defined for homogeneous turbulence


def _cell_holds(part, g, idx, x, t, margin):
    lo, hi, ys, ts = part.bounds(g, idx)
    shift = np.array([0.0, part.p.mean_flow * t, 0.0])
    inside = np.all(x >= lo + shift - margin) and np.all(x <= hi + shift + margin)
    return inside and ys[0] - margin <= x[1] <= ys[1] + margin and ts[0] <= t <= ts[1]


@pytest.mark.parametrize("rho,period", [(260.0, None), (8900.0, None), (8900.0, 0.005)],
                         ids=["hollow-glass", "copper", "copper-periodic"])
def test_seen_velocity_is_the_cell_at_the_position(rho, period):
    """Decaying turbulence, 1500 particles spread over 1 cm at y/M = 20, advanced to 30 and 200 ms: every particle
    sees the velocity of a cell of the partition (written again in brute_force.Partition) whose box, widened by the
    particle's radius (the margin by which a boundary is crossed), holds its centre; at least 95 % see exactly the
    cell holding their centre (the others are within a radius of a face: ~6 r / L = 3 % for hollow glass, which
    gathers at faces its two cells push it towards)."""
    rng = np.random.default_rng(1)
    n, d = 1500, 46.5e-6
    p = coherent(lateral_period=period)
    x = rng.uniform(0, 0.01, (n, 3)) + [0, 20 * M, 0]
    v = np.zeros((n, 3)) + [0, 6.3, 0]
    sim = Simulation.from_arrays(p, x, v, np.full(n, d), np.full(n, rho), seed=3)
    part = Partition(p, 3)
    for t in (0.0, 0.03, 0.2):
        snap = sim.advance(t).snapshot()
        exact = 0
        for k in range(n):
            pos = snap.position[k]
            g = part.generation(pos[1], t)
            idx = part.cell(g, pos, t)
            # the same cell's velocity up to round-off (the reference takes q^g where the engine takes e^(g ln q))
            if np.allclose(part.velocity(g, idx), snap.fluid_velocity_seen[k], rtol=1e-12, atol=1e-14):
                exact += 1
                continue
            # a neighbour (generation or cell) within a radius
            found = False
            for dg in (-1, 0, 1):
                for off in np.ndindex(3, 3, 3):
                    gi = g + dg
                    ii = part.cell(gi, pos, t) if dg else idx
                    ii = tuple(ii[c] + off[c] - 1 for c in range(3))
                    if (np.allclose(part.velocity(gi, ii), snap.fluid_velocity_seen[k], rtol=1e-12, atol=1e-14)
                            and _cell_holds(part, gi, ii, pos, t, 0.5 * d * (1 + 1e-9))):
                        found = True
                        break
                if found:
                    break
            assert found, f"particle {k} at t = {t}: its seen velocity is no cell's within a radius"
        print(f"\n[coherent seen velocity, rho {rho}, period {period}] t = {t}: {exact} of {n} in the cell holding "
              f"their centre; counters {sim.counters}")
        assert exact >= 0.95 * n


def test_two_point_correlation_matches_the_partition():
    """Homogeneous turbulence (cells of L = 2 mm, T = 10 ms), 4000 pairs of heavy 10 um particles released at
    random separations up to 2.5 L in random directions, the pairs 5 cm apart; snapshots at 6 times (6 generations):
    the share of pairs seeing the same velocity and the correlation of the lateral seen velocity, binned in
    separation, against the closed form prod_i max(0, 1 - |r_i| / L) averaged over the bin's pairs.
    Tolerances: 5 binomial sigma for the share (plus 1 % for the radius margin: 6 r / L = 1.5 %), 5 sigma of the
    correlation estimate ((1 + rho²) / n)^(1/2) for the correlation."""
    rng = np.random.default_rng(4)
    pairs = 4000
    p = coherent(gravity=0.0, **HOMOGENEOUS)
    part = Partition(p, 11)
    L = part.scales(0)[2][0]
    centres = np.stack(np.meshgrid(np.arange(20), np.arange(10), np.arange(20), indexing="ij"), -1).reshape(-1, 3)
    centres = centres[:pairs] * 0.05 + rng.uniform(0, 0.01, (pairs, 3))
    dirs = rng.normal(size=(pairs, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    sep = rng.uniform(0, 2.5 * L, pairs)[:, None] * dirs
    x = np.concatenate([centres, centres + sep]) + [0, 0.5, 0]
    n = len(x)
    v = np.zeros((n, 3)) + [0, 6.55, 0]
    sim = Simulation.from_arrays(p, x, v, np.full(n, 10e-6), np.full(n, 20000.0), seed=11)
    r_all, share, u1, u2 = [], [], [], []
    for t in (0.0, 0.012, 0.024, 0.036, 0.048, 0.060):
        snap = sim.advance(t).snapshot()
        a, b = snap.position[:pairs], snap.position[pairs:]
        ua, ub = snap.fluid_velocity_seen[:pairs], snap.fluid_velocity_seen[pairs:]
        r_all.append(b - a)
        share.append(np.all(ua == ub, axis=1))
        u1.append(ua[:, 0])
        u2.append(ub[:, 0])
    r_all = np.concatenate(r_all)
    share = np.concatenate(share)
    u1 = np.concatenate(u1)
    u2 = np.concatenate(u2)
    closed = np.array([part.share_probability(r) for r in r_all])
    dist = np.linalg.norm(r_all, axis=1)
    edges = np.linspace(0, 2.5 * L, 11)
    sigma = math.sqrt(p.homogeneous_variance_lateral)
    lines = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (dist >= lo) & (dist < hi)
        m = int(sel.sum())
        want = float(closed[sel].mean())
        got = float(share[sel].mean())
        corr = float(np.mean(u1[sel] * u2[sel])) / sigma ** 2
        tol_share = 5 * math.sqrt(max(want * (1 - want), 1e-4) / m) + 0.01
        tol_corr = 5 * math.sqrt((1 + want ** 2) / m)
        lines.append(f"r/L {lo / L:.2f}-{hi / L:.2f}: n {m}, closed form {want:.3f}, shared {got:.3f}, "
                     f"correlation {corr:.3f}")
        assert abs(got - want) <= tol_share, "\n".join(lines)
        assert abs(corr - want) <= tol_corr, "\n".join(lines)
    print("\n[coherent two-point]\n" + "\n".join(lines))
    assert closed[dist < 0.1 * L].mean() > 0.8 and closed[dist > 1.8 * L].mean() < 0.01


def test_one_particle_law_equals_the_independent_model():
    """Homogeneous turbulence: 1000 heavy particles 4 L apart (each in its own cell), snapshots 15 ms (> T) apart:
    the seen velocity's three components against the independent model's (same flow, same particles), two-sample
    Kolmogorov-Smirnov at 1e-6 (about 5 sigma), and the two variances within 5 sigma of each other. Then the first
    eddy's remaining life over 300 seeds: coherent (the generations' phase) against independent (the stationary
    start's phase) with eddy_crossing off in the independent model, both uniform on (0, T): two-sample KS at 1e-6 (a
    particle moving with the mean flow and no gravity, very heavy, never leaves its cell before the generation
    ends)."""
    g = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(10), indexing="ij"), -1).reshape(-1, 3)
    x = g * 0.008 + [0, 0.5, 0]
    n = len(x)
    v = np.zeros((n, 3)) + [0, 6.55, 0]
    samples = {}
    for model in ("independent", "coherent"):
        p = coherent(eddy_model=model, gravity=0.0, **HOMOGENEOUS)
        sim = Simulation.from_arrays(p, x, v, np.full(n, 10e-6), np.full(n, 20000.0), seed=2)
        rows = [sim.advance(t).snapshot().fluid_velocity_seen.copy() for t in np.arange(12) * 0.015]
        samples[model] = np.concatenate(rows) - [0, 6.55, 0]
    for c in range(3):
        ks = stats.ks_2samp(samples["independent"][:, c], samples["coherent"][:, c])
        print(f"\n[one-particle law] component {c}: KS p = {ks.pvalue:.3g}, variances "
              f"{samples['independent'][:, c].var():.5f} / {samples['coherent'][:, c].var():.5f}")
        assert ks.pvalue > 1e-6
        # the two models' time-weighted variances (an eddy that the particle crosses quickly, a fast one, is seen
        # for a shorter time in both: below 0.04 in both) within 5 sigma of each other
        var_i, var_c = samples["independent"][:, c].var(), samples["coherent"][:, c].var()
        assert abs(var_c - var_i) <= 5 * 0.04 * math.sqrt(2 / len(samples["coherent"])) * math.sqrt(2)
    T = HOMOGENEOUS["homogeneous_eddy_lifetime"]
    first = {"independent": [], "coherent": []}
    for seed in range(300):
        for model in first:
            p = coherent(eddy_model=model, gravity=0.0, eddy_crossing=(model == "coherent"), **HOMOGENEOUS)
            sim = Simulation.from_arrays(p, [[0, 0.5, 0]], [[0, 6.55, 0]], [10e-6], [1e6], seed=seed)
            first[model].append(sim._state.F[0, T_EDDY] / T)      # the end of the first eddy (t = 0 is its start)
    ks = stats.ks_2samp(first["independent"], first["coherent"])
    uni = stats.kstest(first["coherent"], "uniform")
    print(f"[first eddy's remaining life / T] KS two-sample p = {ks.pvalue:.3g}, coherent against uniform p = "
          f"{uni.pvalue:.3g} ({len(first['coherent'])} seeds)")
    assert ks.pvalue > 1e-6 and uni.pvalue > 1e-6


def test_same_run_however_advance_is_called():
    """Copper-like particles with collisions and coherent eddies: one advance call, and 29 irregular calls, give the
    same collision log and the same final state bit for bit."""
    x = lattice(8, 8, 8, 46.5e-6 * 2.0, (0, 20 * M, 0))
    n = len(x)
    v = np.zeros((n, 3)) + [0, 6.0, 0]
    p = coherent(collisions=True, record_collisions=True, lateral_period=8 * 46.5e-6 * 2.0, eddy_time_constant=0.03)
    args = (p, x, v, np.full(n, 46.5e-6), np.full(n, 8900.0))
    one = Simulation.from_arrays(*args, seed=5).advance(0.02)
    many = Simulation.from_arrays(*args, seed=5)
    for t in np.cumsum(np.random.default_rng(3).uniform(0.2, 1.8, 29)) / 29 * 0.02 * 0.999:
        many.advance(float(t))
    many.advance(0.02)
    a, b = one.snapshot(), many.snapshot()
    print(f"\n[coherent advance independence] {len(one.collision_log())} collisions, counters {one.counters}")
    assert len(one.collision_log()) > 0
    assert np.array_equal(one.collision_log(), many.collision_log())
    assert np.array_equal(a.position, b.position) and np.array_equal(a.fluid_velocity_seen, b.fluid_velocity_seen)


@pytest.mark.parametrize("case", ["homogeneous", "decaying"])
def test_same_run_however_advance_is_called_with_blocks_cut_short(case):
    """The brute-force cases, whose blocks end early and (decaying) are built again shorter: one advance call and
    17 irregular calls give the same collision log and final state bit for bit (where a block ends is decided by
    counts of the run itself, never by where a call stops)."""
    params, x, v, d, rho, t_end = {"homogeneous": case_homogeneous, "decaying": case_decaying}[case]()
    one = Simulation.from_arrays(params, x, v, d, rho, seed=0).advance(t_end)
    many = Simulation.from_arrays(params, x, v, d, rho, seed=0)
    stops = np.cumsum(np.random.default_rng(4).uniform(0.2, 1.8, 17))
    for t in stops / stops[-1] * t_end * 0.999:
        many.advance(float(t))
    many.advance(t_end)
    assert one.counters["blocks_ended_early"] > 0
    assert one.counters == many.counters
    assert np.array_equal(one.collision_log(), many.collision_log())
    assert np.array_equal(one.snapshot().position, many.snapshot().position)


def case_homogeneous():
    """125 spheres of 87 um, 1000 kg/m³, 3 % gaps, an open domain, homogeneous turbulence with cells of 0.15 mm
    (u' = 0.2 m/s, T = 0.75 ms), Schiller-Naumann drag, initial velocities perturbed by 0.01 m/s: the lattice spans
    about three cells per axis."""
    x = lattice(5, 5, 5, 87e-6 * 1.03, (0, 0.5, 0))
    n = len(x)
    # perturbed: particles of one cell would otherwise collide at identical times, in an order either may take
    v = np.random.default_rng(9).normal(0, 0.01, (n, 3)) + [0, 6.55, 0]
    p = coherent(collisions=True, record_collisions=True, turbulence_model="homogeneous",
                 homogeneous_variance_lateral=0.04, homogeneous_variance_streamwise=0.04,
                 homogeneous_eddy_lifetime=7.5e-4)
    return p, x, v, np.full(n, 87e-6), np.full(n, 1000.0), 3e-3


def case_decaying():
    """Hollow glass (46.5 um, 260 kg/m³) on a 6x6x6 lattice with 2 % gaps at y/M = 20 in the decaying flow with
    C = 0.01 (T_I ~ 0.8 ms, L_I ~ 0.15 mm, layers 1 % apart in y/M - xi0): cells, layers and collisions together."""
    rng = np.random.default_rng(8)
    x = lattice(6, 6, 6, 46.5e-6 * 1.02, (0, 20 * M, 0))
    n = len(x)
    v = rng.normal(0, 0.01, (n, 3)) + [0, 6.55 - 0.07, 0]
    p = coherent(collisions=True, record_collisions=True, eddy_time_constant=0.01)
    return p, x, v, np.full(n, 46.5e-6), np.full(n, 260.0), 3e-4


@pytest.mark.parametrize("case", [case_homogeneous, case_decaying], ids=["homogeneous", "decaying"])
def test_collisions_match_brute_force(case):
    """Collisions with coherent eddies: the engine's log against the brute-force reference (every pair checked, its
    own cell exits by dense sampling and brentq, its own partition): the same pairs in the same order, times to
    1e-9 relative, and the same eddies met. Both cases change the eddies of many particles at once (a generation's
    end, a layer), so they also take the collision engine's two safeguards: blocks that end early and (decaying)
    blocks built again shorter."""
    params, x, v, d, rho, t_end = case()
    bf = BruteForce(params, x, v, d, rho, seed=0).run(t_end)
    sim = Simulation.from_arrays(params, x, v, d, rho, seed=0).advance(t_end)
    got, want = sim.collision_log(), bf.log_array()
    rep = compare_logs(got, want)
    print(f"\n[coherent reference {case.__name__}] {describe(rep, got, want)}; eddies engine "
          f"{sim.counters['eddies']} / reference {int(bf.n_eddy.sum())}; blocks ended early "
          f"{sim.counters['blocks_ended_early']}, built shorter {sim.counters['blocks_built_shorter']}")
    assert len(want) >= 20
    assert_same_log(got, want)
    assert sim.counters["eddies"] == int(bf.n_eddy.sum())
    assert sim.counters["blocks_ended_early"] > 0
    if case is case_decaying:
        assert sim.counters["blocks_built_shorter"] > 0
