"""The engine's collision log against a brute-force reference (tests/engine/brute_force.py), on small dense systems.

Reference: ``BruteForce`` advances all particles to the globally earliest contact found by checking every pair
(minimum periodic images) along the exact trajectories, with its own root search and its own impulse, eddy and drag
code (see its docstring); only the random stream and the flow's variances are shared inputs.

Contract: the same collisions, same pairs, same order, times to 1e-9 relative; and the same
log whatever the output interval (how often advance() is called) and whatever Params.collision_block.

Horizons are chosen so that each particle collides a few times only: hard-sphere dynamics amplify any difference
by a factor per collision generation, and a comparison over tens of collisions per particle would measure that
amplification instead of the engine's collision times. test_reference_is_self_consistent runs the reference twice
with different sampling: over these horizons it agrees with itself to ~3e-14 (ballistic gas) and ~4e-13 (decaying
turbulence at y ~ 0.5 m), so a 1e-9 difference is the engine's.
"""

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import BruteForce, min_pair_distance_ratio  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RTOL = 1e-9
M = 0.0254
DECAY = dict(decay_lateral=600.0, decay_streamwise=600.0, decay_origin=0.0, decay_exponent=1.2)


# ------------------------------------------------------------------ configurations
def random_spheres(rng, n, box, d):
    """n non-overlapping spheres of diameter d placed at random in a periodic cube of side box (numpy rng)."""
    pos = []
    while len(pos) < n:
        c = rng.uniform(0, box, 3)
        if all(np.linalg.norm((c - q) - box * np.round((c - q) / box)) > d * 1.0001 for q in pos):
            pos.append(c)
    return np.array(pos)


def lattice(nx, ny, nz, spacing, origin=(0.0, 0.0, 0.0)):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    return g * spacing + np.asarray(origin, float)


def base(**changes):
    p = dict(collisions=True, record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3)
    p.update(changes)
    return Params(**p)


def case_ballistic_gas():
    """100 spheres (100 um) at volume fraction 0.25 in a periodic cube, Maxwellian 0.1 m/s, no fluid, no gravity."""
    rng = np.random.default_rng(5)
    n, d = 100, 1e-4
    box = (n * math.pi / 6 * d ** 3 / 0.25) ** (1 / 3)
    x = random_spheres(rng, n, box, d)
    v = rng.normal(0, 0.1, (n, 3))
    params = base(drag="none", turbulence=False, gravity=0.0, lateral_period=box, vertical_period=box,
                  tangential_restitution=1.0)
    return params, x, v, np.full(n, d), np.full(n, 1000.0), 1e-3


def case_ballistic_gravity_mixture():
    """The same gas with gravity and two densities (2 and 1000 kg/m³: buoyancy makes the accelerations differ, so the
    relative motion is a parabola), beta = 0 (sticking), e = 1. (With e < 1 a pair that the differential
    acceleration presses together bounces ever faster until its approach speed falls below inelastic_threshold, and
    then for ever at that speed, in the reference as in the model: a hard case, not a reference case.)"""
    rng = np.random.default_rng(6)
    n, d = 100, 1e-4
    box = (n * math.pi / 6 * d ** 3 / 0.25) ** (1 / 3)
    x = random_spheres(rng, n, box, d)
    v = rng.normal(0, 0.05, (n, 3))
    rho = np.where(np.arange(n) % 2 == 0, 2.0, 1000.0)
    params = base(drag="none", turbulence=False, gravity=9.81, lateral_period=box, vertical_period=box,
                  restitution=1.0, tangential_restitution=0.0)
    return params, x, v, np.full(n, d), rho, 6e-4


def case_stokes_settling_sizes():
    """A 5x5x5 lattice with 5 % gaps of 87 and 46.5 um glass spheres (alternating) in the mean flow, Stokes drag,
    gravity, turbulence off, random initial velocities 0.02 m/s: differential settling and relaxation."""
    rng = np.random.default_rng(7)
    spacing = 87e-6 * 1.05
    x = lattice(5, 5, 5, spacing, (0, 0.5, 0))
    n = len(x)
    d = np.where(np.arange(n) % 2 == 0, 87e-6, 46.5e-6)
    v = rng.normal(0, 0.02, (n, 3)) + [0, 6.55, 0]
    params = base(drag="stokes", turbulence=False, lateral_period=5 * spacing, vertical_period=5 * spacing)
    return params, x, v, d, np.full(n, 2500.0), 3e-3


