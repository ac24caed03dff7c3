"""A simulation is freed as soon as its last reference goes.

Compares against: Python's reference counting alone (the cyclic garbage collector switched off). A reference cycle
through a simulation (it once held its collision engine, which held the simulation) keeps all of its arrays until
one of the collector's full collections, which a large process such as the app's server runs only now and then:
the app, which builds new simulations at every restart, grew by about 1 MiB per restart of a 4,000-particle copper
puff. The check is exact (freed or not), so it cannot be flaky.
"""

import gc
import weakref

import numpy as np
import pytest

from engine import Params, Simulation


def _run(**changes):
    rng = np.random.default_rng(3)
    n, d, box = 200, 1e-4, 3e-3
    g = np.stack(np.meshgrid(*(np.arange(6),) * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = (g + 0.5) * box / 6 + [0.0, 0.5, 0.0]
    v = rng.normal(0, 0.3, (n, 3)) + [0.0, 6.55, 0.0]
    params = Params(record_collisions=True, turbulence_model="homogeneous", homogeneous_variance_lateral=0.04,
                    homogeneous_variance_streamwise=0.04, homogeneous_eddy_lifetime=2e-4, lateral_period=box,
                    vertical_period=box, stations=(), lag_window=0.0, **changes)
    sim = Simulation.from_arrays(params, x, v, np.full(n, d), np.full(n, 1000.0))
    sim.advance(2e-3)
    sim.statistics()
    sim.snapshot()
    return sim


@pytest.mark.parametrize("changes", [dict(collisions=False), dict(collisions=True),
                                     dict(collisions=True, collision_detection="stepped")],
                         ids=["no-collisions", "exact", "stepped"])
def test_a_simulation_is_freed_by_reference_counting(changes):
    sim = _run(**changes)
    if sim.params.collisions:
        assert sim.counters["collisions"] > 0       # the collision engine has run
    ref = weakref.ref(sim)
    was = gc.isenabled()
    gc.disable()
    try:
        del sim
        assert ref() is None, "a reference cycle keeps the simulation (and all its arrays) alive"
    finally:
        if was:
            gc.enable()
