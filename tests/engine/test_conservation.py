"""Conservation in every collision and over long runs.

References: the conservation laws themselves, evaluated here from snapshots with plain numpy:
- total linear momentum sum m v;
- total angular momentum about the fixed origin, sum m x × v + I omega (unwrapped positions, no periodic boundary:
  with a period, an impulse applied between images would move the unwrapped arm by a period);
- kinetic plus rotational energy sum m v²/2 + I omega²/2 (conserved for e = 1 with beta = +1 or -1; not increased
  by any collision for e < 1 or beta = 0, and decreased by every collision with e < 1).

Setting: ballistic spheres (drag "none", gravity 0, turbulence off) move on straight lines, so between collisions
all three sums are constant (x × v too: d/dt (x × v) = v × v = 0), and any change is a collision's. Each collision
is checked on its own: the run is advanced to a time between each logged collision and the next one, and from one
snapshot to the next exactly the two logged spheres must change their velocities.
"""

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import min_pair_distance_ratio  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

D = 1e-4
RHO = 1000.0


def gas_params(**changes):
    base = dict(drag="none", turbulence=False, gravity=0.0, collisions=True, record_collisions=True,
                stations=(), lag_window=0.0, sample_interval=1e-3)
    base.update(changes)
    return Params(**base)


def cluster(n, phi, rng, sizes=(D,)):
    """n non-overlapping spheres (diameters cycling through ``sizes``) in a ball at volume fraction ~phi, no period;
    random velocities (0.1 m/s) with a converging part so that most spheres collide."""
    d = np.array([sizes[k % len(sizes)] for k in range(n)])
    radius = (np.sum(d ** 3) / phi) ** (1 / 3) / 2
    pos = []
    while len(pos) < n:
        c = rng.uniform(-radius, radius, 3)
        k = len(pos)
        if np.linalg.norm(c) <= radius and all(np.linalg.norm(c - q) > 0.5 * (d[k] + d[m]) * 1.001
                                               for m, q in enumerate(pos)):
            pos.append(c)
    x = np.array(pos) + np.array([1e-3, 2e-3, -1.5e-3])      # away from the origin: a non-trivial arm
    v = rng.normal(0.0, 0.1, (n, 3)) - 0.2 * (x - x.mean(axis=0)) / radius
    return x, v, d


def sums(snap, rho):
    d = snap.diameter
    m = rho * math.pi * d ** 3 / 6
    inertia = 0.4 * m * (d / 2) ** 2
    v, w, x = snap.velocity, snap.angular_velocity, snap.position
    p = np.sum(m[:, None] * v, axis=0)
    ang = np.sum(m[:, None] * np.cross(x, v), axis=0) + np.sum(inertia[:, None] * w, axis=0)
    e = 0.5 * np.sum(m * np.sum(v * v, axis=1)) + 0.5 * np.sum(inertia * np.sum(w * w, axis=1))
    scale_p = np.sum(m * np.linalg.norm(v, axis=1))
    scale_l = np.sum(m * np.linalg.norm(x, axis=1) * np.linalg.norm(v, axis=1))
    return p, ang, e, scale_p, scale_l


CASES = [(1.0, 1.0), (1.0, -1.0), (1.0, 0.0), (0.7, 1.0), (0.7, 0.0), (0.3, -1.0)]


