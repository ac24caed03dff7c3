"""The bounds that let the collision engine skip work, each checked against the trajectories themselves, and the
crossing search of coherent eddies against a brute-force root.

A bound that is too small would lose collisions or eddy changes without any other test noticing at once, so each is
compared here with the exact paths sampled densely (x(s) = x0 + a s + (v0 - a) tau (1 - e^(-s/tau)), or the
ballistic parabola), over random states that include the case each bound is made for: two particles that see the
same fluid velocity with nearly the same slip.

- collisions.relative_lag: the relative path's departure from its straight line over a block;
- collisions.ball_need: the radius a ball needs to hold the rest of a path;
- contact.contact_time for pairs that share a fluid velocity (their relative bounds) against a dense scan of the
  gap, and against the same search with the pair's fluid velocities made unequal (the bounds of each path alone);
- partition.first_crossing against the first sign change of g on a fine grid, refined by bisection to an ulp;
- partition.cell_exit told the path's next change (a drag refresh) against the same search without it: the same exit
  bit for bit where it comes first, never an earlier one where it does not.

Tolerances: the sampled departures and distances must not exceed the bounds by more than round-off (1e-12
relative); contact times agree to 1e-10 relative with each other (both searches stop within 1e-14 sigma of contact,
see test_trajectory_models.py, which at 1 mm/s is ~1e-15 s) and to 1e-9 with the scan's bisection; crossing
times to 4 ulps, or where g's own round-off is larger, to that round-off over g's slope.
"""

import math

import numpy as np
import pytest

from engine.collisions import ball_need, relative_lag
from engine.contact import contact_time
from engine.layout import (A, CELL_HI, CELL_LO, DIAMETER, ENTRY, EXIT, GEN_END, GEN_HI, GEN_LO, NF, NP, P_FLOW, T0,
                           T_EDDY, TAU, UF, V0, X0)
from engine.partition import cell_exit, first_crossing

RNG_SEEDS = range(40)


def path(F, i, s, ballistic):
    """Position (len(s), 3) of particle i at times T0 + s, from the closed form (not the engine's kernels)."""
    s = np.asarray(s)[:, None]
    x0, v0, a = F[i, X0:X0 + 3], F[i, V0:V0 + 3], F[i, A:A + 3]
    if ballistic:
        return x0 + v0 * s + 0.5 * a * s * s
    tau = F[i, TAU]
    return x0 + a * s + (v0 - a) * tau * (-np.expm1(-s / tau))


def velocity(F, i, s, ballistic):
    s = np.asarray(s)[:, None]
    v0, a = F[i, V0:V0 + 3], F[i, A:A + 3]
    if ballistic:
        return v0 + a * s
    return a + (v0 - a) * np.exp(-s / F[i, TAU])


def pair_table(rng, shared_slip, tau_spread=0.05):
    """Two particles based at t = 0, 0.3 mm apart: terminal velocities a and initial velocities v0 near 1 m/s;
    ``shared_slip``: the same fluid velocity and nearly the same slip (a cell of coherent eddies)."""
    F = np.zeros((2, NF))
    F[:, T0] = 0.0
    F[0, X0:X0 + 3] = 0.0
    F[1, X0:X0 + 3] = rng.normal(0, 1, 3) * 3e-4 / math.sqrt(3)
    tau = rng.uniform(0.005, 0.08)
    F[:, TAU] = tau * (1 + tau_spread * rng.uniform(-1, 1, 2))
    a = rng.normal(0, 0.3, 3) + [0, 1.0, 0]
    F[:, A:A + 3] = a
    if not shared_slip:
        F[1, A:A + 3] = a + rng.normal(0, 0.3, 3)
    slip = rng.normal(0, 0.3, 3)
    F[0, V0:V0 + 3] = F[0, A:A + 3] + slip
    F[1, V0:V0 + 3] = F[1, A:A + 3] + (slip + rng.normal(0, 0.01, 3) if shared_slip else rng.normal(0, 0.3, 3))
    F[:, UF:UF + 3] = F[0, A:A + 3] if shared_slip else rng.normal(0, 0.3, (2, 3))
    F[:, DIAMETER] = 1e-4
    return F


