"""The free-flight driver (engine/flights.py: cells with crossing events, one event per particle) against the general
block driver (engine/collisions.py, Params.collision_scheme = "blocks") on the same gases, and its choice from Params.

Reference: the block driver, itself checked against the brute-force reference (test_collision_reference.py, which
also runs the free-flight driver there). The two share the contact formula and the impulse but find their pairs in
unrelated ways (balls over time blocks against cells with crossings) and predict each pair at other times, so their
contact times differ at round-off: 1e-12 relative leaves room for that round-off amplified over a few collisions per
particle (the horizons here), and is far below any physical difference (a missed or extra collision, or another
pair, changes the log completely).
"""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import Params, Simulation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_trajectory_models import assert_same_log, random_spheres  # noqa: E402

pytestmark = pytest.mark.usefixtures("single_numba_thread")

RTOL = 1e-12


def gas(n, phi, seed, d=1e-4, sizes=None, **changes):
    """n spheres at volume fraction phi in a periodic cube, Maxwellian 0.1 m/s per component, no fluid, no gravity;
    ``sizes``: a second diameter for every other sphere."""
    rng = np.random.default_rng(seed)
    diam = np.full(n, d)
    if sizes is not None:
        diam[1::2] = sizes
    box = (np.sum(math.pi / 6 * diam ** 3) / phi) ** (1 / 3)
    x = random_spheres(rng, n, box, float(diam.max()))
    v = rng.normal(0, 0.1, (n, 3))
    params = dict(drag="none", turbulence=False, gravity=0.0, lateral_period=box, vertical_period=box,
                  collisions=True, record_collisions=True, stations=(), lag_window=0.0, sample_interval=1e-3)
    params.update(changes)
    return params, x, v, diam, np.full(n, 2500.0)


# (gas arguments, horizon): each particle collides one to four times (the largest time difference found, 3e-13, is
# at the end of the capped-cells case: the longer the free path, the more a collision amplifies round-off; over longer horizons a grazing collision now and then amplifies the round-off past
# 1e-12 while the pairs stay the same)
CASES = {
    "dilute": (dict(n=400, phi=0.05, seed=11), 1.6e-3),
    "dense": (dict(n=120, phi=0.3, seed=12), 8e-4),
    "four-cells-a-side": (dict(n=40, phi=0.2, seed=13), 1.8e-3),
    "two-sizes": (dict(n=200, phi=0.15, seed=14, sizes=6e-5), 1.2e-3),
    "rough-inelastic": (dict(n=200, phi=0.15, seed=15, restitution=0.7, tangential_restitution=0.4), 2e-3),
    # 55 diameters a side: 21 cells of 2.2 diameters instead of 55 of one, the cap of 16 cells a particle
    "capped-cells": (dict(n=600, phi=0.003, seed=18), 1.8e-2),
}


def run(case, scheme, steps=1):
    args, t_end = CASES[case]
    params, x, v, d, rho = gas(**args)
    sim = Simulation.from_arrays(Params(collision_scheme=scheme, **params), x, v, d, rho, seed=3)
    for k in range(1, steps + 1):
        sim.advance(t_end * (k / steps) ** 1.5)
    return sim


@pytest.mark.parametrize("case", list(CASES))
def test_free_flights_equal_the_blocks(case):
    """The same collisions, in the same order, at the same times (1e-12 relative), and the same final state."""
    ff = run(case, "free-flight")
    bl = run(case, "blocks")
    assert type(ff._collider).__name__ == "FlightCollider" and type(bl._collider).__name__ == "Collider"
    a, b = ff.collision_log(), bl.collision_log()
    assert len(b) > 140, f"{case}: too few collisions ({len(b)}) to compare"
    err = assert_same_log(a, b, RTOL, case)
    sa, sb = ff.snapshot(), bl.snapshot()
    d = float(sa.diameter.min())
    assert np.max(np.abs(sa.position - sb.position)) <= 1e-9 * d
    assert np.array_equal(sa.collision_count, sb.collision_count)
    c = ff.counters
    print(f"{case}: {len(a)} collisions, times within {err:.1e}; free flights: {c['cell_crossings']} crossings, "
          f"{c['predictions']} predictions, {c['lapsed_events']} lapsed; blocks: {bl.counters['predictions']} "
          f"predictions in {bl.counters['blocks']} blocks")
    assert c["cell_crossings"] > 0 and c["blocks"] == 0
    cells, width = ff._collider.nc, ff._collider.width
    assert np.all(width >= sa.diameter.max()) and (np.prod(cells) <= 16 * len(sa.diameter) or case != "capped-cells")