@pytest.mark.parametrize("e,beta", CASES, ids=[f"e={e}-beta={b}" for e, b in CASES])
def test_every_collision_conserves_momentum_and_angular_momentum(e, beta):
    """A converging cluster of 60 spheres of two sizes (80 and 120 um) in free space, no period: per collision,
    |change of sum m v| <= 1e-13 sum m|v|, |change of L| <= 1e-13 sum m |x||v|; energy per collision as the module doc
    says (relative 1e-13 for e = 1, beta = +-1). Also: the log does not change when the run is observed between every
    two collisions."""
    rng = np.random.default_rng(11)
    x, v, d = cluster(60, 0.3, rng, sizes=(80e-6, 120e-6))
    rho = np.full(len(d), RHO)
    params = gas_params(restitution=e, tangential_restitution=beta)
    t_end = 4e-3
    log = Simulation.from_arrays(params, x, v, d, rho).advance(t_end).collision_log()
    assert len(log) >= 100, f"only {len(log)} collisions: the check needs more"
    times = log["time"]
    assert np.all(np.diff(times) > 0), "two collisions at the same instant: this check needs distinct times"
    marks = np.concatenate([0.5 * (times[:-1] + times[1:]), [0.5 * (times[-1] + t_end)]])
    sim = Simulation.from_arrays(params, x, v, d, rho)
    snap = sim.snapshot()
    p0, l0, e0, sp, sl = sums(snap, rho)
    prev = snap
    e_prev = e0
    l_prev = l0
    worst = dict(p=0.0, l=0.0, e=0.0)
    for k, t in enumerate(marks):
        sim.advance(t)
        snap = sim.snapshot()
        p, ang, en, _, _ = sums(snap, rho)
        i, j = int(log["i"][k]), int(log["j"][k])
        changed = np.nonzero(np.any(snap.velocity != prev.velocity, axis=1)
                             | np.any(snap.angular_velocity != prev.angular_velocity, axis=1))[0]
        assert set(changed.tolist()) <= {i, j} and i in changed and j in changed, (
            f"collision {k} logged as ({i}, {j}) at {times[k]!r} s, but the spheres that changed are {changed.tolist()}")
        worst["p"] = max(worst["p"], float(np.max(np.abs(p - p0))) / sp)
        worst["l"] = max(worst["l"], float(np.max(np.abs(ang - l0))) / sl)
        # the same change against this collision's own angular-impulse scale sigma |J|: zero when the impulse acts
        # at centre distance exactly sigma, delta when it acts at sigma (1 + delta)
        impulse = rho[i] * math.pi * d[i] ** 3 / 6 * np.linalg.norm(snap.velocity[i] - prev.velocity[i])
        if impulse > 0:
            worst["l_own"] = max(worst.get("l_own", 0.0),
                                 float(np.linalg.norm(ang - l_prev)) / (0.5 * (d[i] + d[j]) * impulse))
        l_prev = ang
        rel = (en - e_prev) / e0
        if e == 1.0 and beta in (1.0, -1.0):
            worst["e"] = max(worst["e"], abs(rel))
        else:
            assert rel <= 1e-13, f"collision {k} ({i}, {j}) raised the energy by {rel:.3e} of the total (e={e}, beta={beta})"
            if e < 1.0:
                assert rel < 0, f"collision {k} ({i}, {j}) with e = {e} dissipated nothing"
        e_prev = en
        prev = snap
    relog = sim.collision_log()
    print(f"\n[conservation e={e} beta={beta}] {len(log)} collisions: max |dP|/sum m|v| = {worst['p']:.2e}, "
          f"max |dL|/sum m|x||v| = {worst['l']:.2e}, max |dL|/(sigma |J|) per collision = {worst.get('l_own', 0):.2e}, max |dE|/E per collision = {worst['e']:.2e}, "
          f"total dE/E = {(e_prev - e0) / e0:.3e}")
    assert worst["p"] <= 1e-13, f"linear momentum changed by {worst['p']:.3e} of sum m|v|"
    assert worst["l"] <= 1e-13, f"angular momentum changed by {worst['l']:.3e} of sum m|x||v|"
    assert worst.get("l_own", 0.0) <= 1e-9, (
        f"angular momentum changed by {worst.get('l_own'):.3e} sigma |J| in one collision: the impulse acted at a "
        "centre distance farther than sigma (1 + 1e-9)")
    assert worst["e"] <= 1e-13, f"energy changed by {worst['e']:.3e} of the total in one collision"
    if e == 1.0 and beta == 0.0:
        assert e_prev < e0 * (1 - 1e-6), "sticking collisions (beta = 0) must dissipate energy"
    # observing between every two collisions must not change the log (the engine's contract: any output interval)
    assert len(relog) == len(log) and np.array_equal(relog["i"], log["i"]) and np.array_equal(relog["j"], log["j"])
    rel = np.abs(relog["time"] - log["time"]) / log["time"]
    k = int(np.argmax(rel))
    assert rel[k] <= 1e-9, (
        f"the log depends on how often advance() is called: collision {k} ({log['i'][k]}, {log['j'][k]}) at "
        f"{log['time'][k]!r} s in one call, {relog['time'][k]!r} s when observed between collisions (relative "
        f"{rel[k]:.3e}); first above 1e-9: collision {int(np.argmax(rel > 1e-9))} of {len(log)}")