def case_homogeneous_turbulence():
    """A 5x5x5 lattice with 3 % gaps of 87 um, 1000 kg/m³ spheres, Schiller-Naumann drag, homogeneous turbulence
    (u' = 0.2 m/s, eddy lifetime 0.2 ms: about 1700 eddy changes), fully periodic, released at the mean flow."""
    spacing = 87e-6 * 1.03
    x = lattice(5, 5, 5, spacing, (0, 0.5, 0))
    n = len(x)
    v = np.zeros((n, 3)) + [0, 6.55, 0]
    params = base(drag="schiller-naumann", turbulence=True, turbulence_model="homogeneous",
                  homogeneous_variance_lateral=0.04, homogeneous_variance_streamwise=0.04,
                  homogeneous_eddy_lifetime=2e-4, lateral_period=5 * spacing, vertical_period=5 * spacing)
    return params, x, v, np.full(n, 87e-6), np.full(n, 1000.0), 2e-3


def case_decaying_turbulence():
    """The paper's flow: hollow glass (46.5 um, 260 kg/m³) on a 5x5x5 lattice with 2 % gaps at y/M = 20, decaying
    turbulence with crossing, Schiller-Naumann drag, lateral period; random initial velocity perturbations 0.01 m/s.
    eddy_time_constant 0.003 (instead of 0.3) makes T_I ~ 0.2 ms so that eddies change during the window."""
    rng = np.random.default_rng(8)
    spacing = 46.5e-6 * 1.02
    x = lattice(5, 5, 5, spacing, (0, 20 * M, 0))
    n = len(x)
    v = rng.normal(0, 0.01, (n, 3)) + [0, 6.55 - 0.07, 0]
    params = base(drag="schiller-naumann", turbulence=True, eddy_time_constant=0.003, lateral_period=5 * spacing,
                  **DECAY)
    return params, x, v, np.full(n, 46.5e-6), np.full(n, 260.0), 2e-4


CASES = {
    "ballistic-gas": case_ballistic_gas,
    "ballistic-gravity-mixture": case_ballistic_gravity_mixture,
    "stokes-settling-two-sizes": case_stokes_settling_sizes,
    "schiller-naumann-homogeneous-turbulence": case_homogeneous_turbulence,
    "decaying-turbulence-hollow-glass": case_decaying_turbulence,
}

_REFERENCE = {}


def reference(name):
    """Brute-force run of a case (cached for the module: the independence tests reuse it)."""
    if name not in _REFERENCE:
        params, x, v, d, rho, t_end = CASES[name]()
        t0 = time.perf_counter()
        bf = BruteForce(params, x, v, d, rho, seed=0).run(t_end)
        _REFERENCE[name] = (bf, time.perf_counter() - t0)
    return _REFERENCE[name]


# ------------------------------------------------------------------ comparison
def compare_logs(got, want, rtol=RTOL):
    """Report of two collision logs: counts, first pair mismatch, worst relative time difference (over the common
    prefix of identical pairs), number of times outside rtol."""
    n = min(len(got), len(want))
    same = (got["i"][:n] == want["i"][:n]) & (got["j"][:n] == want["j"][:n])
    first_bad = int(np.argmin(same)) if not np.all(same) else n
    k = first_bad
    scale = np.maximum(np.abs(want["time"][:k]), 1e-300)
    rel = np.abs(got["time"][:k] - want["time"][:k]) / scale
    rel[(want["time"][:k] == 0) & (got["time"][:k] == 0)] = 0.0
    worst = int(np.argmax(rel)) if k else -1
    return dict(n_got=len(got), n_want=len(want), first_pair_mismatch=first_bad if first_bad < max(len(got), len(want))
                else None, compared=k, max_rel=float(rel.max()) if k else 0.0, worst=worst,
                n_outside=int(np.sum(rel > rtol)), first_outside=int(np.argmax(rel > rtol)) if np.any(rel > rtol)
                else None, rel=rel)