def test_the_same_run_however_it_is_advanced():
    """Seventeen uneven calls of advance give the run of one call, bit for bit (the driver stops at the samples and
    at each call's end without changing its events)."""
    one = run("dilute", "auto")
    many = run("dilute", "auto", steps=17)
    assert np.array_equal(one.collision_log(), many.collision_log())
    assert np.array_equal(one.snapshot().position, many.snapshot().position)
    assert np.array_equal(one.statistics().collisions, many.statistics().collisions)


def test_energy_and_momentum_are_conserved():
    """Elastic smooth spheres: kinetic energy and momentum after some 20 collisions per particle, to round-off."""
    params, x, v, d, rho = gas(300, 0.1, 21, tangential_restitution=-1.0)
    sim = Simulation.from_arrays(Params(**params), x, v, d, rho, seed=1).advance(2e-2)
    assert type(sim._collider).__name__ == "FlightCollider"
    assert sim.counters["collisions"] > 20 * 300 / 2
    u = sim.snapshot().velocity
    assert abs(np.sum(u ** 2) / np.sum(v ** 2) - 1.0) < 1e-12
    assert np.max(np.abs(u.sum(axis=0) - v.sum(axis=0))) < 1e-12 * np.sum(np.abs(v))


def test_the_scheme_is_chosen_from_the_params():
    """auto: free flights for a ballistic gas in a periodic box, blocks wherever a path can curve or the domain is
    open; 'free-flight' asked where it cannot run is an error naming why."""
    params, x, v, d, rho = gas(120, 0.3, 12)

    def driver(**changes):
        p = Params(**dict(params, **changes))
        return type(Simulation.from_arrays(p, x, v, d, rho)._collider).__name__

    assert driver() == "FlightCollider"
    assert driver(collision_scheme="blocks") == "Collider"
    assert driver(gravity=9.81) == "Collider"
    assert driver(contact_solver="root-search") == "Collider"
    assert driver(lateral_period=None) == "Collider"
    # a box 4 diameters wide holds 3 cells a side (cells are 1 + 1e-9 diameters wide): blocks
    d0 = float(d.max())
    p4 = dict(params, lateral_period=4 * d0, vertical_period=4 * d0)
    x4 = random_spheres(np.random.default_rng(1), 12, 4 * d0, d0)
    assert type(Simulation.from_arrays(Params(**p4), x4, v[:12], d[:12], rho[:12])._collider).__name__ == "Collider"
    with pytest.raises(ValueError, match="holds 3 cells"):
        Simulation.from_arrays(Params(**dict(p4, collision_scheme="free-flight")), x4, v[:12], d[:12], rho[:12])
    with pytest.raises(ValueError, match="gravity = 9.81"):
        driver(gravity=9.81, collision_scheme="free-flight")
    with pytest.raises(ValueError, match="drag = 'stokes'"):
        driver(drag="stokes", collision_scheme="free-flight")
    with pytest.raises(ValueError, match="collision_scheme"):
        Params(**dict(params, collision_scheme="cells"))