@pytest.mark.parametrize("seed", RNG_SEEDS)
@pytest.mark.parametrize("case", ["shared", "unrelated", "ballistic"])
def test_relative_lag_bounds_the_relative_paths_departure(seed, case):
    rng = np.random.default_rng(seed)
    ballistic = case == "ballistic"
    F = pair_table(rng, shared_slip=case != "unrelated")
    if ballistic:
        F[1, A:A + 3] = F[0, A:A + 3] + rng.normal(0, 0.5, 3)
    span = rng.uniform(1e-4, 4e-3)
    s = np.linspace(0.0, span, 4001)
    rel = path(F, 1, s, ballistic) - path(F, 0, s, ballistic)
    vel = np.array([velocity(F, 0, [0.0], ballistic)[0], velocity(F, 1, [0.0], ballistic)[0]])
    straight = rel[0] + (vel[1] - vel[0]) * s[:, None]
    departure = np.max(np.linalg.norm(rel - straight, axis=1))
    bound = relative_lag(F, vel, 0, 1, span, ballistic)
    assert departure <= bound * (1 + 1e-12) + 1e-18
    if case == "shared":
        # what it is for: far below the sum of the two paths' own departures
        own = sum(np.max(np.linalg.norm(path(F, k, s, False) - path(F, k, [0.0], False) - vel[k] * s[:, None], axis=1))
                  for k in (0, 1))
        assert bound < 0.2 * own


@pytest.mark.parametrize("seed", RNG_SEEDS)
@pytest.mark.parametrize("ballistic", [False, True])
def test_ball_need_holds_the_rest_of_the_path(seed, ballistic):
    rng = np.random.default_rng(seed)
    F = pair_table(rng, shared_slip=False)
    if ballistic:
        F[0, A:A + 3] = rng.normal(0, 10, 3)
    t0, t1 = 0.0, rng.uniform(5e-4, 4e-3)
    t = rng.uniform(t0, t1)
    w = rng.normal(0, 0.5, 3) + [0, 1, 0]
    cen = np.zeros((2, 3))
    cen[0] = F[0, X0:X0 + 3] - w * (t - t0) + rng.normal(0, 1e-4, 3)   # the centre at t0, moving with w
    F[0, T0] = t                                                       # the path is based at t
    u = np.linspace(0.0, t1 - t, 4001)
    rel = path(F, 0, u - 0.0, ballistic) - (cen[0] + w * (t - t0 + u[:, None]))
    farthest = np.max(np.linalg.norm(rel, axis=1))
    need = ball_need(F, cen, 0, t, t0, t1, w[0], w[1], w[2], ballistic)
    assert farthest <= need * (1 + 1e-12)
    # never looser than the straight path's ends plus the whole curvature bound (the bound it replaces)
    h = t1 - t
    d = F[0, X0:X0 + 3] - cen[0] - w * (t - t0)
    e = d + (F[0, V0:V0 + 3] - w) * h
    curv = F[0, A:A + 3] if ballistic else F[0, A:A + 3] - F[0, V0:V0 + 3]
    lag = 0.5 * h * h if ballistic else h - F[0, TAU] * (-math.expm1(-h / F[0, TAU]))
    assert need <= max(np.linalg.norm(d), np.linalg.norm(e)) + np.linalg.norm(curv) * lag * (1 + 1e-9)


def first_contact_by_scan(F, t_end, sigma, n=20001):
    """The first time the gap closes while approaching, from a dense scan of the exact paths and bisection."""
    s = np.linspace(0.0, t_end, n)
    gap = np.linalg.norm(path(F, 1, s, False) - path(F, 0, s, False), axis=1) - sigma
    hit = np.nonzero(gap <= 0.0)[0]
    if len(hit) == 0:
        return math.inf
    k = hit[0]
    if k == 0:
        return 0.0
    return first_nonpositive(lambda x: np.linalg.norm(path(F, 1, [x], False) - path(F, 0, [x], False)) - sigma,
                             s[k - 1], s[k])