def hard_sphere_gas(n, phi, rng, d=D):
    """n spheres on a simple cubic lattice filling a periodic box at volume fraction phi; Maxwellian velocities
    (0.1 m/s per component) with zero total momentum."""
    box = (n * math.pi / 6 * d ** 3 / phi) ** (1 / 3)
    m = int(math.ceil(n ** (1 / 3)))
    s = box / m
    g = np.stack(np.meshgrid(np.arange(m), np.arange(m), np.arange(m), indexing="ij"), -1).reshape(-1, 3)[:n]
    x = (g + 0.5) * s
    v = rng.normal(0.0, 0.1, (n, 3))
    v -= v.mean(axis=0)
    return x, v, box


def test_energy_drift_over_1e5_collisions():
    """1000 elastic rough spheres (e = 1, beta = +1) at volume fraction 0.2 in a fully periodic box: after at least
    1e5 collisions the total (kinetic + rotational) energy has drifted by less than 1e-10 of its value, total
    momentum by less than 1e-12 of sum m|v|; no pair overlaps (min |dx| >= sigma (1 - 1e-9))."""
    rng = np.random.default_rng(3)
    n = 1000
    x, v, box = hard_sphere_gas(n, 0.2, rng)
    d = np.full(n, D)
    rho = np.full(n, RHO)
    params = gas_params(record_collisions=False, lateral_period=box, vertical_period=box)
    sim = Simulation.from_arrays(params, x, v, d, rho)
    p0, _, e0, sp, _ = sums(sim.snapshot(), rho)
    t0 = time.perf_counter()
    t = 0.0
    collisions = 0
    while collisions < 100_000:
        t += 2e-3
        sim.advance(t)
        collisions = sim.counters["collisions"]
        assert t < 0.2, f"only {collisions} collisions by t = {t} s"
    wall = time.perf_counter() - t0
    snap = sim.snapshot()
    p, _, en, _, _ = sums(snap, rho)
    drift = (en - e0) / e0
    dp = float(np.max(np.abs(p - p0))) / sp
    assert np.all(np.isfinite(snap.position)) and np.all(np.isfinite(snap.velocity))
    rot = 0.5 * np.sum(0.4 * rho * math.pi * D ** 3 / 6 * (D / 2) ** 2 * np.sum(snap.angular_velocity ** 2, axis=1))
    closest = min_pair_distance_ratio(snap.position, d, box, box)
    print(f"\n[energy drift] {collisions} collisions in {t:.3f} s simulated, {wall:.1f} s wall: dE/E = {drift:.3e}, "
          f"|dP|/sum m|v| = {dp:.2e}, rotational share {rot / en:.3f}, min |dx|/sigma = {closest:.12f}, "
          f"counters {sim.counters}")
    assert abs(drift) < 1e-10, f"energy drifted by {drift:.3e} over {collisions} collisions"
    assert dp < 1e-12, f"momentum drifted by {dp:.3e}"
    assert rot > 0.05 * en, "rough collisions must have moved energy into rotation"
    assert closest >= 1 - 1e-9, f"overlap: min |dx|/sigma = {closest!r}"