@pytest.mark.parametrize("seed", range(8))
def test_pairs_that_change_periodic_image(seed):
    """12 spheres in a box of 4.05 diameters (4 cells a side, the fewest the driver takes): over 3 ms each pair
    changes its nearest periodic image many times, and a pair predicted on one image may touch through another.
    The same log as the block driver (which predicts every pair anew at each block), and no overlap at the end."""
    rng = np.random.default_rng(seed)
    d0 = 1e-4
    box = 4.05 * d0
    x = random_spheres(rng, 12, box, d0)
    v = rng.normal(0, 0.1, (12, 3))
    params = dict(drag="none", turbulence=False, gravity=0.0, lateral_period=box, vertical_period=box,
                  tangential_restitution=-1.0, collisions=True, record_collisions=True, stations=(), lag_window=0.0,
                  sample_interval=1e-3)
    logs = {}
    for scheme in ("free-flight", "blocks"):
        sim = Simulation.from_arrays(Params(collision_scheme=scheme, **params), x, v, np.full(12, d0),
                                     np.full(12, 2500.0)).advance(3e-3)
        logs[scheme] = sim.collision_log()
        p = sim.snapshot().position
        dx = p[None] - p[:, None]
        dx -= box * np.round(dx / box)
        r = np.sqrt((dx ** 2).sum(-1)) + np.eye(12)
        assert r.min() >= d0 * (1 - 1e-9), f"{scheme}: overlap {r.min() / d0!r} sigma"
    assert len(logs["blocks"]) >= 10
    assert_same_log(logs["free-flight"], logs["blocks"], RTOL, f"seed {seed}")


# sphere 0 moving tangentially while it touches spheres 1 and 2 (at rest; 3 is far off), in a box of 6 diameters:
# positions chosen (by a random search) where the sum D.Dv of the contact prediction is below zero for both touching
# pairs while the impulse's approach speed g.n, the same product summed in another order, is not above zero
TOUCHING = dict(
    x=[[1.699653604513567e-05, -4.682315658845915e-06, -4.876999571442153e-05],
       [1.5893186465761565e-05, 8.915916784127052e-05, -1.4236554035332109e-05],
       [1.8099885624509774e-05, -9.852379915896235e-05, -8.330343739351096e-05],
       [-5.098960813540701e-05, 1.4046946976537734e-05, 0.0001463099871432646]],
    v0=[-0.08156120815963153, 0.019135230467898782, -0.05460414158726108])


def test_touching_pairs_that_do_not_approach_end():
    """A touching pair is a contact now only if the impulse will find it approaching: otherwise a sphere touching two
    such partners at once had its contact predicted and skipped, one partner after the other, without end. Run in a
    child process with a time limit; the same log as the block driver (no collision), nothing skipped, no overlap."""
    import subprocess

    code = f"""
import numpy as np
from engine import Params, Simulation
x = np.array({TOUCHING['x']!r}); v = np.zeros((4, 3)); v[0] = {TOUCHING['v0']!r}
d0 = 1e-4; box = 6 * d0
out = []
for scheme in ("free-flight", "blocks"):
    p = Params(drag="none", turbulence=False, gravity=0.0, lateral_period=box, vertical_period=box,
               tangential_restitution=-1.0, record_collisions=True, stations=(), lag_window=0.0,
               sample_interval=1e-3, collision_scheme=scheme)
    sim = Simulation.from_arrays(p, x, v, np.full(4, d0), np.full(4, 2500.0)).advance(1e-3)
    pos = sim.snapshot().position
    dx = pos[None] - pos[:, None]; dx -= box * np.round(dx / box)
    gap = (np.sqrt((dx ** 2).sum(-1)) + np.eye(4)).min() / d0
    out.append((len(sim.collision_log()), sim.counters["non_approaching_contacts"], gap))
print(out)
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    (n_ff, skipped_ff, gap_ff), (n_bl, _, gap_bl) = eval(run.stdout.strip().splitlines()[-1])
    assert n_ff == n_bl and skipped_ff == 0
    assert gap_ff >= 1 - 1e-9 and gap_bl >= 1 - 1e-9