def first_nonpositive(f, lo, hi):
    """Bisection to the last float: the first point of [lo, hi] with f <= 0, given f(lo) > 0 >= f(hi)."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if f(mid) > 0.0 else (lo, mid)
    return hi


@pytest.mark.parametrize("seed", range(60))
def test_contact_time_of_a_pair_in_one_eddy(seed):
    """A pair in one cell, close and slowly approaching (1 mm/s to 0.3 m/s, missing by up to about 2 sigma): the
    relative bounds give the same first contact as a dense scan, and as the search with the bounds of each path
    alone (the pair's fluid velocities made unequal)."""
    rng = np.random.default_rng(seed)
    F = pair_table(rng, shared_slip=True)
    sigma = F[0, DIAMETER]
    n = rng.normal(0, 1, 3)
    n /= np.linalg.norm(n)
    F[1, X0:X0 + 3] = F[0, X0:X0 + 3] + n * (sigma + 10 ** rng.uniform(-6.5, -4.5))
    speed = 10 ** rng.uniform(-3, -0.5)
    lateral = rng.normal(0, 1, 3)
    lateral -= n * (lateral @ n)
    F[1, V0:V0 + 3] = F[0, V0:V0 + 3] - n * speed + lateral * speed
    t_end = 4e-3
    t_scan = first_contact_by_scan(F, t_end, sigma)
    t_eng, its = contact_time(F, 0, 1, 0.0, t_end, False, 0.0, 0.0)
    assert its >= 0
    G = F.copy()
    G[1, UF] += 1e-3          # no longer one eddy: the bounds of each path alone
    t_sep, _ = contact_time(G, 0, 1, 0.0, t_end, False, 0.0, 0.0)
    if math.isinf(t_scan):
        # a scan can step over a graze shallower than its spacing: then the engine's contact must be one
        if not math.isinf(t_eng):
            gap = np.linalg.norm(path(F, 1, [t_eng], False) - path(F, 0, [t_eng], False)) - sigma
            assert gap <= 1e-9 * sigma
    else:
        assert t_eng == pytest.approx(t_scan, rel=1e-9, abs=1e-12 * t_end)
    assert (math.isinf(t_eng) and math.isinf(t_sep)) or t_eng == pytest.approx(t_sep, rel=1e-10, abs=0)


@pytest.mark.parametrize("seed", range(200))
def test_first_crossing_against_a_brute_force_root(seed):
    """g(s) = alpha + beta s + gam (1 - e^(-s/tau)) from a particle alpha inside a face: the first s with g <= 0."""
    rng = np.random.default_rng(seed)
    tau = 10 ** rng.uniform(-3, 0)
    alpha = 10 ** rng.uniform(-5, -2)
    beta = rng.normal(0, 1)
    gam = rng.normal(0, 1) * tau
    limit = 0.1
    g = lambda s: alpha + beta * s + gam * (-math.expm1(-s / tau))  # noqa: E731
    s = first_crossing(alpha, beta, gam, tau, False, limit)
    grid = np.linspace(0.0, limit, 200001)
    vals = alpha + beta * grid + gam * (-np.expm1(-grid / tau))
    below = np.nonzero(vals <= 0.0)[0]
    if len(below) == 0:
        # no crossing before the limit that a fine grid sees: none at all, or one beyond the limit (or a graze)
        assert math.isinf(s) or s > limit or g(s) <= 0.0
        return
    hi = first_nonpositive(g, grid[below[0] - 1], grid[below[0]])
    assert g(s) <= 0.0
    # the root is defined to the round-off of g (a few ulps of its largest term) over its slope there
    eps = 2.220446049250313e-16
    slope = abs(beta + gam / tau * math.exp(-hi / tau))
    noise = 8 * eps * (abs(alpha) + abs(beta) * hi + abs(gam)) / max(slope, 1e-300)
    assert s == pytest.approx(hi, rel=4 * eps, abs=noise)


@pytest.mark.parametrize("seed", range(40))
def test_cell_exit_before_a_refresh_is_the_search_without_it(seed):
    """A cell's exit that comes before the path's next change is the same, bit for bit, whether or not the search is
    told of that change (it then skips the boundaries that cannot be reached before it); an exit after the change is
    never reported earlier than the full search finds it (the change finds it again). Random paths in random
    cells of a lattice moving at V, a generation end and layer heights included; the changes fall before, at and
    after each exit."""
    rng = np.random.default_rng(1000 + seed)
    V = 6.55
    P = np.zeros(NP)
    P[P_FLOW + 1] = V
    n = 50
    F = np.zeros((n, NF))
    F[:, DIAMETER] = 10 ** rng.uniform(-5, -3.5, n)
    F[:, TAU] = 10 ** rng.uniform(-3, 0, n)
    side = 10 ** rng.uniform(-3, -2, (n, 3))
    F[:, CELL_LO:CELL_LO + 3] = rng.uniform(-0.01, 0.01, (n, 3))
    F[:, CELL_HI:CELL_HI + 3] = F[:, CELL_LO:CELL_LO + 3] + side
    t = 0.03
    F[:, X0:X0 + 3] = F[:, CELL_LO:CELL_LO + 3] + rng.uniform(0, 1, (n, 3)) * side
    F[:, X0 + 1] += V * t
    F[:, V0:V0 + 3] = rng.normal(0, 0.3, (n, 3)) + [0, V, 0]
    F[:, A:A + 3] = rng.normal(0, 0.3, (n, 3)) + [0, V, 0]
    F[:, GEN_LO] = F[:, X0 + 1] - rng.uniform(0, 0.05, n)
    F[:, GEN_HI] = F[:, X0 + 1] + rng.uniform(0, 0.05, n)
    F[:, GEN_END] = t + rng.uniform(0, 0.05, n)
    F[:, ENTRY] = -1.0
    for i in range(n):
        full = F.copy()
        cell_exit(full, i, t, P, math.inf)
        t_exit = full[i, T_EDDY]
        for t_before in (t + 0.5 * (t_exit - t), t_exit, t + 2.0 * (t_exit - t) + 1e-9, t + rng.uniform(0, 0.05)):
            told = F.copy()
            cell_exit(told, i, t, P, t_before)
            if t_exit < t_before:
                assert told[i, T_EDDY] == t_exit and told[i, EXIT] == full[i, EXIT]
            else:
                assert told[i, T_EDDY] >= t_exit