def describe(rep, got, want, label_got="engine", label_want="reference", rtol=RTOL):
    lines = [f"{label_got}: {rep['n_got']} collisions, {label_want}: {rep['n_want']}; identical pairs in order for "
             f"the first {rep['compared']}"]
    fb = rep["first_pair_mismatch"]
    if fb is not None:
        lo, hi = max(0, fb - 1), fb + 2
        lines.append(f"first different pair at index {fb}: {label_got} {got[lo:hi].tolist()} vs {label_want} "
                     f"{want[lo:hi].tolist()}")
    if rep["compared"]:
        w = rep["worst"]
        lines.append(f"max relative time difference {rep['max_rel']:.3e} at index {w} (pair ({want['i'][w]}, "
                     f"{want['j'][w]}), {label_want} {want['time'][w]!r} s, {label_got} {got['time'][w]!r} s); "
                     f"{rep['n_outside']} of {rep['compared']} outside {rtol:g}"
                     + (f", the first at index {rep['first_outside']} (t = {want['time'][rep['first_outside']]!r} s)"
                        if rep["first_outside"] is not None else ""))
    return "; ".join(lines)


def assert_same_log(got, want, label_got="engine", label_want="reference", min_compared=0):
    rep = compare_logs(got, want)
    msg = describe(rep, got, want, label_got, label_want)
    assert rep["first_pair_mismatch"] is None, "different collisions: " + msg
    assert rep["compared"] >= min_compared, f"too few collisions to compare: {msg}"
    assert rep["n_outside"] == 0, "collision times differ: " + msg
    return rep


# ------------------------------------------------------------------ the tests
@pytest.mark.parametrize("name", list(CASES))
def test_engine_log_matches_brute_force(name):
    """Same pairs, same order, times to 1e-9 relative; then the final states agree (positions to 1e-6 sigma) and no
    pair overlaps (min |dx| >= sigma (1 - 1e-9))."""
    params, x, v, d, rho, t_end = CASES[name]()
    bf, t_ref = reference(name)
    t0 = time.perf_counter()
    sim = Simulation.from_arrays(params, x, v, d, rho, seed=0).advance(t_end)
    t_eng = time.perf_counter() - t0
    got, want = sim.collision_log(), bf.log_array()
    rep = compare_logs(got, want)
    counters = sim.counters
    print(f"\n[reference {name}] N = {len(d)}, t_end = {t_end:g} s: engine {len(got)} / reference {len(want)} "
          f"collisions, {rep['compared']} identical in order, max relative time difference {rep['max_rel']:.2e} "
          f"({rep['n_outside']} outside 1e-9), eddy changes (reference) {int(bf.n_eddy.sum() - len(d)) if params.turbulence else 0}, "
          f"engine own events {counters['own_events']}, root failures {counters['root_failures']}; "
          f"reference {t_ref:.1f} s, engine {t_eng:.2f} s")
    assert len(want) >= 100, f"the case must compare at least 100 collisions, the reference found {len(want)}"
    snap = sim.snapshot()
    assert np.all(np.isfinite(snap.position)) and np.all(np.isfinite(snap.velocity))
    closest = min_pair_distance_ratio(snap.position, d, params.lateral_period, params.vertical_period)
    assert closest >= 1 - 1e-9, f"overlap after the run: min |dx|/sigma = {closest!r}"
    assert_same_log(got, want)
    xr, vr, wr = bf.state()
    dx = float(np.max(np.abs(snap.position - xr))) / float(d.min())
    vscale = float(np.max(np.abs(vr - vr.mean(axis=0)))) + 1e-300
    dv = float(np.max(np.abs(snap.velocity - vr))) / vscale
    assert dx <= 1e-6 and dv <= 1e-6, f"final states differ: positions by {dx:.2e} sigma, velocities by {dv:.2e}"
    assert np.array_equal(snap.collision_count, bf.collision_count)


@pytest.mark.parametrize("name", ["ballistic-gas", "decaying-turbulence-hollow-glass"])
def test_reference_is_self_consistent(name):
    """The reference itself: a second brute-force run with a different window cap (0.1 instead of 0.25 of sigma, so
    every sample point and every root bracket differs) gives the same log to 1e-12 relative. This bounds the
    reference's own error together with its amplification over these horizons, far below the 1e-9 asked of the
    engine."""
    params, x, v, d, rho, t_end = CASES[name]()
    bf, _ = reference(name)
    other = BruteForce(params, x, v, d, rho, seed=0, cap_fraction=0.1).run(t_end)
    got, want = other.log_array(), bf.log_array()
    rep = compare_logs(got, want, rtol=1e-12)
    text = describe(rep, got, want, "cap 0.1", "cap 0.25", rtol=1e-12)
    print(f"\n[reference self-consistency {name}] {text}")
    assert rep["first_pair_mismatch"] is None and rep["compared"] >= 100, text
    assert rep["max_rel"] <= 1e-12, text


