"""The stepped collision detection (Params.collision_detection = "stepped", the paper's method) against references that
are not its code.

- Convergence: on small dense systems the stepped log converges to the exact engine's (itself checked against a
  brute-force reference in test_collision_reference.py) as the step shrinks: the share of the exact collisions it
  finds (the same pair within one step) rises to 1, the overlaps its steps miss fall to none, and at the finest step
  it is the exact log, pair by pair, with times within a small fraction of the step.
- Pair by pair against tests/engine/stepped_reference.py, the same method written out slowly in numpy (full distance
  matrices instead of cell lists and k-nearest searches, its own straight-line contact times): the same collisions,
  same pairs, same order, times to 1e-9 relative, the same number of neighbour pairs and of missed overlaps, for every
  kind of neighbour rule ("kN", "rX", "reach") and for straight, curved (drag) and turbulent (eddy changes, drag
  refreshes) motion.
- A missed contact in closed form: a sphere falling onto one at rest within a single step shows as one missed overlap
  of the depth that free fall gives, and collides at the next step's start.

Collisions that the method puts at the same instant (pairs found overlapping at a step start all collide at that
start) are compared as a set: their order within the instant is the queue's, not the method's.
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stepped_reference import SteppedReference  # noqa: E402
from test_collision_reference import CASES, compare_logs, describe  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RTOL = 1e-9


def stepped(params, step, rule="reach"):
    return params.replace(collision_detection="stepped", collision_step=step, collision_neighbours=rule)


def canonical(log):
    """The log ordered by time, then pair (simultaneous collisions as a set)."""
    return log[np.lexsort((log["j"], log["i"], log["time"]))]


def found_share(exact, log, window):
    """Share of the collisions of ``exact`` that ``log`` has too: the same pair within ``window`` s, each collision of
    ``log`` used once (plain Python, per pair in time order)."""
    by_pair = {}
    for t, i, j in log.tolist():
        by_pair.setdefault((i, j), []).append(t)
    found = 0
    for t, i, j in sorted(exact.tolist()):
        times = by_pair.get((i, j), [])
        for q, s in enumerate(times):
            if abs(s - t) <= window:
                found += 1
                del times[q]
                break
    return found / len(exact)


# ------------------------------------------------------------------ convergence to the exact log
CONVERGENCE_STEPS = (1e-4, 3e-5, 1e-5, 3e-6, 1e-6)


@pytest.mark.parametrize("name", ["schiller-naumann-homogeneous-turbulence", "decaying-turbulence-hollow-glass"])
def test_stepped_converges_to_the_exact_log(name):
    """As the step shrinks from 0.1 ms to 1 us ("reach" neighbours): the share of the exact run's collisions found
    never falls by more than one collision in a hundred and reaches 1; the deepest missed overlap never grows and
    none is left at the two finest steps (a step's straight lines miss contacts by the curvature of the paths over a
    step, ~ a dt²); and at 1 us the log is the exact one, pair by pair, each time within a tenth of the step. The
    coarsest step must miss something (a share below 1 or a missed overlap), else the case would test nothing."""
    params, x, v, d, rho, t_end = CASES[name]()
    exact = Simulation.from_arrays(params, x, v, d, rho).advance(t_end).collision_log()
    assert len(exact) >= 100
    shares, missed, deepest = [], [], []
    log = None
    for step in CONVERGENCE_STEPS:
        sim = Simulation.from_arrays(stepped(params, step), x, v, d, rho).advance(t_end)
        log = sim.collision_log()
        shares.append(found_share(exact, log, step))
        missed.append(sim.counters["missed_overlaps"])
        deepest.append(sim.counters["deepest_overlap"])
    text = (f"steps {CONVERGENCE_STEPS}: found {np.round(shares, 4).tolist()}, missed overlaps {missed}, deepest "
            f"{np.array(deepest).round(8).tolist()} (exact: {len(exact)} collisions)")
    print(f"\n[stepped convergence {name}] {text}")
    assert shares[0] < 1.0 or missed[0] > 0, text
    assert all(b >= a - 0.01 for a, b in zip(shares, shares[1:])), text
    assert shares[-1] == 1.0 and missed[-2:] == [0, 0], text
    assert all(b <= a for a, b in zip(deepest, deepest[1:])), text
    assert len(log) == len(exact) and np.array_equal(log["i"], exact["i"]) and np.array_equal(log["j"], exact["j"])
    assert float(np.abs(log["time"] - exact["time"]).max()) <= 0.1 * CONVERGENCE_STEPS[-1], text


# ------------------------------------------------------------------ against the numpy stepped reference
def case(name, t_end=None, **changes):
    params, x, v, d, rho, t = CASES[name]()
    return params.replace(**changes), x, v, d, rho, t if t_end is None else t_end


REFERENCE_CASES = {
    # straight lines (no fluid, no gravity): 100 spheres at volume fraction 0.25
    "gas, reach, 0.1 ms": (lambda: case("ballistic-gas"), 1e-4, "reach"),
    "gas, k2, 0.1 ms": (lambda: case("ballistic-gas"), 1e-4, "k2"),
    "gas, r1.5, 0.2 ms": (lambda: case("ballistic-gas"), 2e-4, "r1.5"),
    # curved paths (Stokes drag, gravity, two sizes): the steps' straight lines miss contacts
    "settling, k1, 0.1 ms": (lambda: case("stokes-settling-two-sizes"), 1e-4, "k1"),
    "settling, k6, 0.3 ms": (lambda: case("stokes-settling-two-sizes"), 3e-4, "k6"),
    "settling, r1.1, 0.2 ms": (lambda: case("stokes-settling-two-sizes"), 2e-4, "r1.1"),
    "settling, reach, 0.3 ms": (lambda: case("stokes-settling-two-sizes"), 3e-4, "reach"),
    # eddy changes (Stokes drag: no refreshes) and, shorter, eddy changes with Schiller-Naumann drag refreshes
    "turbulence, k12, 0.1 ms": (lambda: case("schiller-naumann-homogeneous-turbulence", drag="stokes"), 1e-4, "k12"),
    "turbulence, r2, 0.2 ms": (lambda: case("schiller-naumann-homogeneous-turbulence", drag="stokes"), 2e-4, "r2"),
    "turbulence and refreshes, k2, 0.1 ms": (lambda: case("schiller-naumann-homogeneous-turbulence", t_end=1e-3),
                                             1e-4, "k2"),
}


@pytest.mark.parametrize("label", list(REFERENCE_CASES))
def test_stepped_matches_the_numpy_reference(label):
    """Same collisions (pairs, order; simultaneous ones as a set), times to 1e-9 relative (the reference's contact
    times are the same closed form evaluated in another order: they agree to ~1e-12 over these horizons, where
    each particle collides a few times only), the same neighbour pairs summed over the steps, the same missed
    overlaps and the same deepest one (to 1e-6 relative: a depth is a difference of nearly equal distances). At least
    50 collisions per case."""
    make, step, rule = REFERENCE_CASES[label]
    params, x, v, d, rho, t_end = make()
    p = stepped(params, step, rule)
    ref = SteppedReference(p, x, v, d, rho).run(t_end)
    sim = Simulation.from_arrays(p, x, v, d, rho).advance(t_end)
    got, want = canonical(sim.collision_log()), canonical(ref.log_array())
    rep = compare_logs(got, want, RTOL)
    c = sim.counters
    text = (describe(rep, got, want, "engine", "stepped reference", RTOL) + f"; neighbour pairs {c['candidate_pairs']} "
            f"/ {ref.candidate_pairs}, missed overlaps {c['missed_overlaps']} / {ref.missed}, deepest "
            f"{c['deepest_overlap']!r} / {ref.deepest!r}, skipped {c['non_approaching_contacts']} / {ref.skipped}")
    print(f"\n[stepped reference {label}] {text}")
    assert len(want) >= 50, text
    assert rep["first_pair_mismatch"] is None and rep["n_outside"] == 0, text
    assert c["candidate_pairs"] == ref.candidate_pairs, text
    assert c["missed_overlaps"] == ref.missed and c["non_approaching_contacts"] == ref.skipped, text
    assert c["deepest_overlap"] == pytest.approx(ref.deepest, rel=1e-6, abs=1e-12), text


def test_rules_differ_where_they_should():
    """The neighbour rules are not all the same rule: on the settling case at 0.3 ms, one nearest neighbour checks
    fewer pairs than "reach" and misses contacts that "reach" finds, which show as missed overlaps (counted by both
    the engine and the reference above) and fewer collisions; a radius of 2 d checks more pairs than either."""
    params, x, v, d, rho, t_end = CASES["stokes-settling-two-sizes"]()
    runs = {rule: Simulation.from_arrays(stepped(params, 3e-4, rule), x, v, d, rho).advance(t_end).counters
            for rule in ("k1", "reach", "r2")}
    assert runs["k1"]["candidate_pairs"] < runs["reach"]["candidate_pairs"] < runs["r2"]["candidate_pairs"], runs
    assert runs["k1"]["missed_overlaps"] > runs["reach"]["missed_overlaps"], runs
    assert runs["k1"]["collisions"] < runs["reach"]["collisions"], runs


# ------------------------------------------------------------------ a missed contact in closed form
def test_a_contact_inside_one_step_is_counted_as_a_missed_overlap():
    """Sphere B (1000 kg/m³) falls from rest from a gap of 0.1 d onto sphere A at rest (A has the fluid's density:
    no net weight), no drag. At t = 0 the two are at rest, so the first step's straight lines never meet; B falls
    g (1 - rho/rho_B) dt²/2 = 1.96 d/10 in the 2 ms step, so the second step starts with the pair overlapping by
    0.096 d (closed form): one missed overlap of that depth, and the pair, approaching, collides at t = dt. The exact
    engine finds the contact at sqrt(2 gap / g_eff) = 1.43 ms instead, with nothing missed."""
    d, gap, dt = 1e-4, 1e-5, 2e-3
    base = dict(drag="none", turbulence=False, collisions=True, record_collisions=True, stations=(), lag_window=0.0,
                sample_interval=1e-3)
    x = np.array([[0.0, 0.0, 0.0], [0.0, d + gap, 0.0]])
    v = np.zeros((2, 3))
    rho = np.array([1.205, 1000.0])
    p = Params(**base)
    g_eff = p.gravity * (1.0 - p.fluid_density / rho[1])
    sim = Simulation.from_arrays(p.replace(collision_detection="stepped", collision_step=dt, collision_neighbours="k1"),
                                 x, v, np.full(2, d), rho).advance(1.5 * dt)
    c = sim.counters
    depth = (0.5 * g_eff * dt * dt - gap) / d
    assert c["missed_overlaps"] == 1 and c["collisions"] == 1, c
    assert c["deepest_overlap"] == pytest.approx(depth, rel=1e-9), (c, depth)
    log = sim.collision_log()
    assert log["time"].tolist() == [pytest.approx(dt, rel=1e-12)]
    exact = Simulation.from_arrays(p, x, v, np.full(2, d), rho).advance(1.5 * dt)
    assert exact.collision_log()["time"].tolist() == [pytest.approx(math.sqrt(2 * gap / g_eff), rel=1e-9)]
    assert "missed_overlaps" not in exact.counters