IRREGULAR = np.cumsum(np.random.default_rng(99).uniform(0.2, 1.8, 37))


def test_log_does_not_depend_on_advance_calls():
    """The homogeneous-turbulence case advanced in one call, in 37 irregular calls (random lengths, not on the sample
    grid), and in calls ending exactly at 40 collision times of the single run: the same log to 1e-9 relative,
    and each the same as the brute force."""
    name = "schiller-naumann-homogeneous-turbulence"
    params, x, v, d, rho, t_end = CASES[name]()
    one = Simulation.from_arrays(params, x, v, d, rho).advance(t_end).collision_log()
    sim = Simulation.from_arrays(params, x, v, d, rho)
    for t in IRREGULAR / IRREGULAR[-1] * t_end:
        sim.advance(min(float(t), t_end))
    many = sim.collision_log()
    sim = Simulation.from_arrays(params, x, v, d, rho)
    for t in one["time"][:: max(1, len(one) // 40)]:
        sim.advance(float(t))
    sim.advance(t_end)
    at_events = sim.collision_log()
    bf, _ = reference(name)
    want = bf.log_array()
    reports = {}
    for label, log in (("irregular calls", many), ("calls at collision times", at_events)):
        reports[label] = compare_logs(log, one)
        print(f"\n[advance independence: {label}] {describe(reports[label], log, one, label, 'one call')}")
    for label, log in (("irregular calls", many), ("calls at collision times", at_events)):
        assert_same_log(log, one, label, "one call", min_compared=100)
    for label, log in (("one call", one), ("irregular calls", many), ("calls at collision times", at_events)):
        assert_same_log(log, want, label, "brute force")


@pytest.mark.parametrize("block", [1e-4, 2e-3], ids=["block=1e-4", "block=2e-3"])
def test_log_does_not_depend_on_collision_block(block):
    """collision_block 1e-4 s and 2e-3 s against the default 5e-4 s (and a finer sample grid, 2.5e-4 s, for the
    first), in the homogeneous-turbulence case: the same log to 1e-9 relative, and the same as the brute force."""
    name = "schiller-naumann-homogeneous-turbulence"
    params, x, v, d, rho, t_end = CASES[name]()
    default = Simulation.from_arrays(params, x, v, d, rho).advance(t_end).collision_log()
    changes = dict(collision_block=block)
    if block == 1e-4:
        changes["sample_interval"] = 2.5e-4
    other = Simulation.from_arrays(params.replace(**changes), x, v, d, rho).advance(t_end).collision_log()
    rep = compare_logs(other, default)
    print(f"\n[collision_block {block:g}] {describe(rep, other, default, f'block {block:g}', 'block 5e-4')}")
    assert_same_log(other, default, f"block {block:g}", "block 5e-4", min_compared=100)
    bf, _ = reference(name)
    assert_same_log(other, bf.log_array(), f"block {block:g}", "brute force")


@pytest.mark.parametrize("scheme", ["free-flight", "blocks"])
def test_both_schemes_match_brute_force_in_the_gas(scheme):
    """The ballistic gas has only straight flights in a periodic box, so Params.collision_scheme = "auto" runs it on
    the free-flight driver (engine/flights.py); the general block driver runs it too when asked. Each against the
    same brute-force reference, to 1e-9 relative."""
    name = "ballistic-gas"
    params, x, v, d, rho, t_end = CASES[name]()
    sim = Simulation.from_arrays(params.replace(collision_scheme=scheme), x, v, d, rho).advance(t_end)
    assert type(sim._collider).__name__ == {"free-flight": "FlightCollider", "blocks": "Collider"}[scheme]
    bf, _ = reference(name)
    assert_same_log(sim.collision_log(), bf.log_array(), scheme, "brute force", min_compared=100)
